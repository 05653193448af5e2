"""
DPS, DQN-TAMER and the Boltzmann DQN on every task with a bundled oracle: does policy shaping help beyond the
paper's sparse Reacher?

    python benchmarks/tasks.py [--tasks CartPole-v1 Acrobot-v1 MountainCar-v0] [--seeds 5] [--steps 100000]
        [--correctness 1.0 0.75 0.6] [--oracle-rule tolerance] [--results benchmarks/results/tasks.json]
        [--plot docs/images/tasks.png]

For each task: the task's bundled oracle (``train-oracle --env``) labels every step of the first 10% of
``--steps`` (flipped with probability 1 - P, C = P; an action is optimal within the paper's 2.5% of the best
Q-value, or with ``--oracle-rule greedy`` only where it is the oracle's greedy action), default hyper-parameters,
``--seeds`` seeds, every run through the batched engine (one process). These tasks reward every step (CartPole
+1, Acrobot and MountainCar -1 until the goal), so the paper's area under the cumulative-reward curve hardly
differs between runs; the measure is the mean episode return over the whole run (the area under the learning curve
in episodes). Printed per task and P: that measure for DPS and DQN-TAMER beside the Boltzmann DQN's, their gain
over it ((R - R_DQN) / |R_DQN|: negative returns would make a ratio read backwards) and a one-sided Welch p for
"greater". The plot shows the learning curves in episodes (the mean return of the episodes that ended in each
fiftieth of the steps, averaged over the seeds), one panel per task, at the first P: the cumulative reward, the
paper's figure, is a straight line on these tasks.
"""

import argparse
import json
import pathlib
import time

import numpy as np

from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.experiments import RunSpec
from sb3_policy_shaping.experiments.statistics import one_sided_welch
from sb3_policy_shaping.experiments.sweep import execute_batch

NAMES = {"dps": "DPS", "tamer": "DQN-TAMER", "dqn": "Boltzmann DQN"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
    parser.add_argument("--seeds", type=int, default=5, help="seeds per algorithm and P (default: 5)")
    parser.add_argument("--steps", type=int, default=100_000, help="steps per run (default: 100000)")
    parser.add_argument("--correctness", type=float, nargs="+", default=[1.0, 0.75, 0.6], help="values of P")
    parser.add_argument("--oracle-rule", choices=("tolerance", "greedy"), default="tolerance", help="2.5%% or greedy")
    parser.add_argument("--results", type=pathlib.Path, default=None, help="write every run's AUC and curve there (JSON)")
    parser.add_argument("--plot", type=pathlib.Path, default=None, help="write the figure there (PNG)")
    args = parser.parse_args()
    if args.seeds < 2 or args.steps < 10:
        parser.error("--seeds must be >= 2 and --steps >= 10")
    feedback_stop = args.steps // 10
    rows, curves = [], {}
    print(
        f"{args.steps} steps, feedback on the first {feedback_stop}, {args.seeds} seeds, C = P, default settings, "
        f"oracle rule: {args.oracle_rule}"
    )
    print("| task | P | DQN mean return | DPS mean return | DPS gain | p | DQN-TAMER mean return | DQN-TAMER gain | p |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for task in args.tasks:
        start = time.perf_counter()
        common: dict = dict(steps=args.steps, feedback_stop=feedback_stop, env_id=task)
        baseline = execute_batch([RunSpec("dqn", seed, **common) for seed in range(args.seeds)])
        teacher = (("oracle_tolerance", 0.0),) if args.oracle_rule == "greedy" else ()
        runs = {("dqn", None): baseline}
        for algorithm in ("dps", "tamer"):  # (every P of an algorithm in one batch: the engine takes P run by run)
            specs = [
                RunSpec(algorithm, seed, correctness=p, teacher=teacher, **common)
                for p in args.correctness
                for seed in range(args.seeds)
            ]
            records = execute_batch(specs)
            for p in args.correctness:
                runs[(algorithm, p)] = [r for r, spec in zip(records, specs) if spec.correctness == p]
        crashed = [r for records in runs.values() for r in records if r["status"] != "ok"]
        if crashed:
            raise SystemExit(f"{task}: a run crashed: {crashed[0].get('error')}")
        dqn = np.array([r["mean_episode_return"] for r in baseline])
        for p in args.correctness:
            row = {"task": task, "correctness": p, "dqn_return": dqn.tolist(), "dqn_auc": [r["auc"] for r in baseline]}
            line = f"| {task} | {p:g} | {dqn.mean():.4g} |"  # (mean episode return, averaged over the seeds)
            for algorithm in ("dps", "tamer"):
                returns = np.array([r["mean_episode_return"] for r in runs[(algorithm, p)]])
                gain = float((returns.mean() - dqn.mean()) / abs(dqn.mean()))
                p_value = one_sided_welch(returns, dqn)
                row.update(
                    {
                        f"{algorithm}_return": returns.tolist(),
                        f"{algorithm}_auc": [r["auc"] for r in runs[(algorithm, p)]],
                        f"{algorithm}_gain": gain,
                        f"{algorithm}_p": p_value,
                    }
                )
                line += f" {returns.mean():.4g} | {gain:+.1%} | {p_value:.2g} |"
            rows.append(row)
            print(line, flush=True)
        first = args.correctness[0]
        curves[task] = {}
        for (algorithm, p), records in runs.items():
            if p not in (None, first):
                continue
            values = np.array(
                [[np.nan if v is None else v for v in r["episode_curve"]["mean_return"]] for r in records], dtype=float
            )
            curves[task][NAMES[algorithm]] = {
                "steps": records[0]["episode_curve"]["steps"],
                "mean": [None if np.isnan(v) else float(v) for v in np.nanmean(values, axis=0)],
            }
        rows[-1]["seconds"] = time.perf_counter() - start
    if args.results is not None:
        content = (json.dumps({"arguments": vars(args) | {"results": str(args.results), "plot": str(args.plot)},
                               "rows": rows, "curves": curves}, indent=1) + "\n").encode()  # fmt: skip
        atomic_write(args.results, lambda file: file.write(content))
        print(f"written to {args.results}")
    if args.plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        figure, axes = plt.subplots(1, len(curves), figsize=(4.5 * len(curves), 3.6), squeeze=False)
        for axis, (task, lines) in zip(axes[0], curves.items()):
            for name, line in lines.items():
                axis.plot(line["steps"], [np.nan if v is None else v for v in line["mean"]], label=name)
            axis.set_title(f"{task} (P = {args.correctness[0]:g})")
            axis.set_xlabel("step")
            axis.axvline(feedback_stop, color="grey", linestyle=":", linewidth=1)
        axes[0][0].set_ylabel(f"episode return ({args.seeds} seeds)")
        axes[0][0].legend()
        figure.tight_layout()
        figure.savefig(args.plot, dpi=100)
        print(f"figure written to {args.plot}")


if __name__ == "__main__":
    main()
