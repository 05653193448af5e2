"""
The whole loop with a person's part played by a script in a real browser: DPS taught through the teaching page.

    python benchmarks/human_loop.py [--seeds 5] [--steps 30000] [--feedback-steps 2000] [--fps 20 10]
        [--trainer every_frame person_like] [--credit point gamma_fit ...] [--advice-rate 0.1]
        [--page-consistency auto] [--json PATH]

For each trainer, fps, credit and seed, ``PolicyShapingDQN`` trains on DiscreteSparseReacher-v0 with a
``HumanFeedbackCallback``; a scripted "person" in Chromium (Playwright) opens the page, shows the observation panel,
reads the observation and the action shown, decides with the bundled oracle and presses a key after a reaction time
(see ``ScriptedPerson``: ``every_frame`` judges every frame, always right by default; ``person_like`` judges at most
twice a second, is right with probability 0.9 by default; either names the right action, a digit, on
``--advice-rate`` of its judgements: by default a tenth for ``person_like``, none for ``every_frame``). The page
names the frames shown before each press and the callback credits the press to them by ``--credit`` (``CREDITS``);
advice labels the named action 1 and each other one 0 at half weight. The page-taught DPS has C = P unless
``--page-consistency`` says otherwise (a number, or "auto": estimated from the labels, credit errors included).
After ``--feedback-steps`` training runs at full speed.

Beside each: the Boltzmann DQN (no feedback), and DPS taught in-process on the very steps the script judged, with its
verdicts (its mistakes kept): the labels without the credit's errors. Printed: a table with each row's mean AUCs as
ratios (through the page / DQN, in-process / DQN, through the page / in-process) and a one-sided Welch p of the page
runs against the DQN's. ``--json`` appends one row per trainer, fps and credit to a JSON list (the keys ``trainer``,
``fps``, ``credit``, ``seeds``, ``labels``, ``presses``, ``page_auc``, ``dqn_auc``, ``in_process_auc``,
``page_over_dqn``, ``page_over_in_process``, ...). Needs the human extra, Playwright and /usr/bin/chromium.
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

from sb3_policy_shaping import SPARSE_REACHER_ID, BoltzmannDQN, PolicyShapingDQN
from sb3_policy_shaping.experiments.monitoring import RewardCurveCallback, area_under_curve
from sb3_policy_shaping.experiments.statistics import one_sided_welch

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
    Watches the page and labels what it sees. ``"every_frame"``: every new frame, the oracle's verdict on the action
    shown (flipped with probability 1 - correctness), pressed after a normal reaction time (``reaction_time`` +-
    ``reaction_sd``). ``"person_like"``: judges a frame at most every ``judge_interval`` seconds, the frames a person
    would pick (when the action shown changes, else at random), presses after a log-normal reaction time (median
    ``reaction_time``, sd ``reaction_sd``), misses ``miss_rate`` of the frames it meant to judge. Either gives advice
    (the digit of an action the oracle calls optimal) instead of a critique on ``advice_rate`` of its judgements.

    ``meant`` records, for each press, the step judged, the action shown there, the verdict on it, whether it was
    a mistake and the action advised (-1: a critique): what an in-process teacher with no credit error gives on the
    same steps.
    """

    def __init__(self, page, oracle, args: argparse.Namespace, trainer: str, seed: int) -> None:
        self.page, self.oracle, self.trainer = page, oracle, trainer
        self.correctness = args.correctness
        self.reaction_time, self.reaction_sd = reaction_time_of(args, trainer)
        self.judge_interval, self.miss_rate, self.advice_rate = args.judge_interval, args.miss_rate, args.advice_rate
        self.rng = np.random.default_rng(seed)
        self.presses = 0
        self.meant: list[tuple[int, int, int, bool, int]] = []

    def delay(self) -> float:
        if self.trainer == "every_frame":
            return max(0.05, self.rng.normal(self.reaction_time, self.reaction_sd))
        sigma = np.sqrt(np.log(1.0 + (self.reaction_sd / self.reaction_time) ** 2))  # (median reaction_time, sd reaction_sd)
        return float(self.reaction_time * np.exp(self.rng.normal(0.0, sigma)))

    def judges(self, now: float, action: int, last_action: int | None, last_judged: float) -> bool:
        if self.trainer == "every_frame":
            return True
        if now - last_judged < self.judge_interval:
            return False
        wants = action != last_action or self.rng.random() < 0.1  # (a change of action draws the eye; else now and then)
        return wants and self.rng.random() >= self.miss_rate

    def run(self, feedback_stop: int, timeout: float) -> None:
        pending: list[tuple[float, str]] = []  # (when to press, key)
        last_step, last_action, last_judged = -1, None, -np.inf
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
                action = int(seen["action"])
                judged = self.judges(now, action, last_action, last_judged)
                last_action = action
                if judged:
                    last_judged = now
                    observation = np.asarray(json.loads(seen["observation"]), dtype=np.float32)
                    q_values = self.oracle.q_values(observation[None])
                    right = bool(self.oracle.label_given(q_values, np.array([action]))[0])
                    mistake = self.rng.random() >= self.correctness
                    right = right != mistake
                    key, advised = ("g" if right else "b"), -1
                    if self.advice_rate > 0 and self.rng.random() < self.advice_rate:  # (no draw without advice)
                        advised = advice_of(self.oracle.optimal_given(q_values)[0], mistake, self.rng)
                        key = str(advised)
                    self.meant.append((step, action, int(right), bool(mistake), advised))
                    pending.append((now + self.delay(), key))
                    pending.sort()
            time.sleep(0.005)


