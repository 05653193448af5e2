"""
What a number of labels buys the feedback network, offline (issue "Fewer, realistic labels", part 1).

    python benchmarks/label_curve.py [--runs 4] [--seeds 1] [--workers 2] [--output benchmark_runs/label_curve]

Part 1 of ``benchmarks/feedback_efficiency.py`` asks whether DPS with 2,500 well-chosen labels learns as well as
with 10,000 labels on every step. Each of its runs costs minutes, and its AUC mixes the feedback network's quality
with everything else of the run. This benchmark looks at the feedback network alone, on fixed data, so that the
choices of labels are compared on the same states:

1. It records the labelled steps of ``--runs`` every-step DPS runs (DiscreteSparseReacher-v0, P = C = 0.75, the
   feedback period of 10,000 steps, the default hyper-parameters): each step's observation, the action taken, the
   noisy label, and the bundled oracle's optimal actions in that state (all five of them).
2. For each choice of labels below, it trains the feedback ensemble of a fresh DPS model (the default
   hyper-parameters of that query strategy) on the labels of one recorded run as DPS would: the chosen labels as
   their steps come, one training of ``feedback_gradient_steps`` every ``feedback_train_freq`` steps, then one
   gradient step at each of the 1,800 trainings of the 90,000 steps after the stop. The steps are chosen by the
   package's own ``QuerySchedule``; by disagreement, on the heads' spread from the network as it is at that step.
3. It measures pi_F on the states of the other recorded runs:
   - **optimal mass**: the probability that acting on ``clamp(pi_F, 0.05, 0.95)`` alone takes an optimal action
     (the shaped policy when the Boltzmann factor is flat, with beta = 0.45, its value at the stop);
   - **argmax**: how often the action of highest pi_F is optimal.
   Each is also given as the share of the gain over no feedback (a uniform choice: the fraction of optimal
   actions) that 10,000 labels on every step reach.

The choices: every step (10,000 labels); 5,000, 2,500 and 1,000 at random; 2,500 by disagreement about the action
taken (``feedback_query="uncertainty"``); the first 2,500 steps; 2,500 by disagreement about the action of highest
pi_F, which the agent would then take (the teacher's answer simulated from the oracle with the same noise: an
answer the recorded runs do not hold); and 2,500 at random and every step with a stronger L2 (``feedback_l2=3e-4``,
the value that ranked best at 2,500 labels among those tried).
"""

import argparse
import concurrent.futures
import dataclasses
import json
import os
import pathlib

import numpy as np
import torch as th

from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.common.queries import QuerySchedule
from sb3_policy_shaping.common.shaping import ensemble_mean, head_probabilities
from sb3_policy_shaping.experiments import RunSpec
from sb3_policy_shaping.experiments.runs import load_oracle, make_model

CORRECTNESS = 0.75
PERIOD = 10_000
STEPS = 100_000
#: beta at the stop (0.5 * 0.99999 ** 10,000 = 0.452): pi_F is clamped to [0.05, 0.95] there
BETA = 0.45


@dataclasses.dataclass(frozen=True)
class Choice:
    """Which labels of a recorded run the network gets: a query strategy and budget, and the learner's settings."""

    name: str
    query: str = "every_step"
    budget: int | None = None
    #: "taken": the recorded label of the action taken; "greedy": the action of highest pi_F, answered afresh
    action: str = "taken"
    hyperparameters: dict = dataclasses.field(default_factory=dict)


CHOICES = [
    Choice("every step, 10,000 labels"),
    Choice("random, 5,000", "random", 5000),
    Choice("random, 2,500", "random", 2500),
    Choice("random, 1,000", "random", 1000),
    Choice("disagreement on the action taken, 2,500", "uncertainty", 2500),
    Choice("first 2,500 steps", "every_step", 2500),
    Choice("disagreement on the action of highest pi_F, 2,500", "uncertainty", 2500, action="greedy"),
    Choice("random, 2,500, feedback_l2=3e-4", "random", 2500, hyperparameters={"feedback_l2": 3e-4}),
    Choice("every step, 10,000, feedback_l2=3e-4", hyperparameters={"feedback_l2": 3e-4}),
]


def record_run(seed: int, path: pathlib.Path) -> None:
    """Train an every-step DPS run through its feedback period and save its labelled steps (``path``, .npz)."""
    th.set_num_threads(1)
    spec = RunSpec("dps", seed, PERIOD, CORRECTNESS)
    model, _, callbacks = make_model(spec)
    model.learn(PERIOD, callback=callbacks or None)
    buffer = model.feedback_buffer
    size = len(buffer)
    observations = buffer.flat_observations()[:size]
    optimal = load_oracle(spec).optimal_actions(observations)
    np.savez(
        path,
        observations=observations,
        actions=buffer.actions[:size].astype(np.int64),
        labels=buffer.labels[:size],
        timesteps=buffer.timesteps[:size],
        optimal=optimal,
    )


def quality(model, observations: np.ndarray, optimal: np.ndarray) -> tuple[float, float]:
    """The optimal mass and the argmax rate of the model's pi_F on these states."""
    outputs = model.policy.feedback_outputs_numpy(th.as_tensor(observations, dtype=th.float32))
    pi_f = ensemble_mean(head_probabilities(outputs))
    clamped = np.clip(pi_f, 0.5 - BETA, 0.5 + BETA)
    mass = (clamped * optimal).sum(axis=1) / clamped.sum(axis=1)
    argmax = optimal[np.arange(len(pi_f)), pi_f.argmax(axis=1)]
    return float(mass.mean()), float(argmax.mean())


