"""
Learning: the paper's protocol (section 3.4) with the default hyper-parameters.

    python benchmarks/learning.py [--steps 100000] [--seeds 5] [--correctness 1.0 0.75 0.6] [--qrdqn-seeds 3] [--workers N]

Every algorithm learns DiscreteSparseReacher-v0 for ``--steps`` steps; the feedback algorithms get the bundled
oracle, flipped with probability 1 - P, for the first 10,000 steps, with C = P. The Boltzmann DQN has no
feedback: its runs (one per seed) serve every P. The metric is the area under the cumulative-reward curve (AUC,
the sum over time steps of the cumulative reward). It prints, per P, the mean AUC of each algorithm, its ratio to
the Boltzmann DQN's (the targets: DPS >= 3x at P = 1, 2x at 0.75 and 1.3x at 0.6) and a one-sided Welch t-test
p-value of the difference. It then compares DPS on QR-DQN with a QR-DQN with the same Boltzmann exploration
(``BoltzmannQRDQN``) at P = 1 (``--qrdqn-*`` options; by default 3 seeds of 50,000 steps with 50 quantiles).

The runs are those of the experiments command (``sb3_policy_shaping.experiments``): run in parallel (one process
per core), recorded one file per run in ``--output`` as each ends, so an interrupted benchmark resumes where it
stopped. A run's id carries a digest of its hyper-parameters and of the algorithm's defaults, so that runs made
with other defaults (an older version of the package) are never reused. ``--results`` gets one JSON line per run.
"""

import argparse
import hashlib
import inspect
import json
import os
import pathlib

import numpy as np
from scipy import stats

from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.experiments import RunSpec, algorithm_registry, parse_hyperparameters
from sb3_policy_shaping.experiments.store import ResultStore
from sb3_policy_shaping.experiments.sweep import run_sweep

TARGETS = {("dps", 1.0): 3.0, ("dps", 0.75): 2.0, ("dps", 0.6): 1.3}


def constructor_defaults(algorithm: str) -> dict:
    """The default values (numbers, strings, ...) of the algorithm's constructor, along its class hierarchy."""
    simple = (bool, int, float, str, type(None))
    defaults: dict = {}
    for cls in algorithm_registry()[algorithm][1].__mro__:
        if "__init__" in vars(cls):
            for name, parameter in inspect.signature(cls.__init__).parameters.items():
                if isinstance(parameter.default, simple) and parameter.default is not inspect.Parameter.empty:
                    defaults.setdefault(name, parameter.default)
    return defaults


def run_tag(algorithm: str, hyperparameters: dict) -> str:
    """``learning-<digest>``: the same for the same hyper-parameters and defaults of the algorithm, else another."""
    content = json.dumps({"defaults": constructor_defaults(algorithm), "hp": hyperparameters}, sort_keys=True)
    return "learning-" + hashlib.sha1(content.encode()).hexdigest()[:10]


def compare(
    baseline: str,
    algorithms: list[str],
    correctness: list[float],
    steps: int,
    seeds: int,
    hyperparameters: dict,
    store: ResultStore,
    workers: int,
) -> list[dict]:
    """Run what ``store`` lacks of one comparison (``algorithms`` against ``baseline``), print its table, return its
    records."""
    registry = algorithm_registry()
    hp = tuple(sorted(hyperparameters.items()))

    def spec(algorithm: str, seed: int, p: float = 1.0) -> RunSpec:
        return RunSpec(algorithm, seed, steps, p, hyperparameters=hp, experiment=run_tag(algorithm, hyperparameters))

    baseline_specs = [spec(baseline, seed) for seed in range(seeds)]
    feedback_specs = {(a, p): [spec(a, seed, p) for seed in range(seeds)] for p in correctness for a in algorithms}
    specs = baseline_specs + [s for group in feedback_specs.values() for s in group]
    counts = run_sweep(specs, store, workers=workers)
    done = f"{counts['skipped']} already in {store.root}, {counts['ok']} done, {counts['error']} crashed"
    print(f"{counts['total']} runs: {done}")
    if counts["error"]:
        failed = [s.run_id for s in specs if (store.read(s) or {}).get("status") != "ok"]
        raise SystemExit(
            f"{len(failed)} runs crashed (their errors are in {store.root}/runs): {failed[:5]}; run again to retry"
        )

    def aucs(group: list[RunSpec]) -> np.ndarray:
        records = [store.read(s) for s in group]
        return np.array([r["auc"] for r in records if r is not None and r.get("status") == "ok"])

    baseline_name = registry[baseline][0]
    extra = f", {hyperparameters}" if hyperparameters else ""
    print(f"\n{steps} steps, {seeds} seeds, C = P, default hyper-parameters{extra}; AUC ratio to {baseline_name}")
    print(f"| P | algorithm | mean AUC (sd) | AUC / {baseline_name} | one-sided Welch p | target |")
    print("|---|---|---:|---:|---:|---:|")
    reference = aucs(baseline_specs)
    for p in correctness:
        print(f"| {p} | {baseline_name} | {reference.mean():.4g} ({reference.std(ddof=1):.2g}) | 1.00 | | |")
        for algorithm in algorithms:
            values = aucs(feedback_specs[(algorithm, p)])
            test = stats.ttest_ind(values, reference, equal_var=False, alternative="greater")
            target = TARGETS.get((algorithm, p))
            print(
                f"| {p} | {registry[algorithm][0]} | {values.mean():.4g} ({values.std(ddof=1):.2g}) | "
                f"{values.mean() / reference.mean():.2f} | {test.pvalue:.2g} | {'>= ' + str(target) if target else ''} |"
            )
    print(flush=True)
    return [record for record in (store.read(s) for s in specs) if record is not None]


