"""
Learning: the paper's protocol (section 3.4) with the default hyper-parameters.

    python benchmarks/learning.py [--steps 100000] [--seeds 5] [--correctness 1.0 0.75 0.6] [--workers N]

Every algorithm learns DiscreteSparseReacher-v0 for ``--steps`` steps; the feedback algorithms get the bundled
oracle, flipped with probability 1 - P, for the first 10,000 steps, with C = P. The Boltzmann DQN has no
feedback: its runs (one per seed) serve every P. The metric is the area under the cumulative-reward curve (AUC,
the sum over time steps of the cumulative reward). It prints, per P, the mean AUC of each algorithm, its ratio to
the Boltzmann DQN's (the targets: DPS >= 3x at P = 1, 2x at 0.75 and 1.3x at 0.6) and a one-sided Welch t-test
p-value of the difference. Runs go in parallel (one process per core) and are appended to ``--results`` (JSON
lines) as they end, so an interrupted benchmark resumes where it stopped.
"""

import argparse
import json
import os
import pathlib
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np
from scipy import stats

from sb3_policy_shaping.experiments import RunSpec, algorithm_registry, train_run

TARGETS = {("dps", 1.0): 3.0, ("dps", 0.75): 2.0, ("dps", 0.6): 1.3}


def run_record(spec: RunSpec) -> dict:
    result = train_run(spec)
    return {
        "algorithm": spec.algorithm,
        "correctness": spec.correctness,
        "seed": spec.seed,
        "steps": spec.steps,
        "hyperparameters": dict(spec.hyperparameters),
        "auc": result.auc,
        "final_reward": result.final_reward,
        "wall_time": result.wall_time,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100_000, help="steps per run (default: 100000)")
    parser.add_argument("--seeds", type=int, default=5, help="seeds per algorithm and P (default: 5)")
    parser.add_argument("--correctness", type=float, nargs="+", default=[1.0, 0.75, 0.6], help="values of P")
    parser.add_argument("--algorithms", nargs="+", default=None, help="feedback algorithms (default: all)")
    parser.add_argument("--baseline", default="dqn", help="the algorithm without feedback (default: dqn)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes")
    parser.add_argument(
        "--hp", nargs="*", default=[], metavar="NAME=VALUE", help="hyper-parameters of every run (JSON values)"
    )
    parser.add_argument("--results", type=pathlib.Path, default=pathlib.Path("benchmark_runs/learning.jsonl"))
    args = parser.parse_args()

    registry = algorithm_registry()  # imports every algorithm before the workers fork
    feedback_algorithms = args.algorithms or [key for key, (_, _, uses) in registry.items() if uses]
    hyperparameters = tuple(sorted((name, json.loads(value)) for name, value in (pair.split("=", 1) for pair in args.hp)))
    specs = [RunSpec(args.baseline, seed, args.steps, hyperparameters=hyperparameters) for seed in range(args.seeds)]
    specs += [
        RunSpec(algorithm, seed, args.steps, correctness, hyperparameters=hyperparameters)
        for correctness in args.correctness
        for algorithm in feedback_algorithms
        for seed in range(args.seeds)
    ]
    args.results.parent.mkdir(parents=True, exist_ok=True)
    records = [json.loads(line) for line in args.results.read_text().splitlines()] if args.results.exists() else []

    def key(algorithm: str, correctness: float, seed: int, steps: int) -> tuple:
        return (algorithm, 1.0 if algorithm == args.baseline else correctness, seed, steps)

    done = {key(r["algorithm"], r["correctness"], r["seed"], r["steps"]) for r in records}
    todo = [spec for spec in specs if key(spec.algorithm, spec.correctness, spec.seed, spec.steps) not in done]
    print(f"{len(specs)} runs, {len(specs) - len(todo)} already in {args.results}, {len(todo)} to do", flush=True)
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool, args.results.open("a") as output:
        futures = {pool.submit(run_record, spec): spec for spec in todo}
        for count, future in enumerate(as_completed(futures), 1):
            record = future.result()
            output.write(json.dumps(record) + "\n")
            output.flush()
            records.append(record)
            print(
                f"[{count}/{len(todo)} {time.perf_counter() - start:.0f}s] {record['algorithm']} P={record['correctness']} "
                f"seed {record['seed']}: AUC {record['auc']:.3g}, cumulative reward {record['final_reward']:.0f}",
                flush=True,
            )

    def aucs(algorithm: str, correctness: float) -> np.ndarray:
        return np.array(
            [
                r["auc"]
                for r in records
                if r["algorithm"] == algorithm
                and r["steps"] == args.steps
                and r["seed"] < args.seeds
                and (algorithm == args.baseline or r["correctness"] == correctness)
            ]
        )

    baseline_name = registry[args.baseline][0]
    print(f"\n{args.steps} steps, {args.seeds} seeds, C = P, default hyper-parameters; AUC ratio to {baseline_name}")
    print("| P | algorithm | mean AUC (sd) | AUC / DQN | one-sided Welch p | target |")
    print("|---|---|---:|---:|---:|---:|")
    baseline = aucs(args.baseline, 1.0)
    for correctness in args.correctness:
        print(f"| {correctness} | {baseline_name} | {baseline.mean():.4g} ({baseline.std(ddof=1):.2g}) | 1.00 | | |")
        for algorithm in feedback_algorithms:
            values = aucs(algorithm, correctness)
            test = stats.ttest_ind(values, baseline, equal_var=False, alternative="greater")
            target = TARGETS.get((algorithm, correctness))
            print(
                f"| {correctness} | {registry[algorithm][0]} | {values.mean():.4g} ({values.std(ddof=1):.2g}) | "
                f"{values.mean() / baseline.mean():.2f} | {test.pvalue:.2g} | {'>= ' + str(target) if target else ''} |"
            )


if __name__ == "__main__":
    main()
