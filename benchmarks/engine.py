"""
The batched engine against the SB3 classes: runs of the paper's protocol per core-hour, side by side.

    python benchmarks/engine.py [--steps 100000] [--batch 64] [--sb3-runs 2] [--algorithms dqn dps tamer] [--env ID]

For each algorithm: ``--sb3-runs`` runs through the SB3 classes one after the other (``experiments.train_run``,
one process, one torch thread), then one batch of ``--batch`` runs through the batched engine
(``sweep.execute_batch``, one process, one torch thread), each at ``--steps`` steps with P = 1 and the default
hyper-parameters, on ``--env`` (the sparse Reacher by default: its batch steps one MuJoCo model; another env's
batch steps a copy of the env per run, ``BatchedGymEnv``, with the env's bundled oracle).
Printed: runs per core-hour of each and their ratio, and the mean AUC of each (a sanity check:
the statistical agreement of the two engines is measured on more seeds elsewhere). ``--results`` gets the figures
as JSON.
"""

import argparse
import json
import pathlib
import time

import numpy as np

from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.experiments import RunSpec
from sb3_policy_shaping.experiments.runs import train_run
from sb3_policy_shaping.experiments.sweep import execute_batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100_000, help="steps per run (default: 100000)")
    parser.add_argument("--batch", type=int, default=64, help="runs in the batched engine's batch (default: 64, sweep's)")
    parser.add_argument("--sb3-runs", type=int, default=2, help="runs through the SB3 classes per algorithm (default: 2)")
    parser.add_argument("--algorithms", nargs="+", default=["dqn", "dps", "tamer"], choices=["dqn", "dps", "tamer"])
    parser.add_argument("--env", default="DiscreteSparseReacher-v0", help="the task (default: DiscreteSparseReacher-v0)")
    parser.add_argument("--results", type=pathlib.Path, default=None, help="also write the figures there (JSON)")
    args = parser.parse_args()
    if args.steps < 1 or args.batch < 1 or args.sb3_runs < 1:
        parser.error("--steps, --batch and --sb3-runs must be >= 1")
    figures = []
    print(f"{args.env}, {args.steps} steps per run, P = 1, default hyper-parameters; one process, one torch thread each")
    columns = ["algorithm", "SB3 classes: runs / core-hour", "batched engine: runs / core-hour", "ratio"]
    print("| " + " | ".join([*columns, "mean AUC SB3", "mean AUC batched"]) + " |")
    print("|---|---:|---:|---:|---:|---:|")
    for algorithm in args.algorithms:
        sb3_times, sb3_aucs = [], []
        for seed in range(args.sb3_runs):
            start = time.perf_counter()
            result = train_run(RunSpec(algorithm, seed, args.steps, env_id=args.env))
            sb3_times.append(time.perf_counter() - start)
            sb3_aucs.append(result.auc)
        start = time.perf_counter()
        records = execute_batch([RunSpec(algorithm, 1000 + seed, args.steps, env_id=args.env) for seed in range(args.batch)])
        batch_time = time.perf_counter() - start
        if any(record["status"] != "ok" for record in records):
            raise SystemExit(f"the batch crashed: {records[0].get('error')}")
        sb3_rate = 3600.0 / float(np.mean(sb3_times))
        batched_rate = 3600.0 * args.batch / batch_time
        figure = {
            "algorithm": algorithm,
            "env": args.env,
            "steps": args.steps,
            "batch": args.batch,
            "sb3_seconds_per_run": float(np.mean(sb3_times)),
            "batch_seconds": batch_time,
            "sb3_runs_per_core_hour": sb3_rate,
            "batched_runs_per_core_hour": batched_rate,
            "ratio": batched_rate / sb3_rate,
            "mean_auc_sb3": float(np.mean(sb3_aucs)),
            "mean_auc_batched": float(np.mean([record["auc"] for record in records])),
        }
        figures.append(figure)
        print(
            f"| {algorithm} | {sb3_rate:.0f} | {batched_rate:.0f} | {figure['ratio']:.1f}x | "
            f"{figure['mean_auc_sb3']:.3g} | {figure['mean_auc_batched']:.3g} |",
            flush=True,
        )
    if args.results is not None:
        content = (json.dumps(figures, indent=1) + "\n").encode()
        atomic_write(args.results, lambda file: file.write(content))
        print(f"written to {args.results}")


if __name__ == "__main__":
    main()
