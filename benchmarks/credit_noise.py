"""
What a credit error costs: DPS taught in-process on the first ``--feedback-steps`` steps, a label on every one of
them, with the errors a press credited to the wrong frame brings, against the same labels without them.

    python benchmarks/credit_noise.py [--seeds 5] [--steps 30000] [--feedback-steps 2000]
        [--noise P=1 P=0.98 P=0.95 P=0.9 neighbour=0.24] [--workers 2] [--json PATH]

``P=x``: the oracle's verdict on each step, flipped with probability 1 - x, independently (C = x). ``neighbour=q``:
with probability q the label of a step is the oracle's verdict on the step before it (a press credited one frame
off, as when two presses of a fast trainer come in the other order; C = 1, as the page-taught runs of
``human_loop.py``). That model is close, not exact: a swapped pair gives one label about the step before and one
about the step after, together; here each step draws its own, always the step before (across an episode's end too).
``P=1`` labels every step right: the protocol of the in-process runs of ``human_loop.py``'s every-frame trainer,
which label the steps it judged (nearly every one). Beside them the Boltzmann DQN, same seeds. Printed: per noise,
the share of labels that differ from the step's own verdict, the mean AUC over the DQN's and over the clean labels'
(``P=1``), with a one-sided Welch p of "worse than the clean labels". ``--json`` writes one row per noise
(``noise``, ``seeds``, ``wrong``, ``auc``, ``dqn_auc``, ``over_dqn``, ``over_clean``, ``p_worse_than_clean``).
"""

import argparse
import json
import pathlib
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from human_loop import baseline_run

from sb3_policy_shaping import SPARSE_REACHER_ID, PolicyShapingDQN
from sb3_policy_shaping.experiments.monitoring import RewardCurveCallback, area_under_curve
from sb3_policy_shaping.experiments.statistics import one_sided_welch
from sb3_policy_shaping.teachers import NoisyTeacher, load_reacher_oracle

CLEAN = "P=1"


class NeighbourTeacher:
    """The oracle's verdict on each step, or with probability ``q`` its verdict on the step before (one frame off)."""

    def __init__(self, q: float, seed: int) -> None:
        self.oracle = load_reacher_oracle()
        self.observation_space = self.oracle.observation_space
        self.q, self.rng = q, np.random.default_rng(seed)
        self.previous: tuple[np.ndarray, np.ndarray] | None = None
        self.wrong = self.given = 0

    def label(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        own = self.oracle.label(observations, actions)
        labels = own
        if self.previous is not None and self.rng.random() < self.q:
            labels = self.oracle.label(*self.previous)
        self.previous = (observations.copy(), actions.copy())
        self.wrong += int((labels != own).sum())
        self.given += len(actions)
        return labels.astype(np.float32)


class CountingNoisyTeacher(NoisyTeacher):
    """``NoisyTeacher``, counting the labels it flips."""

    wrong = given = 0

    def flips(self, n: int) -> np.ndarray:
        flipped = super().flips(n)
        self.wrong += int(flipped.sum())
        self.given += n
        return flipped


def parse_noise(noise: str) -> tuple[str, float]:
    kind, _, value = noise.partition("=")
    if kind not in ("P", "neighbour") or not value:
        raise argparse.ArgumentTypeError(f"--noise: P=<x> or neighbour=<q>, got {noise!r}")
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--noise: P=<x> or neighbour=<q>, got {noise!r}") from None
    if not 0 <= number <= 1:
        raise argparse.ArgumentTypeError(f"--noise: {kind} must be in [0, 1], got {value}")
    return kind, number


def noise_option(noise: str) -> str:
    """``--noise``'s type: a noise ``parse_noise`` reads, kept as written."""
    parse_noise(noise)
    return noise


def run(noise: str | None, seed: int, steps: int, feedback_steps: int) -> tuple[str | None, int, float, float]:
    """One run: its AUC and the share of its labels that differ from the step's own verdict (``None``: the DQN)."""
    if noise is None:
        return None, seed, baseline_run(seed, steps), 0.0
    curve = RewardCurveCallback()
    kind, value = parse_noise(noise)
    teacher: NeighbourTeacher | CountingNoisyTeacher
    if kind == "P":
        teacher, consistency = CountingNoisyTeacher(load_reacher_oracle(), value, seed=seed), value
    else:
        teacher, consistency = NeighbourTeacher(value, seed), 1.0
    model = PolicyShapingDQN(
        "MlpPolicy", SPARSE_REACHER_ID, teacher=teacher, consistency=consistency, feedback_stop=feedback_steps, seed=seed
    )
    model.learn(steps, callback=curve)
    return noise, seed, area_under_curve(curve.cumulative_rewards), teacher.wrong / max(teacher.given, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0..n-1 (default: 5)")
    parser.add_argument("--steps", type=int, default=30_000, help="steps of each run (default: 30000)")
    parser.add_argument("--feedback-steps", type=int, default=2000, help="steps labelled (default: 2000)")
    parser.add_argument(
        "--noise",
        nargs="+",
        type=noise_option,
        default=[CLEAN, "P=0.98", "P=0.95", "P=0.9", "neighbour=0.24"],
        help="the label noises: P=<x> (flipped with probability 1 - x) or neighbour=<q> (the step before's, q)",
    )
    parser.add_argument("--workers", type=int, default=2, help="runs at once (default: 2)")
    parser.add_argument("--json", type=pathlib.Path, help="write the rows here")
    args = parser.parse_args()
    if CLEAN not in args.noise:
        args.noise = [CLEAN, *args.noise]
    jobs = [(noise, seed) for noise in [None, *args.noise] for seed in range(args.seeds)]
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(run, noise, seed, args.steps, args.feedback_steps) for noise, seed in jobs]
        results = [future.result() for future in futures]
    auc = {noise: np.array([r[2] for r in results if r[0] == noise]) for noise in [None, *args.noise]}
    wrong = {noise: float(np.mean([r[3] for r in results if r[0] == noise])) for noise in args.noise}
    rows = [
        {
            "noise": noise,
            "seeds": args.seeds,
            "steps": args.steps,
            "feedback_steps": args.feedback_steps,
            "wrong": wrong[noise],
            "auc": auc[noise].tolist(),
            "dqn_auc": auc[None].tolist(),
            "over_dqn": float(auc[noise].mean() / auc[None].mean()),
            "over_clean": float(auc[noise].mean() / auc[CLEAN].mean()),
            "p_worse_than_clean": None if noise == CLEAN else one_sided_welch(auc[CLEAN], auc[noise]),
        }
        for noise in args.noise
    ]
    print(f"{args.seeds} seeds, {args.feedback_steps} steps labelled of {args.steps}")
    print("| labels | wrong | AUC / DQN | AUC / clean labels (p worse) |")
    print("|---|---:|---:|---:|")
    for row in rows:
        p = "" if row["p_worse_than_clean"] is None else f" ({row['p_worse_than_clean']:.2g})"
        print(f"| {row['noise']} | {row['wrong']:.1%} | {row['over_dqn']:.2f} | {row['over_clean']:.0%}{p} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
