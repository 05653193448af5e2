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
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class DemoRun:
    algorithm: str
    seed: int
    steps: int
    correctness: float
    feedback_stop: int
    tensorboard_log: str


def _algorithms() -> dict[str, Callable[..., Any]]:
    from sb3_policy_shaping import BoltzmannDQN, PolicyShapingDQN

    algorithms: dict[str, Callable[..., Any]] = {"DQN (Boltzmann)": BoltzmannDQN, "DPS": PolicyShapingDQN}
    try:
        from sb3_policy_shaping import TamerDQN  # type: ignore[attr-defined]

        algorithms["DQN-TAMER"] = TamerDQN
    except ImportError:
        pass
    return algorithms


def run_one(run: DemoRun) -> dict[str, Any]:
    """Train one algorithm with one seed; return its reward curve and wall time."""
    import torch as th

    from sb3_policy_shaping import SPARSE_REACHER_ID, BoltzmannDQN
    from sb3_policy_shaping.common.monitoring import RewardCurveCallback, area_under_curve
    from sb3_policy_shaping.teachers import NoisyTeacher, load_reacher_oracle

    th.set_num_threads(1)
    algorithm = _algorithms()[run.algorithm]
    kwargs: dict[str, Any] = {}
    if algorithm is not BoltzmannDQN:
        kwargs["teacher"] = NoisyTeacher(load_reacher_oracle(), correctness=run.correctness, seed=run.seed)
        kwargs["feedback_stop"] = run.feedback_stop
        if "consistency" in algorithm.__init__.__code__.co_varnames:
            kwargs["consistency"] = run.correctness
    model = algorithm("MlpPolicy", SPARSE_REACHER_ID, seed=run.seed, tensorboard_log=run.tensorboard_log, **kwargs)
    curve = RewardCurveCallback()
    start = time.perf_counter()
    name = run.algorithm.split(" ")[0].replace("-", "_")
    model.learn(run.steps, callback=curve, tb_log_name=f"{name}_seed{run.seed}")
    wall_time = time.perf_counter() - start
    cumulative = curve.cumulative_rewards
    return {
        "algorithm": run.algorithm,
        "seed": run.seed,
        "cumulative_rewards": cumulative,
        "auc": area_under_curve(cumulative),
        "wall_time": wall_time,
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
        DemoRun(name, seed, args.steps, args.correctness, args.feedback_stop, tensorboard_log)
        for seed in range(args.seeds)
        for name in _algorithms()
    ]
    print(
        f"Training {len(runs)} runs ({len(_algorithms())} algorithms x {args.seeds} seeds) of {args.steps} steps "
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
