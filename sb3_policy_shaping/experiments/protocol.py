"""
The experimental protocol of section 3.4: which runs an experiment is made of.

Two experiments, each repeated for every feedback correctness P (with C = P for DPS):

* ``best``: ``n_settings`` hyper-parameter settings drawn by random search, ``runs_per_setting`` runs each, per
  algorithm and P; each algorithm is judged by its best setting (the highest mean AUC).
* ``average``: ``n_settings`` settings, one run each: the mean over settings, as when there is no tuning.

The hyper-parameters of the feedback algorithms (DPS, DQN-TAMER) are drawn log-uniformly: for a range [x, y] a
value is drawn uniformly in [log x, log y] and exponentiated. The DQN baseline has none: it gets as many seeded
runs as each feedback group of the experiment has, shared by every P.
"""

import dataclasses
import math
from typing import Any

import numpy as np

from sb3_policy_shaping import paper
from sb3_policy_shaping.envs import SPARSE_REACHER_ID
from sb3_policy_shaping.experiments.runs import RunSpec

EXPERIMENTS = ("best", "average")


@dataclasses.dataclass(frozen=True)
class Protocol:
    """
    Every number of the protocol, with the paper's values as defaults.

    :param algorithms: the feedback algorithms compared with the baseline
    :param baseline: the algorithm without feedback
    :param correctness: the values of P
    :param steps: training steps per run
    :param feedback_stop: steps with feedback
    :param best_settings: settings of the "best" experiment
    :param best_runs: runs per setting of the "best" experiment
    :param average_settings: settings (one run each) of the "average" experiment
    :param ranges: log-uniform search range of each hyper-parameter
    :param dqn_learning_rate: learning rate of every DQN (the paper: 1e-4)
    :param target_update_interval: target network update period (the paper: 2500)
    :param seed: seed of the random search and first run seed
    :param experiments: which experiments to run
    :param env_id: the task (any registered env with ``Discrete`` actions; the batched engine runs the sparse
        Reacher's runs, the SB3 classes the others)
    :param env_kwargs: keyword arguments of ``gym.make(env_id, ...)``
    :param teacher: the teacher options of the feedback runs (``RunSpec.teacher``: e.g. ``oracle``, the path of the
        task's oracle where none is bundled, and ``oracle_tolerance``)
    """

    algorithms: tuple[str, ...] = ("dps", "tamer")
    baseline: str = "dqn"
    correctness: tuple[float, ...] = paper.CORRECTNESS
    steps: int = paper.STEPS
    feedback_stop: int = paper.FEEDBACK_STOP
    best_settings: int = paper.BEST_SETTINGS
    best_runs: int = paper.BEST_RUNS
    average_settings: int = paper.AVERAGE_SETTINGS
    ranges: tuple[tuple[str, tuple[float, float]], ...] = tuple(paper.SEARCH_RANGES.items())
    dqn_learning_rate: float = paper.DQN_LEARNING_RATE
    target_update_interval: int = paper.TARGET_UPDATE_INTERVAL
    seed: int = 0
    experiments: tuple[str, ...] = EXPERIMENTS
    env_id: str = SPARSE_REACHER_ID
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    teacher: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        for name in ("steps", "best_settings", "best_runs", "average_settings"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.feedback_stop < 0:
            raise ValueError(f"feedback_stop must be >= 0, got {self.feedback_stop}")
        for p in self.correctness:
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"correctness must be in [0, 1], got {p}")
        for name, (low, high) in self.ranges:
            if not 0.0 < low <= high:
                raise ValueError(f"the range of {name} must satisfy 0 < low <= high, got [{low}, {high}]")
        unknown = set(self.experiments) - set(EXPERIMENTS)
        if unknown:
            raise ValueError(f"experiments must be among {EXPERIMENTS}, got {sorted(unknown)}")

    def settings(self, experiment: str, algorithm: str) -> list[dict[str, float]]:
        """The hyper-parameter settings of ``algorithm`` in ``experiment`` (the same for every P)."""
        n_settings = self.best_settings if experiment == "best" else self.average_settings
        # One generator per (experiment, algorithm): adding an algorithm does not change the others' draws
        rng = np.random.default_rng([self.seed, EXPERIMENTS.index(experiment), _stable_hash(algorithm)])
        return [sample_log_uniform(dict(self.ranges), rng) for _ in range(n_settings)]

    def runs(self, experiment: str) -> list[RunSpec]:
        """Every run of one experiment, the baseline's included."""
        n_runs = self.best_runs if experiment == "best" else 1
        n_settings = self.best_settings if experiment == "best" else self.average_settings
        common: dict[str, Any] = dict(
            steps=self.steps, feedback_stop=self.feedback_stop, env_id=self.env_id, env_kwargs=self.env_kwargs
        )
        dqn = (("learning_rate", self.dqn_learning_rate), ("target_update_interval", self.target_update_interval))
        specs = []
        for algorithm in self.algorithms:
            for index, setting in enumerate(self.settings(experiment, algorithm)):
                for p in self.correctness:
                    for run in range(n_runs):
                        specs.append(
                            RunSpec(
                                algorithm,
                                seed=self.seed + index * n_runs + run,
                                correctness=p,
                                hyperparameters=(*dqn, *sorted(setting.items())),
                                experiment=experiment,
                                setting=index,
                                teacher=self.teacher,
                                **common,
                            )
                        )
        # The baseline: as many runs as each feedback group, shared by every P
        baseline_runs = n_runs if experiment == "best" else n_settings
        specs += [
            RunSpec(self.baseline, seed=self.seed + run, hyperparameters=dqn, experiment=experiment, **common)
            for run in range(baseline_runs)
        ]
        return specs

    def all_runs(self) -> list[RunSpec]:
        return [spec for experiment in self.experiments for spec in self.runs(experiment)]

    def as_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["ranges"] = {name: list(bounds) for name, bounds in self.ranges}
        data["env_kwargs"] = dict(self.env_kwargs)
        data["teacher"] = dict(self.teacher)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Protocol":
        """The protocol ``as_dict`` wrote (a sweep's ``protocol.json``; one written before the env was in it is the
        sparse Reacher's)."""
        data = dict(data)
        data["ranges"] = tuple((name, tuple(bounds)) for name, bounds in data["ranges"].items())
        for name in ("algorithms", "correctness", "experiments"):
            data[name] = tuple(data[name])
        for name in ("env_kwargs", "teacher"):
            data[name] = tuple(sorted(dict(data.get(name, {})).items()))
        return cls(**data)


def sample_log_uniform(ranges: dict[str, tuple[float, float]], rng: np.random.Generator) -> dict[str, float]:
    """One value per range, drawn uniformly in [log low, log high] and exponentiated (the paper's random search)."""
    return {name: float(math.exp(rng.uniform(math.log(low), math.log(high)))) for name, (low, high) in ranges.items()}


def _stable_hash(text: str) -> int:
    return int.from_bytes(text.encode(), "little") % (2**31)


#: ``--scale`` presets: every count can still be overridden
SCALES: dict[str, dict[str, Any]] = {
    # Seconds: for tests and to see that everything runs
    "smoke": dict(steps=300, feedback_stop=100, best_settings=2, best_runs=2, average_settings=2),
    # Minutes on a laptop: the main job of make demo
    "demo": dict(steps=6_000, feedback_stop=3_000, best_settings=2, best_runs=2, average_settings=3),
    # The paper: about 700 runs of 100k steps per experiment
    "paper": dict(
        steps=paper.STEPS,
        feedback_stop=paper.FEEDBACK_STOP,
        best_settings=paper.BEST_SETTINGS,
        best_runs=paper.BEST_RUNS,
        average_settings=paper.AVERAGE_SETTINGS,
    ),
}
