"""
The whole loop with a person's part played by a script in a real browser: DPS taught through the teaching page.

    python benchmarks/human_loop.py [--seeds 5] [--steps 30000] [--feedback-steps 2000] [--fps 20] [--correctness 1.0]

For each seed, ``PolicyShapingDQN`` trains on DiscreteSparseReacher-v0 with a ``HumanFeedbackCallback``; a scripted
"person" in Chromium (Playwright) opens the page, shows the observation panel, and at every frame it sees reads the
observation and the action taken, decides with the bundled oracle (right with probability ``--correctness``), waits a
human-like reaction time (normal, mean ``--reaction-time``, sd ``--reaction-sd``) and presses the right or wrong key.
The page credits each press to the frame shown ``--reaction-time`` before it (its own clock), so the jitter of the
reaction mislabels some steps, as a person's does. After ``--feedback-steps`` training runs at full speed.

Printed: the mean AUC (area under the cumulative-reward curve) of DPS taught through the page, of the Boltzmann DQN
(no feedback) and of DPS taught in-process by the same oracle with the same number of labels (a teacher that labels
each step of the feedback period with the probability that gives as many labels as the page delivered), each as a
ratio to the Boltzmann DQN's with a one-sided Welch t-test. Needs the human extra, Playwright and /usr/bin/chromium.
"""

import argparse
import json
import os
import pathlib
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from scipy import stats

from sb3_policy_shaping import SPARSE_REACHER_ID, BoltzmannDQN, PolicyShapingDQN
from sb3_policy_shaping.experiments.monitoring import RewardCurveCallback, area_under_curve

# The tests' headless Chromium (tests/browser.py), from the repository's root
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

#: What the page's script is asked at each poll: the step shown, the action taken and the observation it was taken in
READ_PAGE = """() => {
  const action = document.getElementById("action").dataset.action;
  const values = document.getElementById("observation").dataset.values;
  return {step: document.getElementById("step").textContent, action: action, observation: values || null,
          status: document.getElementById("status").textContent};
}"""


class ScriptedPerson:
    """
    Watches the page and labels what it sees: for every new frame, the oracle's verdict on the action shown (flipped
    with probability 1 - correctness), pressed after a reaction time.
    """

    def __init__(self, page, oracle, correctness: float, reaction_time: float, reaction_sd: float, seed: int) -> None:
        self.page, self.oracle, self.correctness = page, oracle, correctness
        self.reaction_time, self.reaction_sd = reaction_time, reaction_sd
        self.rng = np.random.default_rng(seed)
        self.presses = 0

    def run(self, feedback_stop: int, timeout: float) -> None:
        pending: list[tuple[float, str]] = []  # (when to press, key)
        last_step = -1
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            now = time.monotonic()
            while pending and pending[0][0] <= now:
                self.page.keyboard.press(pending.pop(0)[1])
                self.presses += 1
            seen = self.page.evaluate(READ_PAGE)
            if "finished" in seen["status"] or "ended" in seen["status"]:
                return
            step = int(seen["step"]) if seen["step"].strip().isdigit() else -1
            if step > last_step and step < feedback_stop and seen["action"] and seen["observation"]:
                last_step = step
                observation = np.asarray(json.loads(seen["observation"]), dtype=np.float32)
                right = bool(self.oracle.label(observation[None], np.array([int(seen["action"])]))[0])
                if self.rng.random() >= self.correctness:
                    right = not right
                delay = max(0.05, self.rng.normal(self.reaction_time, self.reaction_sd))
                pending.append((now + delay, "ArrowRight" if right else "ArrowLeft"))
                pending.sort()
            time.sleep(0.005)


def taught_through_the_page(seed: int, args: argparse.Namespace) -> dict:
    from playwright.sync_api import sync_playwright
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_policy_shaping.human import HumanFeedbackCallback
    from sb3_policy_shaping.teachers import load_reacher_oracle
    from tests.browser import launch_chromium

    env = make_vec_env(SPARSE_REACHER_ID, n_envs=1, seed=seed, env_kwargs={"render_mode": "rgb_array"})
    model = PolicyShapingDQN("MlpPolicy", env, consistency=args.correctness, feedback_stop=args.feedback_steps, seed=seed)
    callback = HumanFeedbackCallback(
        fps=args.fps,
        feedback_stop=args.feedback_steps,
        reaction_time=args.reaction_time,
        max_presses_per_second=max(20.0, 2 * args.fps),
        trainer="script",
    )
    curve = RewardCurveCallback()
    errors: list[BaseException] = []

    def learn() -> None:
        try:
            model.learn(args.steps, callback=[callback, curve])
        except BaseException as error:  # reported after the browser is closed
            errors.append(error)

    thread = threading.Thread(target=learn, daemon=True)
    start = time.perf_counter()
    thread.start()
    while callback.url is None and thread.is_alive():
        time.sleep(0.02)
    with sync_playwright() as playwright:
        browser = launch_chromium(playwright, args.chromium)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(callback.url)
        page.keyboard.press("o")  # the observation panel
        person = ScriptedPerson(
            page, load_reacher_oracle(), args.correctness, args.reaction_time, args.reaction_sd, seed=1000 + seed
        )
        person.run(args.feedback_steps, timeout=10 * args.feedback_steps / args.fps + 120)
        browser.close()
    thread.join()
    if errors:
        raise errors[0]
    return {
        "seed": seed,
        "auc": area_under_curve(curve.cumulative_rewards),
        "labels": len(model.feedback_buffer),
        "presses": person.presses,
        "refused": callback.refused_labels,
        "wall_time": time.perf_counter() - start,
    }


