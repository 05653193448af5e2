"""What a teacher is: anything that labels (observation, action) pairs as optimal (1) or not (0)."""

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_obs_shape


@runtime_checkable
class Teacher(Protocol):
    """
    A source of binary feedback: ``label(observations, actions)`` returns, for a batch of observations and the
    action taken in each, 1 where the teacher finds the action optimal and 0 where not.
    A teacher may also have an ``observation_space``; it is then checked against the environment's.
    """

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray: ...


class CallableTeacher:
    """
    A teacher made of a plain function ``fn(observations, actions) -> labels``.

    :param fn: the labelling function
    :param observation_space: the observation space it expects, if known (checked against the environment's)
    """

    def __init__(
        self,
        fn: Callable[[np.ndarray | dict[str, np.ndarray], np.ndarray], Any],
        observation_space: spaces.Space | None = None,
    ) -> None:
        self.fn = fn
        self.observation_space = observation_space

    def label(self, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        return np.asarray(self.fn(observations, actions), dtype=np.float32).reshape(-1)

    def __repr__(self) -> str:
        return f"CallableTeacher({self.fn!r})"


def as_teacher(teacher: Any) -> Teacher:
    """Return ``teacher`` if it has a ``label`` method, wrap it if it is a plain callable, else raise a ``TypeError``."""
    if isinstance(teacher, Teacher):
        return teacher
    if callable(teacher):
        return CallableTeacher(teacher)
    raise TypeError(
        f"teacher must have a label(observations, actions) method or be such a callable, got {type(teacher).__name__}"
    )


def gives_advice(teacher: Any) -> bool:
    """
    Whether a teacher names actions (an ``advise(observations)`` method, as ``AdviceTeacher``'s): its
    ``gives_advice`` attribute where it has one (the wrappers and panels: whether a teacher inside does), else whether
    it has such a method.
    """
    flag = getattr(teacher, "gives_advice", None)
    return bool(flag) if flag is not None else callable(getattr(teacher, "advise", None))


class AdviceLabels(NamedTuple):
    """The labels a batch of advice gives (``advice_labels``): for each, the row of the advice it comes from, the
    action, the label (1: the named action, 0: another one) and its weight."""

    rows: np.ndarray
    actions: np.ndarray
    labels: np.ndarray
    weights: np.ndarray


def advice_labels(named: np.ndarray, n_actions: int, others_weight: float) -> AdviceLabels:
    """
    How advice enters the loss, wherever it comes from (``AdviceTeacher``, the teaching page's digit keys): the
    named action labelled "optimal" at weight 1, then each other action of the same rows labelled "not optimal" at
    ``others_weight`` (none at 0; several actions may be optimal, so those labels are down-weighted guesses).

    :param named: the action named by each advice, integers in [0, n_actions), shape (n,)
    :param n_actions: the number of actions
    :param others_weight: the weight of each other action's label 0, in [0, 1]
    """
    named = np.asarray(named, dtype=np.int64).reshape(-1)
    n = len(named)
    rows, others = np.nonzero((np.arange(n_actions) != named[:, None]) & (others_weight > 0.0))
    return AdviceLabels(
        rows=np.concatenate([np.arange(n), rows]),
        actions=np.concatenate([named, others]),
        labels=np.concatenate([np.ones(n), np.zeros(len(rows))]).astype(np.float32),
        weights=np.concatenate([np.ones(n), np.full(len(rows), float(others_weight))]),
    )


def check_teacher_observation_space(teacher: Teacher, observation_space: spaces.Space) -> None:
    """
    Raise a ``ValueError`` if the teacher declares an observation space whose shape differs from the environment's.

    :param teacher: the teacher
    :param observation_space: the environment's observation space
    """
    teacher_space = getattr(teacher, "observation_space", None)
    if teacher_space is None or observation_space is None:
        return
    teacher_shape, env_shape = get_obs_shape(teacher_space), get_obs_shape(observation_space)
    if teacher_shape != env_shape:
        raise ValueError(
            f"teacher: its observation shape {teacher_shape} differs from the environment's {env_shape}; "
            "give a teacher trained on the same observations"
        )