def summary_line(record: dict) -> dict:
    """A run's record without its curve, with the defaults its algorithm had."""
    spec = record["spec"]
    return {
        "run_id": record["run_id"],
        "algorithm": spec["algorithm"],
        "correctness": spec["correctness"],
        "seed": spec["seed"],
        "steps": spec["steps"],
        "hyperparameters": spec["hyperparameters"],
        "teacher": spec.get("teacher") or {},
        "defaults": constructor_defaults(spec["algorithm"]),
        "versions": record.get("versions"),
        "status": record["status"],
        "auc": record.get("auc"),
        "final_reward": record.get("final_reward"),
        "wall_time": record.get("wall_time"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100_000, help="steps per run (default: 100000)")
    parser.add_argument("--seeds", type=int, default=5, help="seeds per algorithm and P (default: 5)")
    parser.add_argument("--correctness", type=float, nargs="+", default=[1.0, 0.75, 0.6], help="values of P")
    parser.add_argument("--algorithms", nargs="+", default=["dps", "tamer"], help="feedback algorithms (default: dps tamer)")
    parser.add_argument("--baseline", default="dqn", help="the algorithm without feedback (default: dqn)")
    parser.add_argument("--hp", nargs="*", default=[], metavar="NAME=VALUE", help="hyper-parameters of every run (JSON)")
    parser.add_argument("--qrdqn-seeds", type=int, default=3, help="seeds of DPS on QR-DQN vs QR-DQN at P = 1 (0: skip)")
    parser.add_argument("--qrdqn-steps", type=int, default=50_000, help="steps of those runs (default: 50000)")
    parser.add_argument(
        "--qrdqn-hp",
        nargs="*",
        default=['policy_kwargs={"n_quantiles": 50}'],
        metavar="NAME=VALUE",
        help="hyper-parameters of the QR-DQN runs (default: 50 quantiles)",
    )
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes")
    parser.add_argument("--output", type=pathlib.Path, default=pathlib.Path("benchmark_runs/learning"), help="run records")
    parser.add_argument("--results", type=pathlib.Path, default=None, help="also write one JSON line per run there")
    args = parser.parse_args()
    try:
        hyperparameters = parse_hyperparameters(args.hp)
        qrdqn_hyperparameters = parse_hyperparameters(args.qrdqn_hp, "--qrdqn-hp")
    except ValueError as error:
        parser.error(str(error))
    store = ResultStore(args.output)
    records = compare(
        args.baseline, args.algorithms, args.correctness, args.steps, args.seeds, hyperparameters, store, args.workers
    )
    if args.qrdqn_seeds > 0:
        records += compare(
            "qrdqn", ["ps_qrdqn"], [1.0], args.qrdqn_steps, args.qrdqn_seeds, qrdqn_hyperparameters, store, args.workers
        )
    if args.results is not None:
        content = "".join(json.dumps(summary_line(record)) + "\n" for record in records).encode()
        atomic_write(args.results, lambda file: file.write(content))
        print(f"{len(records)} runs written to {args.results}")


if __name__ == "__main__":
    main()
