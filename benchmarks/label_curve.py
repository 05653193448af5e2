"""
What a number of labels buys the feedback network, offline (issue "Fewer, realistic labels", part 1).

    python benchmarks/label_curve.py [--runs 4] [--seeds 2] [--workers 2] [--output benchmark_runs/label_curve]

Part 1 of ``benchmarks/feedback_efficiency.py`` asks whether DPS with 2,500 well-chosen labels learns as well as
with 10,000 labels on every step. Each of its runs costs minutes, and its AUC mixes the feedback network's quality
with everything else of the run. This benchmark looks at the feedback network alone, on fixed data, so that the
choices of labels are compared on the same states:

1. It records the labelled steps of ``--runs`` every-step DPS runs (DiscreteSparseReacher-v0, P = C = 0.75, the
   feedback period of 10,000 steps, the default hyper-parameters): each step's observation, the action taken, the
   noisy label, and the bundled oracle's optimal actions in that state (all five of them).
2. For each choice of labels below, it trains the feedback ensemble of a fresh DPS model (the default
   hyper-parameters of that query strategy, so the heads' bootstrap views are p = 0.5 with ``"uncertainty"`` and
   p = 1 otherwise, unless the choice says) on the labels of one recorded run as DPS would: the chosen labels as
   their steps come, one training of ``feedback_gradient_steps`` every ``feedback_train_freq`` steps, then one
   gradient step at each of the 1,800 trainings of the 90,000 steps after the stop. The steps are chosen by the
   package's own ``QuerySchedule``; by disagreement, on the heads' spread from the network as it is at that step.
3. It measures pi_F on the states of the other recorded runs, at the stop and at the end of the 100,000 steps:
   - **optimal mass**: the probability that acting on pi_F alone, clamped as the shaped policy clamps it then
     (``0.5 +- beta``: [0.05, 0.95] at the stop, [0.32, 0.68] at the end), takes an optimal action (the shaped
     policy when its Boltzmann factor is flat);
   - **argmax**: how often the action of highest pi_F is optimal.
   Each is also given as the share of the gain over no feedback (a uniform choice: the fraction of optimal
   actions) that 10,000 labels on every step reach.

The choices: every step (10,000 labels); 5,000, 2,500 and 1,000 at random; 2,500 by disagreement about the action
taken (``feedback_query="uncertainty"``); both of these with the other's bootstrap views; the first 2,500 steps;
2,500 by disagreement about the action of highest pi_F, which the agent would then take (the teacher's answer
simulated from the oracle with the same noise: an answer the recorded runs do not hold); and 2,500 at random and
every step with a stronger L2 (``feedback_l2=3e-4``: picked in a pilot on two of the same recorded runs, so those
two rows are flattered).

What it cannot show: the states are those an agent shaped by 10,000 labels visited, and its actions; an agent
with fewer labels visits others, and the AUC of a run depends on pi_F all along, not on two snapshots.
"""

import argparse
import concurrent.futures
import dataclasses
import json
import os
import pathlib

import numpy as np
import torch as th
from scipy import stats

from sb3_policy_shaping.common.feedback_settings import FeedbackSettings
from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.common.queries import QuerySchedule, disagreement
from sb3_policy_shaping.common.shaping import ensemble_mean, head_probabilities, shaped_action_probs, shaping_beta
from sb3_policy_shaping.experiments import RunSpec
from sb3_policy_shaping.experiments.runs import load_oracle, make_model

