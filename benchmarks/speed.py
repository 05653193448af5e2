"""
Speed: steps per second of SB3's DQN, BoltzmannDQN and PolicyShapingDQN (with the bundled oracle as teacher) on
DiscreteSparseReacher-v0, and PolicyShapingDQN with ``feedback_gradient_steps_after_stop=None`` (as many gradient
steps per training once feedback has stopped as while it comes, 4: the default until the after-stop default became 1;
see the README).

    python benchmarks/speed.py [--steps 100000] [--rounds 3] [--algorithms NAME ...] [--human] [--feedback]

The default budget is the paper's protocol: 100,000 steps, feedback during the first 10,000. Every algorithm gets
the same settings (learning rate 1e-4, target update every 2,500 steps, SB3's defaults otherwise) and one torch
thread. The algorithms are interleaved: each round runs every one of them once, in an order that rotates from round
to round, and each round gives its own time ratios to DQN; the table shows their median, so that a load that comes
and goes on the machine flatters none of them.

``--feedback`` times a feedback period instead (``--steps``, default 10,000: the paper's) of PolicyShapingDQN taught
by the bundled oracle at P = 0.75, every step labelled, with each setting of learning from what is not labelled
(``FEEDBACK_SETTINGS``), against the paper's settings.
"""

import argparse
import statistics
import time

import torch as th
from feedback_efficiency import LEVERS
from stable_baselines3 import DQN

from sb3_policy_shaping import SPARSE_REACHER_ID, BoltzmannDQN, PolicyShapingDQN, paper
from sb3_policy_shaping.teachers import NoisyTeacher, load_reacher_oracle

NAMES = ["DQN", "BoltzmannDQN", "PolicyShapingDQN", "PolicyShapingDQN (4 steps after stop)"]
#: The cost of the teaching page's callback when no page is connected (``--human``): the same agent without a teacher,
#: without and with a ``HumanFeedbackCallback(wait_for_viewer=False)`` on an env that can render
HUMAN_NAMES = ["PolicyShapingDQN (no teacher)", "PolicyShapingDQN + HumanFeedbackCallback (no page)"]


#: ``--feedback``: the settings timed over a feedback period, by name (the first is the reference): the generalisation
#: levers of ``feedback_efficiency.py`` that change the feedback network's training, and a budget
FEEDBACK_SETTINGS: dict[str, dict] = {
    **{LEVERS[lever][0]: LEVERS[lever][1] for lever in ("raw", "dynamics", "q_features", "pseudo", "steps16")},
    'feedback_budget=2500 (feedback_query="auto": uncertainty)': {"feedback_budget": 2500},
}


def time_run(name: str, steps: int, seed: int) -> float:
    common = dict(learning_rate=paper.DQN_LEARNING_RATE, target_update_interval=paper.TARGET_UPDATE_INTERVAL, seed=seed)
    callback = None
    if name == "DQN":
        model = DQN("MlpPolicy", SPARSE_REACHER_ID, **common)
    elif name == "BoltzmannDQN":
        model = BoltzmannDQN("MlpPolicy", SPARSE_REACHER_ID, **common)
    elif name == "PolicyShapingDQN":
        model = PolicyShapingDQN("MlpPolicy", SPARSE_REACHER_ID, teacher=load_reacher_oracle(), **common)
    elif name in FEEDBACK_SETTINGS:
        teacher = NoisyTeacher(load_reacher_oracle(), 0.75, seed=seed)
        model = PolicyShapingDQN(
            "MlpPolicy", SPARSE_REACHER_ID, teacher=teacher, consistency=0.75, **FEEDBACK_SETTINGS[name], **common
        )
    elif name in HUMAN_NAMES:
        from stable_baselines3.common.env_util import make_vec_env

        env = make_vec_env(SPARSE_REACHER_ID, n_envs=1, seed=seed, env_kwargs={"render_mode": "rgb_array"})
        model = PolicyShapingDQN("MlpPolicy", env, **common)
        if name == HUMAN_NAMES[1]:
            from sb3_policy_shaping.human import HumanFeedbackCallback

            callback = HumanFeedbackCallback(wait_for_viewer=False)
    else:
        model = PolicyShapingDQN(
            "MlpPolicy", SPARSE_REACHER_ID, teacher=load_reacher_oracle(), feedback_gradient_steps_after_stop=None, **common
        )
    start = time.perf_counter()
    model.learn(steps, callback=callback)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=None, help="steps per run (default: 100000; 10000 with --feedback)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of the runs (default: 3)")
    parser.add_argument(
        "--human", action="store_true", help="measure the teaching page's callback with no page connected instead"
    )
    parser.add_argument(
        "--feedback", action="store_true", help="time a feedback period with each setting of FEEDBACK_SETTINGS instead"
    )
    parser.add_argument(
        "--algorithms",
        nargs="+",
        choices=NAMES,
        default=NAMES,
        metavar="NAME",
        help=f"the runs to time, among {NAMES} (default: all; DQN and BoltzmannDQN are always timed, as references)",
    )
    args = parser.parse_args()
    if args.steps is None:
        args.steps = 10_000 if args.feedback else 100_000
    if args.steps < 1 or args.rounds < 1:
        parser.error("--steps and --rounds must be >= 1")
    th.set_num_threads(1)
    if args.feedback:
        names = list(FEEDBACK_SETTINGS)
    elif args.human:
        names = HUMAN_NAMES
    else:
        names = [name for name in NAMES if name in {*args.algorithms, *NAMES[:2]}]
    reference = names[0]
    times: dict[str, list[float]] = {name: [] for name in names}
    for round_index in range(args.rounds):
        shift = round_index % len(names)
        for name in names[shift:] + names[:shift]:
            times[name].append(time_run(name, args.steps, seed=round_index))
            print(f"round {round_index + 1}: {name}: {args.steps / times[name][-1]:.0f} steps/s", flush=True)

    def median_ratio(name: str, reference: str) -> float:
        return statistics.median(t / r for t, r in zip(times[name], times[reference]))

    setup = f"{args.steps} steps x {args.rounds} interleaved round(s) on {SPARSE_REACHER_ID}, torch {th.__version__}"
    print(f"\n{setup}, 1 thread")
    if args.human or args.feedback:
        print(f"| run | steps/s (median) | time / {reference} time (median of rounds) |")
        print("|---|---:|---:|")
        for name in names:
            print(f"| {name} | {args.steps / statistics.median(times[name]):.0f} | {median_ratio(name, reference):.3f} |")
    else:
        print("| algorithm | steps/s (median) | time / DQN time (median of rounds) | time / BoltzmannDQN time (median) |")
        print("|---|---:|---:|---:|")
        for name in names:
            # The cost of the feedback alone: PolicyShapingDQN is a BoltzmannDQN with a teacher and an ensemble
            over_boltzmann = f"{median_ratio(name, 'BoltzmannDQN'):.3f}" if name.startswith("PolicyShaping") else ""
            steps_per_second = args.steps / statistics.median(times[name])
            print(f"| {name} | {steps_per_second:.0f} | {median_ratio(name, 'DQN'):.3f} | {over_boltzmann} |")
    spread = {name: f"{min(t) / statistics.median(t):.2f}-{max(t) / statistics.median(t):.2f}" for name, t in times.items()}
    print(f"(each algorithm's run times across rounds, relative to its median: {spread})")


if __name__ == "__main__":
    main()
