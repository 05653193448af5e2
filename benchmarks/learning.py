"""
Learning: the paper's protocol (section 3.4) with the default hyper-parameters.

    python benchmarks/learning.py [--steps 100000] [--seeds 5] [--correctness 1.0 0.75 0.6] [--qrdqn-seeds 3] [--workers N]

Every algorithm learns DiscreteSparseReacher-v0 for ``--steps`` steps; the feedback algorithms get the bundled
oracle, flipped with probability 1 - P, for the first 10,000 steps, with C = P. The Boltzmann DQN has no
feedback: its runs (one per seed) serve every P. The metric is the area under the cumulative-reward curve (AUC,
the sum over time steps of the cumulative reward). It prints, per P, the mean AUC of each algorithm, its ratio to
the Boltzmann DQN's (the targets: DPS >= 3x at P = 1, 2x at 0.75 and 1.3x at 0.6) and a one-sided Welch t-test
p-value of the difference. It then compares DPS on QR-DQN with a QR-DQN with the same Boltzmann exploration
at P = 1 (``--qrdqn-*`` options; by default 3 seeds of 50,000 steps with 50 quantiles). Runs go in parallel
(one process per core) and are appended to ``--results`` (JSON lines) as they end, so an interrupted benchmark
resumes where it stopped.
"""

import argparse
import inspect
import json
import os
import pathlib
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np
from scipy import stats

from sb3_policy_shaping import __version__
from sb3_policy_shaping.experiments import RunSpec, algorithm_registry, train_run

TARGETS = {("dps", 1.0): 3.0, ("dps", 0.75): 2.0, ("dps", 0.6): 1.3}


def constructor_defaults(algorithm: str) -> dict:
    """The default values of the algorithm's constructor (numbers, strings, ...): a record made with other defaults
    (an older version of the package) is not reused."""
    simple = (bool, int, float, str, type(None))
    defaults: dict = {}
    # Along the class hierarchy: a subclass that passes **kwargs on keeps its parents' defaults
    for cls in algorithm_registry()[algorithm][1].__mro__:
        if "__init__" in vars(cls):
            for name, parameter in inspect.signature(cls.__init__).parameters.items():
                if isinstance(parameter.default, simple) and parameter.default is not inspect.Parameter.empty:
                    defaults.setdefault(name, parameter.default)
    return defaults


def run_record(spec: RunSpec) -> dict:
    result = train_run(spec)
    return {
        "algorithm": spec.algorithm,
        "correctness": spec.correctness,
        "seed": spec.seed,
        "steps": spec.steps,
        "hyperparameters": dict(spec.hyperparameters),
        "defaults": constructor_defaults(spec.algorithm),
        "version": __version__,
        "auc": result.auc,
        "final_reward": result.final_reward,
        "wall_time": result.wall_time,
    }


def parse_hyperparameters(pairs: list[str]) -> tuple:
    return tuple(sorted((name, json.loads(value)) for name, value in (pair.split("=", 1) for pair in pairs)))


def compare(
    baseline: str,
    algorithms: list[str],
    correctness: list[float],
    steps: int,
    seeds: int,
    hyperparameters: tuple,
    results: pathlib.Path,
    workers: int,
) -> None:
    """Run what ``results`` lacks of one comparison (``algorithms`` against ``baseline``), then print its table."""
    registry = algorithm_registry()
    specs = [RunSpec(baseline, seed, steps, hyperparameters=hyperparameters) for seed in range(seeds)]
    specs += [
        RunSpec(algorithm, seed, steps, p, hyperparameters=hyperparameters)
        for p in correctness
        for algorithm in algorithms
        for seed in range(seeds)
    ]
    records = [json.loads(line) for line in results.read_text().splitlines()] if results.exists() else []

    # Only records made with the same defaults count (a record from before a change of defaults is not reused)
    current = {algorithm: json.loads(json.dumps(constructor_defaults(algorithm))) for algorithm in registry}
    records = [r for r in records if r["algorithm"] in current and r.get("defaults") == current[r["algorithm"]]]

    def key(algorithm: str, p: float, seed: int, run_steps: int, hp: dict) -> tuple:
        return (algorithm, 1.0 if algorithm == baseline else p, seed, run_steps, json.dumps(hp, sort_keys=True))

    done = {key(r["algorithm"], r["correctness"], r["seed"], r["steps"], r.get("hyperparameters", {})) for r in records}
    todo = [s for s in specs if key(s.algorithm, s.correctness, s.seed, s.steps, dict(s.hyperparameters)) not in done]
    print(f"{len(specs)} runs, {len(specs) - len(todo)} already in {results}, {len(todo)} to do", flush=True)
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as pool, results.open("a") as output:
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

    wanted = json.dumps(dict(hyperparameters), sort_keys=True)

    def aucs(algorithm: str, p: float) -> np.ndarray:
        return np.array(
            [
                r["auc"]
                for r in records
                if r["algorithm"] == algorithm
                and r["steps"] == steps
                and r["seed"] < seeds
                and json.dumps(r.get("hyperparameters", {}), sort_keys=True) == wanted
                and (algorithm == baseline or r["correctness"] == p)
            ]
        )

    baseline_name = registry[baseline][0]
    extra = f", {dict(hyperparameters)}" if hyperparameters else ""
    print(f"\n{steps} steps, {seeds} seeds, C = P, default hyper-parameters{extra}; AUC ratio to {baseline_name}")
    print(f"| P | algorithm | mean AUC (sd) | AUC / {baseline_name} | one-sided Welch p | target |")
    print("|---|---|---:|---:|---:|---:|")
    reference = aucs(baseline, 1.0)
    for p in correctness:
        print(f"| {p} | {baseline_name} | {reference.mean():.4g} ({reference.std(ddof=1):.2g}) | 1.00 | | |")
        for algorithm in algorithms:
            values = aucs(algorithm, p)
            test = stats.ttest_ind(values, reference, equal_var=False, alternative="greater")
            target = TARGETS.get((algorithm, p))
            print(
                f"| {p} | {registry[algorithm][0]} | {values.mean():.4g} ({values.std(ddof=1):.2g}) | "
                f"{values.mean() / reference.mean():.2f} | {test.pvalue:.2g} | {'>= ' + str(target) if target else ''} |"
            )
    print(flush=True)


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
    parser.add_argument("--results", type=pathlib.Path, default=pathlib.Path("benchmark_runs/learning.jsonl"))
    args = parser.parse_args()
    algorithm_registry()  # imports every algorithm before the workers fork
    args.results.parent.mkdir(parents=True, exist_ok=True)
    compare(
        args.baseline,
        args.algorithms,
        args.correctness,
        args.steps,
        args.seeds,
        parse_hyperparameters(args.hp),
        args.results,
        args.workers,
    )
    if args.qrdqn_seeds > 0:
        compare(
            "qrdqn",
            ["ps_qrdqn"],
            [1.0],
            args.qrdqn_steps,
            args.qrdqn_seeds,
            parse_hyperparameters(args.qrdqn_hp),
            args.results,
            args.workers,
        )


if __name__ == "__main__":
    main()
