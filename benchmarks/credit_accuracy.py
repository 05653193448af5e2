"""
How often a key press credited by each reaction-time density labels the right thing, without a browser: a scripted
person's presses timed against a real trajectory of the sparse Reacher.

    python benchmarks/credit_accuracy.py [--steps 2000] [--fps 20] [--seed 0]

DPS taught by the bundled oracle runs ``--steps`` steps (its observations and actions are the frames shown at
``--fps``). Two scripted people judge them with the oracle (always right): ``every_frame`` judges every frame and
presses 0.27 +- 0.03 s after it appeared (normal: the page's own delays included); ``person_like`` judges 10% of
the frames at random and presses after a log-normal reaction time (median 0.4 s, sd 0.15 s). Each press is credited
by each density (``human.credit``), the way ``HumanFeedbackCallback`` credits it (frames below the minimum weight
dropped; with one frame credited, a press about a frame already labelled replaces that label: the last press wins).
Printed, per trainer and density: the share of the credited weight whose label is right for the (observation,
action) it lands on, and the share of presses lost to the last-press-wins rule; and a bound no credit that keeps
every press and credits them from their times can pass (``order_bound``: told the frames judged, the k-th press
credited to the k-th). Chance is the oracle's positive rate on the trajectory.
"""

import argparse

import numpy as np

from sb3_policy_shaping import SPARSE_REACHER_ID, PolicyShapingDQN
from sb3_policy_shaping.human.credit import MIN_CREDIT_WEIGHT, GammaDensity, PointDensity, UniformDensity
from sb3_policy_shaping.teachers import load_reacher_oracle

DENSITIES = {
    "point 0.25 s": PointDensity(0.25),
    "point 0.27 s": PointDensity(0.27),
    "point 0.4 s": PointDensity(0.4),
    "gamma (TAMER)": GammaDensity(),
    "uniform (TAMER)": UniformDensity(),
}


def trajectory(steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The observations and actions of DPS taught by the oracle (what a page would have shown)."""
    from stable_baselines3.common.callbacks import BaseCallback

    observations, actions = [], []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            observations.append(self.model.current_observations()[0].copy())
            actions.append(int(self.locals["actions"][0]))
            return True

    model = PolicyShapingDQN("MlpPolicy", SPARSE_REACHER_ID, teacher=load_reacher_oracle(), feedback_stop=steps, seed=seed)
    model.learn(steps, callback=Record())
    return np.asarray(observations), np.asarray(actions)


def presses(trainer: str, n: int, fps: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The frames judged and when each press comes (seconds), in the order of the presses."""
    tail = int(2 * fps)
    if trainer == "every_frame":
        judged = np.arange(n - tail)
        delays = np.maximum(0.05, rng.normal(0.27, 0.03, len(judged)))
    else:
        judged = np.sort(rng.choice(np.arange(n - tail), (n - tail) // 10, replace=False))
        sigma = np.sqrt(np.log(1 + (0.15 / 0.4) ** 2))
        delays = 0.4 * np.exp(rng.normal(0.0, sigma, len(judged)))
    pressed = judged / fps + delays
    order = np.argsort(pressed)
    return judged[order], pressed[order]


def credit_accuracy(truth: np.ndarray, judged: np.ndarray, pressed: np.ndarray, fps: float, density) -> tuple[float, float]:
    """The share of credited weight whose label is right where it lands, and the share of presses lost."""
    times = np.arange(len(truth)) / fps
    labelled: set[int] = set()
    right = total = 0.0
    lost = 0
    for frame, at in zip(judged, pressed):
        shown = np.flatnonzero(times <= at)
        intervals = np.stack([at - times[shown], np.maximum(at - times[shown] - 1 / fps, 0.0)], axis=1)
        intervals[-1, 1] = 0.0  # (the frame on screen)
        weights = density.weights(intervals)
        kept = weights >= MIN_CREDIT_WEIGHT
        if not kept.any():
            lost += 1
            continue
        frames, weights = shown[kept], weights[kept]
        top = int(frames[np.argmax(weights)])
        if len(frames) == 1 and top in labelled:  # (the last press wins: the earlier label is replaced)
            lost += 1
            continue
        labelled.add(top)
        right += float(((truth[frames] == truth[frame]) * weights).sum())
        total += float(weights.sum())
    return right / total, lost / len(judged)


def order_bound(truth: np.ndarray, judged: np.ndarray) -> float:
    """
    The most a credit that keeps every press, one frame each, can get right from the press times: it is told which
    frames were judged and credits the k-th press to the k-th of them (press times say no more than the presses'
    order). The share of labels right. (A credit that drops the presses it cannot place may be right more often, on
    fewer labels.)
    """
    return float(np.mean(truth[np.sort(judged)] == truth[judged]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="frames of the trajectory (default: 2000)")
    parser.add_argument("--fps", type=float, default=20.0, help="frames a second (default: 20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of DPS and of the presses (default: 0)")
    args = parser.parse_args()
    observations, actions = trajectory(args.steps, args.seed)
    truth = load_reacher_oracle().label(observations, actions).astype(int)
    print(
        f"{args.steps} frames of DPS at {args.fps:g} fps; the oracle calls {truth.mean():.1%} of its actions optimal "
        f"(chance); the actions repeat from one frame to the next {np.mean(actions[1:] == actions[:-1]):.1%} of the time"
    )
    print("| trainer | credit | labels right where they land | presses lost (last press wins) |")
    print("|---|---|---:|---:|")
    for trainer in ("every_frame", "person_like"):
        rng = np.random.default_rng(args.seed)
        judged, pressed = presses(trainer, len(truth), args.fps, rng)
        for name, density in DENSITIES.items():
            right, lost = credit_accuracy(truth, judged, pressed, args.fps, density)
            print(f"| {trainer} | {name} | {right:.1%} | {lost:.1%} |")
        swapped = np.mean(np.diff(judged) < 0)
        print(
            f"| {trainer} | bound: k-th press, k-th frame judged ({swapped:.1%} of presses out of order) | "
            f"{order_bound(truth, judged):.1%} | 0.0% |"
        )


if __name__ == "__main__":
    main()
