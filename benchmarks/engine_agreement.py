"""
Do the two engines learn alike? Whole runs of the paper's protocol through the SB3 classes and through the batched
engine, compared statistically.

    python benchmarks/engine_agreement.py [--steps 100000] [--seeds 10] [--correctness 1.0 0.75] [--algorithms dps]

For each algorithm and P, ``--seeds`` runs with each engine (default hyper-parameters, C = P). Printed: the mean AUC
of each engine, their ratio (target: within 15%) and a two-sided Welch t-test of equality (target: not rejected at
0.05). The SB3 runs are those of ``benchmarks/learning.py`` (same ``--output``: its runs are reused); the batched
runs are recorded beside them under another name, which names the engine's version (``BATCHED_TAG``: runs of an
earlier engine are not reused). ``--results`` gets one JSON line per run (both engines).
"""

import argparse
import dataclasses
import json
import os
import pathlib

import numpy as np
from learning import run_tag, summary_line
from scipy import stats

from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.experiments import RunSpec
from sb3_policy_shaping.experiments.store import ResultStore
from sb3_policy_shaping.experiments.sweep import run_sweep

#: The batched runs' name: "batched" for the first engine; "batched2" since its random streams are drawn in blocks
#: (a different draw of each run, so new runs) and subnormal numbers are flushed to zero
BATCHED_TAG = "batched2"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100_000, help="steps per run (default: 100000)")
    parser.add_argument("--seeds", type=int, default=10, help="runs per engine, algorithm and P (default: 10)")
    parser.add_argument("--correctness", type=float, nargs="+", default=[1.0, 0.75], help="values of P")
    parser.add_argument("--algorithms", nargs="+", default=["dps"], choices=["dqn", "dps", "tamer"])
    parser.add_argument("--batch-size", type=int, default=64, help="runs per batch of the batched engine")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes")
    parser.add_argument("--output", type=pathlib.Path, default=pathlib.Path("benchmark_runs/learning"), help="run records")
    parser.add_argument("--results", type=pathlib.Path, default=None, help="also write one JSON line per run there")
    args = parser.parse_args()
    store = ResultStore(args.output)
    groups = {}
    for algorithm in args.algorithms:
        tag = run_tag(algorithm, {})
        for p in args.correctness if algorithm != "dqn" else [1.0]:
            sb3 = [RunSpec(algorithm, seed, args.steps, p, experiment=tag) for seed in range(args.seeds)]
            batched = [dataclasses.replace(spec, experiment=f"{tag}-{BATCHED_TAG}") for spec in sb3]
            groups[(algorithm, p)] = (sb3, batched)
    sb3_specs = [spec for sb3, _ in groups.values() for spec in sb3]
    batched_specs = [spec for _, batched in groups.values() for spec in batched]
    for specs, engine in ((sb3_specs, "sb3"), (batched_specs, "batched")):
        counts = run_sweep(specs, store, workers=args.workers, engine=engine, batch_size=args.batch_size)
        print(f"{engine}: {counts}")
        if counts["error"]:
            raise SystemExit(f"runs crashed (their errors are in {store.root}/runs)")

    def aucs(specs: list[RunSpec]) -> np.ndarray:
        return np.array([store.read(spec)["auc"] for spec in specs])

    print(f"\n{args.steps} steps, {args.seeds} seeds per engine, default hyper-parameters, C = P")
    print("| algorithm | P | mean AUC, SB3 classes (sd) | mean AUC, batched engine (sd) | batched / SB3 | two-sided Welch p |")
    print("|---|---|---:|---:|---:|---:|")
    for (algorithm, p), (sb3, batched) in groups.items():
        a, b = aucs(sb3), aucs(batched)
        test = stats.ttest_ind(b, a, equal_var=False)
        print(
            f"| {algorithm} | {p} | {a.mean():.4g} ({a.std(ddof=1):.2g}) | {b.mean():.4g} ({b.std(ddof=1):.2g}) | "
            f"{b.mean() / a.mean():.2f} | {test.pvalue:.2g} |"
        )
    if args.results is not None:
        lines = []
        for spec in sb3_specs + batched_specs:
            record = store.read(spec)
            lines.append(json.dumps({**summary_line(record), "engine": record.get("engine", "sb3")}) + "\n")
        content = "".join(lines).encode()
        atomic_write(args.results, lambda file: file.write(content))
        print(f"{len(lines)} runs written to {args.results}")


if __name__ == "__main__":
    main()