def train_and_measure(choice: Choice, train: dict, test: dict, seed: int) -> tuple[float, float, int]:
    """Train a fresh DPS model's feedback ensemble on ``choice``'s labels of ``train``; its quality on ``test``."""
    th.set_num_threads(1)
    hyperparameters = {"feedback_query": choice.query, "feedback_budget": choice.budget, **choice.hyperparameters}
    spec = RunSpec("dps", seed, STEPS, CORRECTNESS, hyperparameters=tuple(sorted(hyperparameters.items())))
    model, _, _ = make_model(spec)
    schedule = QuerySchedule(choice.query, choice.budget, PERIOD, seed=seed + 1)
    answers = np.random.default_rng(seed + 2)
    every = model.feedback_train_freq
    for start in range(0, PERIOD, every):
        steps = np.arange(start, start + every)
        observations = train["observations"][steps]
        actions = train["actions"][steps]
        labels = train["labels"][steps]
        scores = None
        if model.policy.has_feedback:  # (the network does not change between trainings)
            head_probs = head_probabilities(model.policy.feedback_outputs_numpy(th.as_tensor(observations, dtype=th.float32)))
            if choice.action == "greedy":
                actions = ensemble_mean(head_probs).argmax(axis=1)
                right = answers.random(len(steps)) < CORRECTNESS
                labels = np.where(right, train["optimal"][steps, actions], ~train["optimal"][steps, actions]).astype(float)
            scores = head_probs[np.arange(len(steps)), :, actions].std(axis=1)
        asked = schedule.select(steps, scores)
        if asked.any():
            model.feedback_buffer.add(observations[asked], actions[asked], labels[asked], steps[asked])
        model.train_feedback()
    for _ in range((STEPS - PERIOD) // model.feedback_train_freq_after_stop):
        model.train_feedback(gradient_steps=model.feedback_gradient_steps_after_stop or model.feedback_gradient_steps)
    return (*quality(model, test["observations"], test["optimal"]), len(model.feedback_buffer))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--runs", type=int, default=4, help="recorded every-step runs (>= 2: trained on one, tested on the others)"
    )
    parser.add_argument("--seeds", type=int, default=1, help="learner seeds per recorded run (default 1)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes")
    parser.add_argument("--output", type=pathlib.Path, default=pathlib.Path("benchmark_runs/label_curve"), help="recordings")
    parser.add_argument("--results", type=pathlib.Path, default=None, help="also write one JSON line per trained network")
    args = parser.parse_args()
    if args.runs < 2:
        parser.error("--runs must be at least 2 (one to train on, the others to test on)")
    if args.seeds < 1 or args.workers < 1:
        parser.error("--seeds and --workers must be at least 1")
    args.output.mkdir(parents=True, exist_ok=True)
    paths = [args.output / f"every_step_P{CORRECTNESS}_seed{seed}.npz" for seed in range(args.runs)]
    with concurrent.futures.ProcessPoolExecutor(args.workers) as pool:
        missing = [(seed, path) for seed, path in enumerate(paths) if not path.exists()]
        for future in [pool.submit(record_run, seed, path) for seed, path in missing]:
            future.result()
        recorded = [dict(np.load(path)) for path in paths]
        others = [[data for j, data in enumerate(recorded) if j != i] for i in range(args.runs)]
        tests = [
            {key: np.concatenate([data[key] for data in group]) for key in ("observations", "optimal")} for group in others
        ]
        jobs = {
            (choice.name, run, seed): pool.submit(train_and_measure, choice, recorded[run], tests[run], 100 * run + seed)
            for choice in CHOICES
            for run in range(args.runs)
            for seed in range(args.seeds)
        }
        results = {key: job.result() for key, job in jobs.items()}
    if args.results is not None:
        by_name = {choice.name: choice for choice in CHOICES}
        lines = [
            json.dumps(
                {
                    **dataclasses.asdict(by_name[name]),
                    "recorded_run": run,
                    "seed": seed,
                    "labels": labels,
                    "optimal_mass": mass,
                    "argmax_optimal": argmax,
                }
            )
            + "\n"
            for (name, run, seed), (mass, argmax, labels) in results.items()
        ]
        atomic_write(args.results, lambda file: file.write("".join(lines).encode()))
    uniform = float(np.mean([test["optimal"].mean() for test in tests]))
    by_choice = {
        choice.name: np.array([value for (name, *_), value in results.items() if name == choice.name]) for choice in CHOICES
    }
    reference = by_choice[CHOICES[0].name][:, :2].mean(axis=0)
    print(f"\npi_F on held-out states, {args.runs} recorded runs x {args.seeds} seeds (P = C = {CORRECTNESS}); a uniform")
    print(
        f"choice takes an optimal action {uniform:.1%} of the time. Gain share: (value - uniform) / (every step's - uniform)"
    )
    print("| labels chosen | labels | optimal mass (sd) | gain share | argmax optimal (sd) | gain share |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, values in by_choice.items():
        mass, argmax = values[:, 0], values[:, 1]
        shares = (values[:, :2].mean(axis=0) - uniform) / (reference - uniform)
        print(
            f"| {name} | {values[:, 2].mean():,.0f} | {mass.mean():.3f} ({mass.std(ddof=1):.3f}) | {shares[0]:.0%} | "
            f"{argmax.mean():.3f} ({argmax.std(ddof=1):.3f}) | {shares[1]:.0%} |"
        )


if __name__ == "__main__":
    main()