CORRECTNESS = 0.75
PERIOD = 10_000
STEPS = 100_000
#: The moments pi_F is measured at, and its clamping half-width beta there (the default attenuation's)
MOMENTS = {
    "stop": shaping_beta(PERIOD, FeedbackSettings.attenuation),
    "end": shaping_beta(STEPS, FeedbackSettings.attenuation),
}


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
    Choice("random, 2,500, feedback_bootstrap=0.5", "random", 2500, hyperparameters={"feedback_bootstrap": 0.5}),
    Choice("disagreement, 2,500, feedback_bootstrap=1", "uncertainty", 2500, hyperparameters={"feedback_bootstrap": 1.0}),
    Choice("first 2,500 steps", "every_step", 2500),
    Choice("disagreement on the action of highest pi_F, 2,500", "uncertainty", 2500, action="greedy"),
    Choice("random, 2,500, feedback_l2=3e-4", "random", 2500, hyperparameters={"feedback_l2": 3e-4}),
    Choice("every step, 10,000, feedback_l2=3e-4", hyperparameters={"feedback_l2": 3e-4}),
    # Learning from what is not labelled (issue "Labels that generalise"): the recorded run's transitions fill the
    # replay buffer as they come (not "q_features": offline there is no trained Q-network to read)
    Choice("random, 2,500, dynamics", "random", 2500, hyperparameters={"feedback_representation": "dynamics"}),
    Choice("random, 1,000, dynamics", "random", 1000, hyperparameters={"feedback_representation": "dynamics"}),
    Choice("random, 2,500, pseudo-labels 0.99", "random", 2500, hyperparameters={"feedback_pseudo_labels": 0.99}),
    Choice("random, 1,000, pseudo-labels 0.99", "random", 1000, hyperparameters={"feedback_pseudo_labels": 0.99}),
    Choice("random, 2,500, feedback_gradient_steps=16", "random", 2500, hyperparameters={"feedback_gradient_steps": 16}),
]
#: The steps of a Reacher episode: a recorded step whose index ends an episode has no next observation recorded
EPISODE_STEPS = 50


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
    arrays = {
        "observations": observations,
        "actions": buffer.actions[:size].astype(np.int64),
        "labels": buffer.labels[:size],
        "timesteps": buffer.timesteps[:size],
        "optimal": optimal,
    }
    atomic_write(path, lambda file: np.savez(file, **arrays))  # (a recording is whole, or not there)


def quality(model, observations: np.ndarray, optimal: np.ndarray, beta: float) -> dict[str, float]:
    """The optimal mass (pi_F clamped to ``0.5 +- beta``) and the argmax rate of the model's pi_F on these states."""
    outputs = model.policy.feedback_outputs_numpy(th.as_tensor(observations, dtype=th.float32))
    pi_f = ensemble_mean(head_probabilities(outputs))
    # (the shaped policy of eq. 5 with a flat Boltzmann factor: clamp(pi_F, 0.5 - beta, 0.5 + beta), normalised)
    policy = shaped_action_probs(np.zeros_like(pi_f), pi_f, temperature=1.0, beta=beta)
    mass = (policy * optimal).sum(axis=1)
    argmax = optimal[np.arange(len(pi_f)), pi_f.argmax(axis=1)]
    return {"optimal_mass": float(mass.mean()), "argmax_optimal": float(argmax.mean())}


def add_transitions(model, recorded: dict, steps: np.ndarray) -> None:
    """Put the recorded run's transitions of ``steps`` in the model's replay buffer (the last step of an episode,
    whose next observation was not recorded, is left out), as the agent would have stored them."""
    for step in steps[(steps % EPISODE_STEPS != EPISODE_STEPS - 1) & (steps + 1 < len(recorded["observations"]))]:
        model.replay_buffer.add(
            recorded["observations"][step : step + 1],
            recorded["observations"][step + 1 : step + 2],
            recorded["actions"][step : step + 1],
            np.zeros(1, dtype=np.float32),
            np.zeros(1, dtype=np.float32),
            [{}],
        )


