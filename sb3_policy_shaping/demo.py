"""
The README's main job: a short comparison of Deep Policy Shaping with its baselines on the sparse Reacher.

    python -m sb3_policy_shaping.demo [--steps 20000] [--seeds 2] [--output demo_runs]

Each algorithm learns ``DiscreteSparseReacher-v0`` for ``--steps`` steps with the paper's settings; the feedback
algorithms get the bundled oracle as teacher (correctness ``--correctness``, consistency C = P) for the first
``--feedback-stop`` steps. The runs go in parallel (one process per core). It prints each algorithm's final
cumulative reward and the area under its cumulative-reward curve (mean over seeds, and the ratio to the Boltzmann
DQN's), writes the curves as a plot (``cumulative_reward.png``) and leaves TensorBoard logs in ``--output``.
"""

import argparse
import json
import os
import pathlib
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from sb3_policy_shaping.experiments import RunSpec, algorithm_registry, train_run

DEMO_ALGORITHMS = ("dqn", "dps", "tamer")


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Train one run; return what the table and the plot need."""
    result = train_run(spec)
    name = algorithm_registry()[spec.algorithm][0]
    return {
        "algorithm": name,
        "seed": spec.seed,
        "cumulative_rewards": result.cumulative_rewards,
        "auc": result.auc,
        "wall_time": result.wall_time,
    }


def summarise(results: list[dict[str, Any]], baseline: str = "DQN (Boltzmann)") -> list[dict[str, Any]]:
    """Mean final cumulative reward, AUC and AUC ratio to ``baseline`` per algorithm."""
    rows = []
    algorithms = list(dict.fromkeys(result["algorithm"] for result in results))
    mean_auc = {
        name: float(np.mean([result["auc"] for result in results if result["algorithm"] == name])) for name in algorithms
    }
    for name in algorithms:
        runs = [result for result in results if result["algorithm"] == name]
        finals = [result["cumulative_rewards"][-1] for result in runs]
        rows.append(
            {
                "algorithm": name,
                "seeds": len(runs),
                "final_cumulative_reward": float(np.mean(finals)),
                "final_min": float(np.min(finals)),
                "final_max": float(np.max(finals)),
                "auc": mean_auc[name],
                "auc_ratio": mean_auc[name] / mean_auc[baseline] if mean_auc.get(baseline) else float("nan"),
                "steps_per_second": float(np.mean([len(r["cumulative_rewards"]) / r["wall_time"] for r in runs])),
            }
        )
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    header = "| algorithm | seeds | cumulative reward (mean, min-max) | AUC | AUC / DQN | steps/s |"
    lines = [header, "|---|---:|---:|---:|---:|---:|"]
    for row in rows:
        lines.append(
            f"| {row['algorithm']} | {row['seeds']} | {row['final_cumulative_reward']:.0f} "
            f"({row['final_min']:.0f}-{row['final_max']:.0f}) | {row['auc']:.4g} | {row['auc_ratio']:.2f} | "
            f"{row['steps_per_second']:.0f} |"
        )
    return "\n".join(lines)


def plot_curves(results: list[dict[str, Any]], path: pathlib.Path, title: str) -> None:
    """Mean cumulative reward per algorithm with the min-max range over seeds shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(7, 4.5))
    for name in dict.fromkeys(result["algorithm"] for result in results):
        curves = np.stack([result["cumulative_rewards"] for result in results if result["algorithm"] == name])
        steps = np.arange(1, curves.shape[1] + 1)
        axis.plot(steps, curves.mean(axis=0), label=name)
        axis.fill_between(steps, curves.min(axis=0), curves.max(axis=0), alpha=0.2)
    axis.set_xlabel("time step")
    axis.set_ylabel("cumulative reward")
    axis.set_title(title)
    axis.legend()
    axis.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20_000, help="training steps per run (default: 20000)")
    parser.add_argument("--seeds", type=int, default=2, help="seeds per algorithm (default: 2)")
    parser.add_argument("--correctness", type=float, default=1.0, help="feedback correctness P (default: 1.0)")
    parser.add_argument("--feedback-stop", type=int, default=10_000, help="steps with feedback (default: 10000)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes (default: all cores)")
    parser.add_argument("--output", type=pathlib.Path, default=pathlib.Path("demo_runs"), help="output folder")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.seeds < 1 or args.workers < 1:
        parser.error("--steps, --seeds and --workers must be >= 1")
    if not 0.0 <= args.correctness <= 1.0:
        parser.error("--correctness must be in [0, 1]")
    if args.feedback_stop < 0:
        parser.error("--feedback-stop must be >= 0")

    args.output.mkdir(parents=True, exist_ok=True)
    tensorboard_log = str(args.output / "tensorboard")
    runs = [
        RunSpec(algorithm, seed, args.steps, args.correctness, args.feedback_stop, tensorboard_log=tensorboard_log)
        for seed in range(args.seeds)
        for algorithm in DEMO_ALGORITHMS
    ]
    algorithm_registry()  # import the algorithms before the workers fork
    print(
        f"Training {len(runs)} runs ({len(DEMO_ALGORITHMS)} algorithms x {args.seeds} seeds) of {args.steps} steps "
        f"on DiscreteSparseReacher-v0 with {args.workers} workers (P = C = {args.correctness})...",
        flush=True,
    )
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = []
        for result in pool.map(run_one, runs):
            print(f"  {result['algorithm']}, seed {result['seed']}: cumulative reward {result['cumulative_rewards'][-1]:.0f}")
            results.append(result)
    rows = summarise(results)
    table = format_table(rows)
    print()
    print(table)
    plot_path = args.output / "cumulative_reward.png"
    plot_curves(results, plot_path, f"DiscreteSparseReacher-v0, P = {args.correctness}, {args.seeds} seeds")
    (args.output / "summary.md").write_text(table + "\n")
    (args.output / "summary.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(f"\nDone in {time.perf_counter() - start:.0f} s. Plot: {plot_path}")
    print(f"TensorBoard: tensorboard --logdir {tensorboard_log}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