class AbstainingTeacher:
    """The oracle, right with probability ``correctness``, labelling each step with probability ``rate`` (else NaN)."""

    def __init__(self, rate: float, correctness: float, seed: int) -> None:
        from sb3_policy_shaping.teachers import NoisyTeacher, load_reacher_oracle

        self.teacher = NoisyTeacher(load_reacher_oracle(), correctness=correctness, seed=seed)
        self.observation_space = self.teacher.observation_space
        self.rate, self.rng = rate, np.random.default_rng(seed + 1)

    def label(self, observations, actions):
        labels = self.teacher.label(observations, actions)
        return np.where(self.rng.random(len(labels)) < self.rate, labels, np.nan)


def baseline_run(seed: int, steps: int) -> float:
    curve = RewardCurveCallback()
    BoltzmannDQN("MlpPolicy", SPARSE_REACHER_ID, seed=seed).learn(steps, callback=curve)
    return area_under_curve(curve.cumulative_rewards)


def in_process_run(seed: int, steps: int, feedback_steps: int, rate: float, correctness: float) -> tuple[float, int]:
    curve = RewardCurveCallback()
    teacher = AbstainingTeacher(rate, correctness, seed)
    model = PolicyShapingDQN(
        "MlpPolicy", SPARSE_REACHER_ID, teacher=teacher, consistency=correctness, feedback_stop=feedback_steps, seed=seed
    )
    model.learn(steps, callback=curve)
    return area_under_curve(curve.cumulative_rewards), len(model.feedback_buffer)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="seeds per algorithm (default: 5)")
    parser.add_argument("--steps", type=int, default=30_000, help="training steps per run (default: 30000)")
    parser.add_argument("--feedback-steps", type=int, default=2000, help="steps taught through the page (default: 2000)")
    parser.add_argument("--fps", type=float, default=20.0, help="frames per second while teaching (default: 20)")
    parser.add_argument("--correctness", type=float, default=1.0, help="P: how often the scripted person is right")
    parser.add_argument("--reaction-time", type=float, default=0.25, help="mean reaction time in seconds (default: 0.25)")
    parser.add_argument("--reaction-sd", type=float, default=0.03, help="its standard deviation (default: 0.03)")
    parser.add_argument("--chromium", default="/usr/bin/chromium", help="the browser Playwright drives")
    parser.add_argument("--results", type=pathlib.Path, default=None, help="write the runs there (JSON)")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    seeds = list(range(args.seeds))
    with ProcessPoolExecutor(max_workers=1) as pool:  # the baseline on the other core while the page runs here
        baseline_futures = [pool.submit(baseline_run, seed, args.steps) for seed in seeds]
        taught = []
        for seed in seeds:
            taught.append(taught_through_the_page(seed, args))
            run = taught[-1]
            print(
                f"seed {seed}: {run['labels']} labels from {run['presses']} key presses ({run['refused']} refused), "
                f"AUC {run['auc']:.4g}, {run['wall_time']:.0f} s",
                flush=True,
            )
        baseline = np.array([future.result() for future in baseline_futures])
        rate = min(1.0, float(np.mean([run["labels"] for run in taught])) / args.feedback_steps)
        in_process = [
            pool.submit(in_process_run, seed, args.steps, args.feedback_steps, rate, args.correctness) for seed in seeds
        ]
        in_process_results = [future.result() for future in in_process]
    page_aucs = np.array([run["auc"] for run in taught])
    oracle_aucs = np.array([auc for auc, _ in in_process_results])
    mean_labels = np.mean([run["labels"] for run in taught])
    print(
        f"\n{args.steps} steps, {args.seeds} seeds, P = C = {args.correctness}, {args.feedback_steps} steps taught at "
        f"{args.fps:g} fps, reaction time {args.reaction_time} +- {args.reaction_sd} s; AUC ratio to the Boltzmann DQN"
    )
    print("| teacher | labels (mean) | mean AUC (sd) | AUC / DQN | one-sided Welch p |")
    print("|---|---:|---:|---:|---:|")
    print(f"| none (Boltzmann DQN) | 0 | {baseline.mean():.4g} ({baseline.std(ddof=1):.2g}) | 1.00 | |")
    for name, aucs, labels in (
        ("scripted person through the page", page_aucs, mean_labels),
        ("the oracle in-process, as many labels", oracle_aucs, np.mean([n for _, n in in_process_results])),
    ):
        p = stats.ttest_ind(aucs, baseline, equal_var=False, alternative="greater").pvalue
        print(
            f"| {name} | {labels:.0f} | {aucs.mean():.4g} ({aucs.std(ddof=1):.2g}) | "
            f"{aucs.mean() / baseline.mean():.2f} | {p:.2g} |"
        )
    if args.results is not None:
        args.results.write_text(
            json.dumps(
                {
                    "arguments": {k: str(v) if isinstance(v, pathlib.Path) else v for k, v in vars(args).items()},
                    "page": taught,
                    "baseline": baseline.tolist(),
                    "in_process": [{"auc": auc, "labels": n} for auc, n in in_process_results],
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