def train_and_measure(choice: Choice, train: dict, test: dict, seed: int) -> dict[str, float]:
    """
    Train a fresh DPS model's feedback ensemble on ``choice``'s labels of ``train``; its quality on ``test`` at the
    stop and at the end (``<moment>/optimal_mass``, ``<moment>/argmax_optimal``), and the number of labels.
    """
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
        if choice.query == "uncertainty" and model.policy.has_feedback:  # (it does not change between trainings)
            outputs = model.policy.feedback_outputs_numpy(th.as_tensor(observations, dtype=th.float32))
            if choice.action == "greedy":
                actions = ensemble_mean(head_probabilities(outputs)).argmax(axis=1)
                right = answers.random(len(steps)) < CORRECTNESS
                labels = np.where(right, train["optimal"][steps, actions], ~train["optimal"][steps, actions]).astype(float)
            scores = disagreement(outputs, actions)
        asked = schedule.select(steps, scores)
        if model._learns_from_unlabelled():
            add_transitions(model, train, steps)
        if asked.any():
            model.feedback_buffer.add(observations[asked], actions[asked], labels[asked], steps[asked])
        model.train_feedback()
    measured: dict[str, float] = {"labels": len(model.feedback_buffer)}

    def measure(moment: str) -> None:
        for name, value in quality(model, test["observations"], test["optimal"], MOMENTS[moment]).items():
            measured[f"{moment}/{name}"] = value

    measure("stop")
    for _ in range((STEPS - PERIOD) // model.feedback_train_freq_after_stop):
        model.train_feedback(gradient_steps=model.feedback_gradient_steps_after_stop or model.feedback_gradient_steps)
    measure("end")
    return measured


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--runs", type=int, default=4, help="recorded every-step runs (>= 2: trained on one, tested on the others)"
    )
    parser.add_argument("--seeds", type=int, default=2, help="learner seeds per recorded run (default 2)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes")
    parser.add_argument("--output", type=pathlib.Path, default=pathlib.Path("benchmark_runs/label_curve"), help="recordings")
    parser.add_argument("--results", type=pathlib.Path, default=None, help="also write one JSON line per trained network")
    parser.add_argument(
        "--choices",
        nargs="+",
        default=None,
        metavar="NAME",
        help="only these choices (their names as in the table; the first choice and 'random, 2,500' always run)",
    )
    args = parser.parse_args()
    if args.runs < 2:
        parser.error("--runs must be at least 2 (one to train on, the others to test on)")
    if args.seeds < 1 or args.workers < 1:
        parser.error("--seeds and --workers must be at least 1")
    choices = CHOICES
    if args.choices is not None:
        unknown = sorted(set(args.choices) - {choice.name for choice in CHOICES})
        if unknown:
            parser.error(f"--choices: no such choice {unknown}; the choices are {[choice.name for choice in CHOICES]}")
        wanted = {CHOICES[0].name, "random, 2,500", *args.choices}
        choices = [choice for choice in CHOICES if choice.name in wanted]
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
            for choice in choices
            for run in range(args.runs)
            for seed in range(args.seeds)
        }
        results = {key: job.result() for key, job in jobs.items()}
    if args.results is not None:
        by_name = {choice.name: choice for choice in choices}
        lines = [
            json.dumps({**dataclasses.asdict(by_name[name]), "recorded_run": run, "seed": seed, **measured}) + "\n"
            for (name, run, seed), measured in results.items()
        ]
        atomic_write(args.results, lambda file: file.write("".join(lines).encode()))
    report(results, float(np.mean([test["optimal"].mean() for test in tests])), args.runs, args.seeds, choices)


COLUMNS = ("stop/optimal_mass", "end/optimal_mass", "end/argmax_optimal")


def report(
    results: dict[tuple[str, int, int], dict[str, float]], uniform: float, runs: int, seeds: int, choices: list[Choice]
) -> None:
    """The table: each choice's mean (sd) per column, its share of every step's gain, and its paired difference
    with 2,500 random labels (the same recorded run and seed: the same first weights)."""
    names = [choice.name for choice in choices]
    keys = sorted({key[1:] for key in results})
    values = {
        name: {column: np.array([results[(name, *key)][column] for key in keys]) for column in COLUMNS} for name in names
    }
    reference, random_2500 = values[names[0]], values["random, 2,500"]
    print(f"\npi_F on held-out states, {runs} recorded runs x {seeds} seeds (P = C = {CORRECTNESS}); a uniform choice")
    print(f"takes an optimal action {uniform:.1%} of the time. gain: (value - uniform) / (every step's - uniform);")
    print("vs random: the mean paired difference with 2,500 random labels, and its two-sided paired t-test p")
    print("| labels chosen | labels | " + " | ".join(f"{column} (sd) | gain | vs random (p)" for column in COLUMNS) + " |")
    print("|---|---:|" + "---:|---:|---:|" * len(COLUMNS))
    for name in names:
        cells = []
        for column in COLUMNS:
            column_values = values[name][column]
            gain = (column_values.mean() - uniform) / (reference[column].mean() - uniform)
            difference = column_values - random_2500[column]
            paired = (
                ""
                if name == "random, 2,500"
                else f"{difference.mean():+.3f} ({stats.ttest_rel(column_values, random_2500[column]).pvalue:.2g})"
            )
            cells.append(f"{column_values.mean():.3f} ({column_values.std(ddof=1):.3f}) | {gain:.0%} | {paired}")
        labels = np.mean([results[(name, *key)]["labels"] for key in keys])
        print(f"| {name} | {labels:,.0f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
