"""
Ablation: what each of the package's departures from the paper's text buys DPS.

    python benchmarks/ablation.py [--steps 100000] [--seeds 5] [--correctness 1.0 0.75 0.6] [--workers N]

The learning benchmark's protocol (100,000 steps, the bundled oracle flipped with probability 1 - P for the first
10,000 steps, C = P, the Boltzmann DQN as the reference, the same seeds), with DPS's defaults, then with each
departure from the paper's text turned off in turn, then with all of them off:

- ``feedback_normalize_observations=False``: the feedback networks see the raw observations (the package
  standardises them with the labelled observations' mean and standard deviation);
- ``feedback_gradient_steps=1``: one gradient step of 256 labels per training of the feedback networks (the
  package makes 4);
- ``label_every=10``: the oracle labels one step in 10 (steps 0, 10, 20, ...: 1,000 labels), the other reading of
  section 3.4's "the oracle gives feedback to the agent and the feedback networks are trained every 10 time steps"
  (the package labels every step: 10,000 labels).

Two more lines measure what is not a departure from the text but a choice the text leaves open:

- ``feedback_gradient_steps_after_stop=None``: 4 gradient steps per training (``feedback_gradient_steps``) once the
  feedback has stopped, as while it comes (the package makes one: the labels no longer change);
- the sparse-reward oracle: the labels come from a DQN trained on the task's sparse reward alone
  (``results/sparse_oracle``, made by ``python -m sb3_policy_shaping.teachers.train_oracle --steps 400000
  --distance-weight 0 --name reacher_sparse_oracle --eval-freq 50000 --eval-episodes 30 --output
  benchmarks/results/sparse_oracle``) instead of the bundled oracle, trained with a dense distance reward.

Run it from the repository's root.

Each line gives the mean AUC, its ratio to the Boltzmann DQN's, its ratio to the defaults' and a two-sided Welch
p-value of the difference from the defaults. The runs go through ``sweep``'s batched engine (the engines' whole
runs agree, see the README) and are recorded in ``--output`` as each batch ends, so an interrupted benchmark
resumes. ``--results`` gets one JSON line per run.
"""

import argparse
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

#: The oracle trained on the sparse reward alone (its card, with the command that made it, beside it); a path from the
#: repository's root, where the benchmark runs (so that the runs' ids do not depend on where the checkout is)
SPARSE_ORACLE = pathlib.Path("benchmarks/results/sparse_oracle/reacher_sparse_oracle.zip")

#: name -> (hyper-parameters, teacher options) of DPS
VARIANTS: dict[str, tuple[dict, tuple]] = {
    "defaults": ({}, ()),
    "no observation standardisation": ({"feedback_normalize_observations": False}, ()),
    "1 gradient step per training": ({"feedback_gradient_steps": 1}, ()),
    "4 gradient steps per training after feedback stops": ({"feedback_gradient_steps_after_stop": None}, ()),
    "a label every 10 steps": ({}, (("label_every", 10),)),
    "the sparse-reward oracle": ({}, (("oracle", str(SPARSE_ORACLE)),)),
    "all three (the paper's text)": (
        {"feedback_normalize_observations": False, "feedback_gradient_steps": 1},
        (("label_every", 10),),
    ),
}


def spec(algorithm: str, seed: int, steps: int, p: float = 1.0, hyperparameters: dict | None = None, teacher=()) -> RunSpec:
    hyperparameters = hyperparameters or {}
    content = {"hp": hyperparameters, "teacher": [list(option) for option in teacher]}
    tag = run_tag(algorithm, content).replace("learning-", "ablation-")
    return RunSpec(
        algorithm,
        seed,
        steps,
        p,
        hyperparameters=tuple(sorted(hyperparameters.items())),
        experiment=tag,
        teacher=tuple(teacher),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100_000, help="steps per run (default: 100000)")
    parser.add_argument("--seeds", type=int, default=5, help="seeds per variant and P (default: 5)")
    parser.add_argument("--correctness", type=float, nargs="+", default=[1.0, 0.75, 0.6], help="values of P")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS), help="what to run")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes")
    parser.add_argument("--output", type=pathlib.Path, default=pathlib.Path("benchmark_runs/ablation"), help="run records")
    parser.add_argument("--results", type=pathlib.Path, default=None, help="also write one JSON line per run there")
    args = parser.parse_args()
    if args.steps < 1 or args.seeds < 2:
        parser.error("--steps must be >= 1 and --seeds >= 2 (a test needs two runs a side)")
    variants = ["defaults", *(name for name in args.variants if name != "defaults")]
    if "the sparse-reward oracle" in variants and not SPARSE_ORACLE.is_file():
        parser.error(f"no {SPARSE_ORACLE} here: run the benchmark from the repository's root")
    baseline = [spec("dqn", seed, args.steps) for seed in range(args.seeds)]
    groups = {
        (name, p): [spec("dps", seed, args.steps, p, *VARIANTS[name]) for seed in range(args.seeds)]
        for name in variants
        for p in args.correctness
    }
    specs = baseline + [s for group in groups.values() for s in group]
    store = ResultStore(args.output)
    counts = run_sweep(specs, store, workers=args.workers, engine="batched")
    done = f"{counts['skipped']} already in {store.root}, {counts['ok']} done, {counts['error']} crashed"
    print(f"{counts['total']} runs: {done}")
    if counts["error"]:
        raise SystemExit(f"some runs crashed (their errors are in {store.root}/runs); run again to retry")

    def aucs(group: list[RunSpec]) -> np.ndarray:
        return np.array([store.read(s)["auc"] for s in group])

    reference = aucs(baseline)
    print(f"\n{args.steps} steps, {args.seeds} seeds, C = P; DPS with each departure from the paper's text turned off")
    print("| P | DPS | mean AUC (sd) | AUC / DQN | AUC / defaults | two-sided Welch p (vs defaults) |")
    print("|---|---|---:|---:|---:|---:|")
    for p in args.correctness:
        defaults = aucs(groups[("defaults", p)])
        for name in variants:
            values = aucs(groups[(name, p)])
            test = "" if name == "defaults" else f"{stats.ttest_ind(values, defaults, equal_var=False).pvalue:.2g}"
            print(
                f"| {p} | {name} | {values.mean():.4g} ({values.std(ddof=1):.2g}) | {values.mean() / reference.mean():.2f} | "
                f"{values.mean() / defaults.mean():.2f} | {test} |"
            )
    print(f"(the Boltzmann DQN: mean AUC {reference.mean():.4g}, sd {reference.std(ddof=1):.2g})", flush=True)
    if args.results is not None:
        lines = []
        for s in specs:
            line = summary_line(store.read(s))
            line["teacher"] = [list(option) for option in s.teacher]
            line["engine"] = store.read(s).get("engine", "sb3")
            lines.append(json.dumps(line) + "\n")
        content = "".join(lines).encode()
        atomic_write(args.results, lambda file: file.write(content))
        print(f"{len(specs)} runs written to {args.results}")


if __name__ == "__main__":
    main()
