"""
Simulated people: teachers that label only some steps, at a limited rate, late, wrong more often where the
choice is hard, or several of them in turn. Each wrapper is seeded (its own random generator), has a ``name``
(the trainer name its labels are recorded under) and passes the wrapped teacher's ``observation_space`` through,
so they compose: ``DelayedTeacher(SparseTeacher(NoisyTeacher(oracle, 0.9), 0.3), 2, 1)``.

A label of NaN means "no label" (the teacher abstains): nothing is stored for that step.
"""

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_policy_shaping import paper
from sb3_policy_shaping.checks import (
    check_choice,
    check_non_negative,
    check_non_negative_int,
    check_positive,
    check_positive_int,
    check_rate,
)
from sb3_policy_shaping.teachers.base import Teacher, as_teacher, gives_advice
from sb3_policy_shaping.teachers.oracles import QValueOracle
from sb3_policy_shaping.token_bucket import TokenBucket

#: The attributes a wrapper answers with the wrapped teacher's, if it has them (a delayed or a panel teacher inside)
PASSED_THROUGH = ("delays", "last_trainers", "advice_others_weight")

#: How ``TeacherPanel`` picks the trainer of each step
PANEL_SCHEDULES = ("round_robin", "random")


def _labels_of(teacher: Teacher, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
    return np.asarray(teacher.label(observations, actions), dtype=np.float32).reshape(-1)


def _rows(observations: np.ndarray | dict[str, np.ndarray], mask: np.ndarray) -> np.ndarray | dict[str, np.ndarray]:
    """The rows of a batch of observations (a ``Dict`` observation's, key by key) where ``mask`` is true."""
    if isinstance(observations, dict):
        return {key: np.asarray(obs)[mask] for key, obs in observations.items()}
    return np.asarray(observations)[mask]


class TeacherWrapper:
    """
    The common part of the wrappers: the wrapped teacher, a seeded generator, a ``name`` (the one given, else the
    wrapped teacher's, else ``None``: the callback then records its labels under the wrapper's class name) and the
    wrapped teacher's ``observation_space``.
    """

    def __init__(self, teacher: Teacher | Any, seed: int | None = None, name: str | None = None) -> None:
        self.teacher = as_teacher(teacher)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.name = name if name is not None else getattr(self.teacher, "name", None)
        self.observation_space = getattr(self.teacher, "observation_space", None)

    #: Which steps of its last ``label`` call it passed on (``None``: all of them); its advice is kept on those
    _kept: np.ndarray | None = None

    def advise(self, observations: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """
        The wrapped teacher's advice (see ``AdviceTeacher``) on the steps of the last ``label`` call that this wrapper
        passed on, ``-1`` elsewhere and where the wrapped teacher gives none.

        :param observations: the observations of the last ``label`` call
        """
        inner = getattr(self.teacher, "advise", None)
        n = len(next(iter(observations.values()))) if isinstance(observations, dict) else len(observations)
        if inner is None:
            return np.full(n, -1, dtype=np.int64)
        advice = np.asarray(inner(observations), dtype=np.int64).reshape(-1).copy()
        if self._kept is not None and len(self._kept) == len(advice):
            advice[~self._kept] = -1
        return advice

    @property
    def gives_advice(self) -> bool:
        """Whether the wrapped teacher gives advice (see ``teachers.gives_advice``)."""
        return gives_advice(self.teacher)

    def __getattr__(self, attribute: str) -> Any:
        # Only reached for attributes the wrapper lacks: a delayed teacher or a panel inside shows through
        teacher = self.__dict__.get("teacher")
        if attribute in PASSED_THROUGH and teacher is not None:
            return getattr(teacher, attribute)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {attribute!r}")

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        return _labels_of(self.teacher, observations, actions)


class SparseTeacher(TeacherWrapper):
    """
    Labels each step with probability ``rate`` (independently), else abstains (NaN).

    :param teacher: the teacher whose labels are kept or dropped
    :param rate: the probability of a label, in (0, 1]
    :param seed: seed of the choice
    :param name: the trainer name of its labels (default: the wrapped teacher's)
    """

    def __init__(self, teacher: Teacher | Any, rate: float, seed: int | None = None, name: str | None = None) -> None:
        super().__init__(teacher, seed, name)
        self.rate = check_rate(rate, "rate")

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        labels = _labels_of(self.teacher, observations, actions)
        keep = self.rng.random(len(labels)) < self.rate
        self._kept = keep
        return np.where(keep, labels, np.nan).astype(np.float32)

    def __repr__(self) -> str:
        return f"SparseTeacher({self.teacher!r}, rate={self.rate}, seed={self.seed})"


class PeriodicTeacher(TeacherWrapper):
    """
    Labels one step in ``period``: the first step it is asked about, then every ``period``-th (steps 0, period,
    2 period, ... when it is asked about every step, as ``TeacherFeedbackCallback`` does by default), and abstains
    (NaN) on the others. With several environments a step labels all of them or none. The reading of the paper's
    section 3.4 where the oracle gives feedback every 10 steps (``period=10``) rather than on every step.

    :param teacher: the teacher whose labels are kept one step in ``period``
    :param period: steps from one label to the next (>= 1; 1 keeps every label)
    :param seed: unused (no randomness), kept for a common signature
    :param name: the trainer name of its labels (default: the wrapped teacher's)
    """

    def __init__(self, teacher: Teacher | Any, period: int, seed: int | None = None, name: str | None = None) -> None:
        super().__init__(teacher, seed, name)
        self.period = check_positive_int(period, "period")
        self.steps = 0

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        keep = self.steps % self.period == 0
        self.steps += 1
        n = len(np.asarray(actions).reshape(-1))
        self._kept = np.full(n, keep)
        # (the wrapped teacher is asked about the kept steps only: its draws and turns are those of its labels)
        if keep:
            return _labels_of(self.teacher, observations, actions)
        return np.full(n, np.nan, dtype=np.float32)

    def labelled_steps(self, n: int) -> np.ndarray:
        """
        The steps it labels among the next ``n`` it is asked about (0: the next one), as ``label`` picks them; it
        abstains on the others. Nothing is asked and nothing changes (a caller that asks the wrapped teacher about
        these steps itself, as the batched engine does, leaves this teacher's count of steps where it was).

        :param n: the number of steps
        :return: their indices in [0, n), increasing
        """
        first = -self.steps % self.period
        return np.arange(first, n, self.period)

    def __repr__(self) -> str:
        return f"PeriodicTeacher({self.teacher!r}, period={self.period})"


class RateLimitedTeacher(TeacherWrapper):
    """
    Gives at most ``labels_per_second`` labels a second of displayed time (``fps`` steps a second): a token bucket
    that fills by ``labels_per_second / fps`` each step, up to ``burst`` labels, and starts full. A label of the
    wrapped teacher is passed on when a whole token is there (and takes it), else dropped (NaN). Over ``n`` steps
    it gives at most ``burst + n * labels_per_second / fps`` labels, and that many (less one) when the wrapped
    teacher always labels. With several environments, each step of each environment counts as displayed time
    (one person watching every environment).

    :param teacher: the teacher whose labels are limited
    :param labels_per_second: the most labels a second (> 0)
    :param fps: steps shown a second (> 0)
    :param burst: the most labels saved up for a burst (>= 1)
    :param seed: unused (no randomness), kept for a common signature
    :param name: the trainer name of its labels (default: the wrapped teacher's)
    """

    def __init__(
        self,
        teacher: Teacher | Any,
        labels_per_second: float,
        fps: float,
        seed: int | None = None,
        burst: float = 1.0,
        name: str | None = None,
    ) -> None:
        super().__init__(teacher, seed, name)
        self.labels_per_second = check_positive(labels_per_second, "labels_per_second")
        self.fps = check_positive(fps, "fps")
        self.bucket = TokenBucket(burst)
        self.burst = self.bucket.burst
        self._fill = self.labels_per_second / self.fps

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        labels = _labels_of(self.teacher, observations, actions)
        kept = np.zeros(len(labels), dtype=bool)
        advises = self.gives_advice  # (a step with advice takes a token too, whether or not it has a label)
        for index in range(len(labels)):
            self.bucket.add(self._fill)
            if np.isnan(labels[index]) and not advises:
                continue
            kept[index] = self.bucket.take()
            if not kept[index]:
                labels[index] = np.nan
        self._kept = kept
        return labels

    def __repr__(self) -> str:
        return (
            f"RateLimitedTeacher({self.teacher!r}, labels_per_second={self.labels_per_second}, fps={self.fps}, "
            f"burst={self.burst})"
        )


class DelayedTeacher(TeacherWrapper):
    """
    A teacher whose labels reach the agent late: it judges a step now (its label is about that step's observation
    and action) but the label arrives ``delay_steps`` +- ``jitter_steps`` steps later (an integer drawn uniformly
    in ``[delay_steps - jitter_steps, delay_steps + jitter_steps]``, so the mean delay is ``delay_steps``).
    ``TeacherFeedbackCallback`` delivers each label at its arrival and credits it to the step ``credit_delay``
    steps before the arrival: a wrong guess of the delay puts the label on another step's (observation, action),
    as with a person. Steps are those of one environment (with several, a label about environment ``i`` arrives
    ``delay`` steps of environment ``i`` later).

    :param teacher: the teacher whose labels are delayed
    :param delay_steps: the mean delay, in steps (an integer >= 0)
    :param jitter_steps: the most the delay differs from its mean (an integer in [0, ``delay_steps``]: no label
        arrives before its step)
    :param seed: seed of the delays
    :param name: the trainer name of its labels (default: the wrapped teacher's)
    """

    def __init__(
        self,
        teacher: Teacher | Any,
        delay_steps: int,
        jitter_steps: int = 0,
        seed: int | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(teacher, seed, name)
        self.delay_steps = check_non_negative_int(delay_steps, "delay_steps")
        self.jitter_steps = check_non_negative_int(jitter_steps, "jitter_steps")
        if self.jitter_steps > self.delay_steps:
            raise ValueError(
                f"jitter_steps must be in [0, delay_steps] = [0, {self.delay_steps}] (a label cannot arrive before "
                f"its step), got {jitter_steps!r}"
            )

    def delays(self, n: int) -> np.ndarray:
        """The arrival delay, in steps, of each of the ``n`` labels just given (integers >= 0)."""
        low, high = self.delay_steps - self.jitter_steps, self.delay_steps + self.jitter_steps
        return self.rng.integers(low, high + 1, size=n)

    def __repr__(self) -> str:
        return f"DelayedTeacher({self.teacher!r}, delay_steps={self.delay_steps}, jitter_steps={self.jitter_steps})"


class BoltzmannRationalTeacher:
    """
    A teacher that errs more where the choice is hard: the right label is the oracle's (``QValueOracle``: optimal
    when ``Q(s, a) >= max Q - tolerance |max Q|``), given with probability
    ``sigmoid(rationality * |margin| / scale)``, where ``margin = Q(s, a) - (max Q - tolerance |max Q|)`` and
    ``scale = tolerance |max Q|`` (the width of the optimal band; ``|max Q|`` when ``tolerance`` is 0). So an action
    on the threshold gets a coin flip, the best action is right with probability ``sigmoid(rationality)`` (0.73 at
    1, 0.95 at 3) and actions far from the threshold almost always.

    :param q_model: a trained SB3 model with Q-values (DQN, QR-DQN, ...) or a ``QValueOracle``
    :param rationality: how sharply the error falls with the margin (> 0)
    :param tolerance: the oracle's relative tolerance (>= 0; ignored when ``q_model`` is a ``QValueOracle``)
    :param seed: seed of the errors
    :param name: the trainer name of its labels
    """

    def __init__(
        self,
        q_model: BaseAlgorithm | QValueOracle,
        rationality: float,
        tolerance: float = paper.ORACLE_TOLERANCE,
        seed: int | None = None,
        name: str | None = None,
    ) -> None:
        self.rationality = check_positive(rationality, "rationality")
        if isinstance(q_model, QValueOracle):
            self.oracle = q_model
        else:
            self.oracle = QValueOracle(q_model, check_non_negative(tolerance, "tolerance"))
        self.tolerance = self.oracle.tolerance
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.name = name
        self.observation_space = self.oracle.observation_space
        self.n_labels = 0
        self.n_right = 0
        self._sum_right_probability = 0.0

    def margins(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The margin of each action over the optimality threshold, and the scale it is measured in."""
        q = self.oracle.q_values(observations)
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        if len(actions) != len(q):
            raise ValueError(f"got {len(actions)} actions for {len(q)} observations")
        best = q.max(axis=1)
        band = self.tolerance * np.abs(best)
        scale = np.maximum(band if self.tolerance > 0 else np.abs(best), 1e-8)
        return q[np.arange(len(actions)), actions] - (best - band), scale

    def right_probability(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        """The probability that the label of each (observation, action) is right."""
        margin, scale = self.margins(observations, actions)
        return 1.0 / (1.0 + np.exp(-self.rationality * np.abs(margin) / scale))

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        margin, scale = self.margins(observations, actions)
        right_probability = 1.0 / (1.0 + np.exp(-self.rationality * np.abs(margin) / scale))
        right = self.rng.random(len(margin)) < right_probability
        optimal = margin >= 0
        self.n_labels += len(margin)
        self.n_right += int(right.sum())
        self._sum_right_probability += float(right_probability.sum())
        return np.where(right, optimal, ~optimal).astype(np.float32)

    @property
    def correctness(self) -> float:
        """Its accuracy so far: the fraction of its labels that were right (NaN before any label)."""
        return self.n_right / self.n_labels if self.n_labels else float("nan")

    @property
    def expected_correctness(self) -> float:
        """The mean probability of a right label over the (observation, action) pairs it labelled so far."""
        return self._sum_right_probability / self.n_labels if self.n_labels else float("nan")

    def __repr__(self) -> str:
        return f"BoltzmannRationalTeacher({self.oracle!r}, rationality={self.rationality}, seed={self.seed})"


class TeacherPanel:
    """
    Several trainers labelling one run: each step is labelled by one of them, in turn (``"round_robin"``, over the
    steps of every environment) or drawn at random (``"random"``, uniformly). Only the chosen trainer is asked.
    ``last_trainers`` names the trainer of each label of the last call; ``TeacherFeedbackCallback`` records each
    label under it. A trainer's name is its ``name`` attribute, else ``f"trainer{i}"``; names must differ.
    Delayed trainers are not accepted in a panel: delay the panel instead (``DelayedTeacher(TeacherPanel(...))``).

    :param teachers: the trainers (at least one)
    :param schedule: ``"round_robin"`` or ``"random"``
    :param seed: seed of the random schedule
    """

    def __init__(self, teachers: Sequence[Teacher | Any], schedule: str = "round_robin", seed: int | None = None) -> None:
        if isinstance(teachers, (str, bytes)) or not isinstance(teachers, Sequence) or len(teachers) == 0:
            raise ValueError(f"teachers must be a non-empty list of teachers, got {teachers!r}")
        self.teachers = [as_teacher(teacher) for teacher in teachers]
        if any(hasattr(teacher, "delays") for teacher in self.teachers):
            raise ValueError("teachers: a panel cannot hold delayed teachers; wrap the panel in DelayedTeacher instead")
        self.schedule = check_choice(schedule, "schedule", PANEL_SCHEDULES)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.trainer_names = [str(getattr(teacher, "name", None) or f"trainer{i}") for i, teacher in enumerate(self.teachers)]
        if len(set(self.trainer_names)) != len(self.trainer_names):
            raise ValueError(f"teachers: the trainers' names must differ, got {self.trainer_names}")
        self.name = "panel"
        spaces_given = [getattr(teacher, "observation_space", None) for teacher in self.teachers]
        self.observation_space = next((space for space in spaces_given if space is not None), None)
        weights = {float(getattr(teacher, "advice_others_weight", 0.0)) for teacher in self.teachers if gives_advice(teacher)}
        if len(weights) > 1:
            raise ValueError(
                f"teachers: the advising trainers of a panel must have the same others_weight, got {sorted(weights)}"
            )
        self._advice_others_weight = weights.pop() if weights else 0.0
        #: The trainer of each label of the last call
        self.last_trainers = np.array([], dtype=object)
        self._last_chosen = np.zeros(0, dtype=np.int64)
        self._next = 0

    def choose(self, n: int) -> np.ndarray:
        """The index of the trainer of each of the next ``n`` steps."""
        if self.schedule == "random":
            return self.rng.integers(len(self.teachers), size=n)
        chosen = (self._next + np.arange(n)) % len(self.teachers)
        self._next = (self._next + n) % len(self.teachers)
        return chosen

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions).reshape(-1)
        chosen = self.choose(len(actions))
        labels = np.full(len(actions), np.nan, dtype=np.float32)
        for index in np.unique(chosen):
            mask = chosen == index
            labels[mask] = _labels_of(self.teachers[index], _rows(observations, mask), actions[mask])
        self.last_trainers = np.array(self.trainer_names, dtype=object)[chosen]
        self._last_chosen = chosen
        return labels

    @property
    def gives_advice(self) -> bool:
        """Whether one of its trainers gives advice."""
        return any(gives_advice(teacher) for teacher in self.teachers)

    @property
    def advice_others_weight(self) -> float:
        """The weight of the label "not optimal" of the actions its trainers' advice does not name (the same for all
        of them: checked when the panel is made)."""
        return self._advice_others_weight

    def advise(self, observations: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """
        The advice of the trainer chosen for each step of the last ``label`` call (``-1`` where that trainer gives
        none): the advice of a step is recorded under the trainer of its label.

        :param observations: the observations of the last ``label`` call
        """
        chosen = self._last_chosen
        advice = np.full(len(chosen), -1, dtype=np.int64)
        for index in np.unique(chosen):
            advise = getattr(self.teachers[index], "advise", None)
            if advise is None:
                continue
            mask = chosen == index
            advice[mask] = np.asarray(advise(_rows(observations, mask)), dtype=np.int64).reshape(-1)
        return advice

    def __repr__(self) -> str:
        return f"TeacherPanel({self.teachers!r}, schedule={self.schedule!r}, seed={self.seed})"