def advice_of(optimal: np.ndarray, mistaken: bool, rng: np.random.Generator) -> int:
    """The action a person names, as ``AdviceTeacher`` does: one the oracle calls optimal (``optimal``, a mask over
    the actions) or, when mistaken, one it does not (if there is one)."""
    return int(rng.choice(np.flatnonzero(~optimal if mistaken and not optimal.all() else optimal)))


def reaction_time_of(args: argparse.Namespace, trainer: str) -> tuple[float, float]:
    """The scripted person's reaction time (mean or median) and its sd, in seconds."""
    if trainer == "every_frame":
        return args.reaction_time, args.reaction_sd
    return args.person_reaction_time, args.person_reaction_sd


#: The credits measured (``--credit``): the callback's settings for each
CREDITS = {
    "point": {"credit": "point", "fit_reaction_time": False},
    "point_fit": {"credit": "point", "fit_reaction_time": True},
    "gamma": {"credit": "gamma", "fit_reaction_time": False},
    "gamma_fit": {"credit": "gamma", "fit_reaction_time": True},
    "uniform": {"credit": "uniform", "fit_reaction_time": False},
}


def taught_through_the_page(seed: int, args: argparse.Namespace, trainer: str, fps: float, credit: str) -> dict:
    from playwright.sync_api import sync_playwright
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_policy_shaping.human import HumanFeedbackCallback
    from sb3_policy_shaping.teachers import load_reacher_oracle
    from tests.browser import launch_chromium

    env = make_vec_env(SPARSE_REACHER_ID, n_envs=1, seed=seed, env_kwargs={"render_mode": "rgb_array"})
    model = PolicyShapingDQN("MlpPolicy", env, consistency=args.page_consistency, feedback_stop=args.feedback_steps, seed=seed)
    callback = HumanFeedbackCallback(
        fps=fps,
        feedback_stop=args.feedback_steps,
        reaction_time=reaction_time_of(args, trainer)[0],  # ("point": the script's own mean or median)
        max_presses_per_second=max(20.0, 2 * fps),
        trainer="script",
        **CREDITS[credit],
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
        person = ScriptedPerson(page, load_reacher_oracle(), args, trainer, seed=1000 + seed)
        person.run(args.feedback_steps, timeout=10 * args.feedback_steps / fps + 120)
        browser.close()
    thread.join()
    if errors:
        raise errors[0]
    return {
        "seed": seed,
        "auc": area_under_curve(curve.cumulative_rewards),
        "labels": len(model.feedback_buffer),
        "presses": callback.presses,
        "keys_pressed": person.presses,
        "refused": callback.refused_labels,
        "meant": person.meant,
        "reaction_time": callback.density_of("script").median,
        "wall_time": time.perf_counter() - start,
    }


class MeantStepsTeacher:
    """
    The scripted person's verdicts, in-process and with no credit error: at the ``k``-th step it is asked about
    (one environment, every step asked: step ``k``), the oracle's label of the action taken on the steps the person
    critiqued, flipped where the person's verdict was (``flip_steps``), no label (NaN) on the others; and on the
    steps the person gave advice, the oracle's advice about this run's observation (an optimal action, a wrong one
    where the person's advice was), stored as the page stores it (``advice_others_weight``). (This run's states are
    not the page run's: the person's own advised action would be about another state.)
    """

    gives_advice = True

    def __init__(self, meant: list[tuple[int, int, int, bool, int]], flip_steps: set[int]) -> None:
        from sb3_policy_shaping.teachers import load_reacher_oracle
        from sb3_policy_shaping.teachers.oracles import ADVICE_OTHERS_WEIGHT

        self.oracle = load_reacher_oracle()
        self.observation_space = self.oracle.observation_space
        self.critiqued = {step for step, _, _, _, advised in meant if advised < 0}
        self.advised = {step for step, _, _, _, advised in meant if advised >= 0}
        self.rng = np.random.default_rng(0)
        self.flip_steps = flip_steps
        self.advice_others_weight = ADVICE_OTHERS_WEIGHT
        self.calls = 0

    def label(self, observations, actions):
        step, self.calls = self.calls, self.calls + 1
        if step not in self.critiqued:
            return np.full(len(actions), np.nan, dtype=np.float32)
        labels = self.oracle.label(observations, actions)
        return (1.0 - labels if step in self.flip_steps else labels).astype(np.float32)

    def advise(self, observations):
        """Advice about the step just labelled (``label`` is asked first, about the same step), -1: none."""
        step = self.calls - 1
        if step not in self.advised:
            return np.full(len(observations), -1, dtype=np.int64)
        optimal = np.asarray(self.oracle.optimal_actions(observations), dtype=bool)[0]
        return np.array([advice_of(optimal, step in self.flip_steps, self.rng)], dtype=np.int64)


def baseline_run(seed: int, steps: int) -> float:
    curve = RewardCurveCallback()
    BoltzmannDQN("MlpPolicy", SPARSE_REACHER_ID, seed=seed).learn(steps, callback=curve)
    return area_under_curve(curve.cumulative_rewards)


def in_process_run(seed: int, steps: int, feedback_steps: int, meant: list, correctness: float) -> tuple[float, int]:
    """DPS taught in-process on the steps the person judged, with their verdicts (their mistakes kept)."""
    flips = {step for step, _, _, mistake, _ in meant if mistake}
    curve = RewardCurveCallback()
    teacher = MeantStepsTeacher(meant, flips)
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
    parser.add_argument("--fps", type=float, nargs="+", default=[20.0], help="frames per second while teaching")
    parser.add_argument("--trainer", nargs="+", choices=("every_frame", "person_like"), default=["every_frame", "person_like"])
    parser.add_argument("--credit", nargs="+", choices=sorted(CREDITS), default=["point", "gamma_fit"])
    parser.add_argument("--correctness", type=float, default=None, help="P (default: 1 every_frame, 0.9 person_like)")
    parser.add_argument("--reaction-time", type=float, default=0.25, help="every_frame: mean reaction time (s)")
    parser.add_argument("--reaction-sd", type=float, default=0.03, help="every_frame: its sd (s)")
    parser.add_argument("--person-reaction-time", type=float, default=0.4, help="person_like: median reaction time (s)")
    parser.add_argument("--person-reaction-sd", type=float, default=0.15, help="person_like: its sd (s)")
    parser.add_argument("--judge-interval", type=float, default=0.5, help="person_like: seconds between judgements")
    parser.add_argument("--miss-rate", type=float, default=0.1, help="person_like: frames meant to judge but missed")
    parser.add_argument(
        "--advice-rate", type=float, default=None, help="judgements given as advice (default: person_like 0.1, every_frame 0)"
    )
    parser.add_argument(
        "--page-consistency",
        type=lambda value: value if value == "auto" else float(value),
        default=None,
        help="C of the runs taught through the page: a number or 'auto' (default: P, as the in-process runs)",
    )
    parser.add_argument("--chromium", default="/usr/bin/chromium", help="the browser Playwright drives")
    parser.add_argument("--json", type=pathlib.Path, default=None, help="append one row per trainer, fps and credit")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    seeds = list(range(args.seeds))
    rows = []
    with ProcessPoolExecutor(max_workers=1) as pool:  # the baseline and in-process runs on the other core
        baseline_futures = [pool.submit(baseline_run, seed, args.steps) for seed in seeds]
        for trainer in args.trainer:
            run_args = argparse.Namespace(**vars(args))
            if run_args.correctness is None:
                run_args.correctness = 1.0 if trainer == "every_frame" else 0.9
            if run_args.page_consistency is None:
                run_args.page_consistency = run_args.correctness
            if run_args.advice_rate is None:
                run_args.advice_rate = 0.1 if trainer == "person_like" else 0.0
            for fps in args.fps:
                for credit in args.credit:
                    taught, in_process = [], []
                    for seed in seeds:
                        run = taught_through_the_page(seed, run_args, trainer, fps, credit)
                        taught.append(run)
                        in_process.append(
                            pool.submit(
                                in_process_run, seed, args.steps, args.feedback_steps, run["meant"], run_args.correctness
                            )
                        )
                        print(
                            f"{trainer} {fps:g} fps {credit} seed {seed}: {run['presses']} presses, {run['labels']} labels "
                            f"({run['refused']} refused), reaction time {run['reaction_time']:.3f} s, AUC {run['auc']:.4g}, "
                            f"{run['wall_time']:.0f} s",
                            flush=True,
                        )
                    rows.append(
                        {
                            "trainer": trainer,
                            "fps": fps,
                            "credit": credit,
                            "correctness": run_args.correctness,
                            "advice_rate": run_args.advice_rate,
                            "page_consistency": run_args.page_consistency,
                        },
                    )
                    rows[-1]["taught"], rows[-1]["in_process_futures"] = taught, in_process
        baseline = np.array([future.result() for future in baseline_futures])
        for row in rows:
            taught = row.pop("taught")
            in_process = [future.result() for future in row.pop("in_process_futures")]
            page_aucs = np.array([run["auc"] for run in taught])
            process_aucs = np.array([auc for auc, _ in in_process])
            row.update(
                seeds=seeds,
                steps=args.steps,
                feedback_steps=args.feedback_steps,
                labels=[run["labels"] for run in taught],
                presses=[run["presses"] for run in taught],
                judged=[len(run["meant"]) for run in taught],
                meant=[run["meant"] for run in taught],  # (to run the in-process comparison again)
                advice=[sum(advised >= 0 for *_, advised in run["meant"]) for run in taught],
                in_process_labels=[n for _, n in in_process],
                reaction_time=[run["reaction_time"] for run in taught],
                page_auc=page_aucs.tolist(),
                dqn_auc=baseline.tolist(),
                in_process_auc=process_aucs.tolist(),
                page_over_dqn=float(page_aucs.mean() / baseline.mean()),
                in_process_over_dqn=float(process_aucs.mean() / baseline.mean()),
                page_over_in_process=float(page_aucs.mean() / process_aucs.mean()),
                p_page_over_dqn=one_sided_welch(page_aucs, baseline),
                wall_time=[run["wall_time"] for run in taught],
            )
    print(
        f"\n{args.steps} steps, {args.seeds} seeds, {args.feedback_steps} steps taught through the page; AUC over the "
        f"Boltzmann DQN's (mean AUC {baseline.mean():.4g})"
    )
    print(
        "| trainer | fps | credit | P | C through the page | advice | presses | labels | page / DQN | in-process / DQN "
        "| page / in-process | p |"
    )
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        print(
            f"| {row['trainer']} | {row['fps']:g} | {row['credit']} | {row['correctness']:g} | {row['page_consistency']} | "
            f"{row['advice_rate']:g} | "
            f"{np.mean(row['presses']):.0f} | "
            f"{np.mean(row['labels']):.0f} | {row['page_over_dqn']:.2f} | {row['in_process_over_dqn']:.2f} | "
            f"{row['page_over_in_process']:.0%} | {row['p_page_over_dqn']:.2g} |"
        )
    if args.json is not None:
        existing = json.loads(args.json.read_text()) if args.json.exists() else []
        args.json.write_text(json.dumps(existing + rows, indent=1))


if __name__ == "__main__":
    main()
