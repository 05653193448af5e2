"""Storage for the binary feedback a teacher gave on (observation, action) pairs."""

from typing import NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_obs_shape
from stable_baselines3.common.type_aliases import TensorDict
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecNormalize


def _weights_in_range(weights: np.ndarray) -> bool:
    """Whether every weight is a label's weight: finite, in (0, 1]."""
    return bool(np.isfinite(weights).all() and (weights > 0).all() and (weights <= 1).all())


class FeedbackSamples(NamedTuple):
    """
    A minibatch of labelled pairs, as tensors on the buffer's device; with the labels' indices in the buffer and
    their trainers (indices into the buffer's ``trainer_names``) as NumPy arrays, and their weights (a label
    credited to a frame with a probability: see ``FeedbackBuffer.add``) as a tensor, ``None`` when all are 1.
    """

    observations: th.Tensor | TensorDict
    actions: th.Tensor
    labels: th.Tensor
    indices: np.ndarray | None = None
    trainers: np.ndarray | None = None
    weights: th.Tensor | None = None


def relative_weights(weights: th.Tensor | None) -> th.Tensor | None:
    """
    The labels' weights over their batch mean (``None`` stays ``None``: every label counts 1): a loss averaged with
    them is the weighted mean of the labels' losses, whatever the weights' scale.
    """
    return None if weights is None else weights / weights.mean().clamp_min(1e-12)


def flat_rows(observations: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
    """A batch of observations as one flat row each (a ``Dict`` observation's keys side by side, in sorted order)."""
    if isinstance(observations, dict):
        n = len(next(iter(observations.values())))
        return np.concatenate([np.asarray(observations[key]).reshape(n, -1) for key in sorted(observations)], axis=1)
    observations = np.asarray(observations)
    return observations.reshape(len(observations), -1)


def are_binary(labels: np.ndarray) -> bool:
    """Whether every one of ``labels`` is 0 or 1 (two comparisons: ``np.isin`` costs several times more on the few
    labels of one step)."""
    return bool(((labels == 0.0) | (labels == 1.0)).all())


class FeedbackBuffer:
    """
    Every (observation, action, label, time step) a teacher labelled; what the feedback networks train on.

    It grows as needed (feedback is small next to a replay buffer) and never drops a label. Observations are
    stored as the environment gave them (before ``VecNormalize``) and normalised when sampled, as SB3's
    replay buffer does.

    :param observation_space: the observation space
    :param action_space: the (``Discrete``) action space
    :param device: where sampled tensors go
    :param initial_capacity: how many labels to allocate room for at first
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        device: th.device | str = "auto",
        initial_capacity: int = 1024,
    ) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"action_space must be Discrete, got {action_space}")
        self.observation_space = observation_space
        self.action_space = action_space
        self.device = get_device(device)
        self.size = 0
        self._n_positive = 0
        capacity = max(int(initial_capacity), 1)
        obs_shape = get_obs_shape(observation_space)
        if isinstance(observation_space, spaces.Dict):
            assert isinstance(obs_shape, dict)
            self.observations: np.ndarray | dict[str, np.ndarray] = {
                key: np.zeros((capacity, *shape), dtype=observation_space[key].dtype) for key, shape in obs_shape.items()
            }
        else:
            assert isinstance(obs_shape, tuple)
            self.observations = np.zeros((capacity, *obs_shape), dtype=observation_space.dtype)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.labels = np.zeros(capacity, dtype=np.float32)
        self.timesteps = np.zeros(capacity, dtype=np.int64)
        #: Who gave each label: an index into ``trainer_names``
        self.trainers = np.zeros(capacity, dtype=np.int32)
        self.trainer_names: list[str] = []
        #: How much each label counts in the losses, in (0, 1]: the probability that a person's press was about
        #: that step (credit over time); 1 for every label of a simulated teacher
        self.weights = np.ones(capacity, dtype=np.float32)
        self._all_weights_one = True
        #: How many labels were replaced (``relabel``): what was learnt from the old ones is to be computed afresh
        self.relabelled = 0

    def __setstate__(self, state: dict) -> None:
        # Buffers saved before labels recorded their trainer: every label is an unnamed teacher's
        if "trainers" not in state:
            state["trainers"] = np.zeros(len(state["actions"]), dtype=np.int32)
            state["trainer_names"] = ["teacher"]
        state.setdefault("relabelled", 0)
        # Buffers saved before labels had weights: every label counts fully
        if "weights" not in state:
            state["weights"] = np.ones(len(state["actions"]), dtype=np.float32)
            state["_all_weights_one"] = True
        self.__dict__.update(state)

    def trainer_of(self, index: int) -> str:
        """The trainer who gave label ``index``."""
        if not 0 <= index < self.size:
            raise IndexError(f"index must be in [0, {self.size - 1}], got {index}")
        return self.trainer_names[self.trainers[index]]

    @property
    def capacity(self) -> int:
        return len(self.actions)

    def __len__(self) -> int:
        return self.size

    @property
    def positive_rate(self) -> float:
        """Fraction of the labels received that are positive (0.0 when there are none)."""
        return self._n_positive / self.size if self.size else 0.0

    def recent_positive_rate(self, window: int) -> float:
        """Fraction of the last ``window`` labels that are positive (0.0 when there are none)."""
        start = max(self.size - window, 0)
        # (labels are 0 or 1: their float32 sum is exact)
        return float(self.labels[start : self.size].sum()) / (self.size - start) if self.size > start else 0.0

    def flat_observations(self) -> np.ndarray:
        """Every label's observation as one flat row (a ``Dict`` observation's keys side by side, in sorted order)."""
        if isinstance(self.observations, dict):
            return flat_rows({key: value[: self.size] for key, value in self.observations.items()})
        return flat_rows(self.observations[: self.size])

    def _grow(self, needed: int) -> None:
        capacity = self.capacity
        while capacity < needed:
            capacity *= 2

        def grown(array: np.ndarray) -> np.ndarray:
            new = np.zeros((capacity, *array.shape[1:]), dtype=array.dtype)
            new[: self.size] = array[: self.size]
            return new

        if isinstance(self.observations, dict):
            self.observations = {key: grown(value) for key, value in self.observations.items()}
        else:
            self.observations = grown(self.observations)
        self.actions, self.labels, self.timesteps = grown(self.actions), grown(self.labels), grown(self.timesteps)
        self.trainers = grown(self.trainers)
        self.weights = grown(self.weights)

    def add(
        self,
        observations: np.ndarray | dict[str, np.ndarray],
        actions: np.ndarray,
        labels: np.ndarray,
        timesteps: np.ndarray | int,
        trainer: str = "teacher",
        weights: np.ndarray | None = None,
    ) -> None:
        """
        Store a batch of labelled pairs.

        :param observations: batch of observations (as given to the teacher)
        :param actions: the actions that were labelled, shape (n,)
        :param labels: the labels in {0, 1}, shape (n,)
        :param timesteps: the time step each pair is about
        :param trainer: who gave the labels
        :param weights: how much each label counts in the losses, in (0, 1], shape (n,) (``None``: 1 each): the
            probability that the label is about that step, when a person's key press is credited to several frames
        """
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        labels = np.asarray(labels, dtype=np.float32).reshape(-1)
        n = len(actions)
        if len(labels) != n:
            raise ValueError(f"got {len(labels)} labels for {n} actions")
        if not are_binary(labels):
            raise ValueError(f"labels must be 0 or 1, got {np.unique(labels)}")
        if weights is not None:
            weights = np.asarray(weights, dtype=np.float32).reshape(-1)
            if len(weights) != n:
                raise ValueError(f"weights: got {len(weights)} weights for {n} labels")
            if not _weights_in_range(weights):
                raise ValueError(f"weights must be in (0, 1], got {weights.min()} to {weights.max()}")
        if n == 0:
            return
        if self.size + n > self.capacity:
            self._grow(self.size + n)
        end = self.size + n
        if isinstance(self.observations, dict):
            assert isinstance(observations, dict)
            for key, value in self.observations.items():
                value[self.size : end] = np.asarray(observations[key]).reshape((n, *value.shape[1:]))
        else:
            self.observations[self.size : end] = np.asarray(observations).reshape((n, *self.observations.shape[1:]))
        self.actions[self.size : end] = actions
        self.labels[self.size : end] = labels
        self.timesteps[self.size : end] = timesteps  # (one time step for all, or one each)
        if trainer not in self.trainer_names:
            self.trainer_names.append(str(trainer))
        self.trainers[self.size : end] = self.trainer_names.index(trainer)
        self.weights[self.size : end] = 1.0 if weights is None else weights
        if weights is not None and (weights != 1.0).any():
            self._all_weights_one = False
        self.size = end
        self._n_positive += int(labels.sum())

    def relabel(self, index: int, label: float, weight: float | None = None) -> None:
        """
        Replace label ``index``: the same step and action labelled again by the same trainer. The last label counts,
        with its weight; the same label given again keeps the larger of the two weights (a "wrong" said outright,
        then implied at half weight by advice for another action, stays a full "wrong").

        :param index: the label to replace
        :param label: its new value, 0 or 1
        :param weight: its new weight, in (0, 1] (``None``: the weight it had)
        """
        if not 0 <= index < self.size:
            raise IndexError(f"index must be in [0, {self.size - 1}], got {index}")
        if label not in (0, 1):
            raise ValueError(f"label must be 0 or 1, got {label!r}")
        if weight is not None:
            if not _weights_in_range(np.asarray([weight], dtype=np.float64)):
                raise ValueError(f"weight must be in (0, 1], got {weight!r}")
            if label == self.labels[index]:
                weight = max(weight, float(self.weights[index]))
        self._n_positive += int(label) - int(self.labels[index])
        self.labels[index] = label
        if weight is not None:
            self.weights[index] = weight
            self._all_weights_one = self._all_weights_one and weight == 1.0
        self.relabelled += 1

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> FeedbackSamples:
        """
        Sample labelled pairs uniformly, with replacement.

        :param batch_size: number of pairs
        :param env: the ``VecNormalize`` wrapper whose statistics normalise the observations, if any
        """
        if self.size == 0:
            raise ValueError("cannot sample from an empty FeedbackBuffer")
        indices = np.random.randint(0, self.size, size=batch_size)
        return self._get_samples(indices, env)

    def _get_samples(self, indices: np.ndarray, env: VecNormalize | None = None) -> FeedbackSamples:
        if isinstance(self.observations, dict):
            obs: np.ndarray | dict[str, np.ndarray] = {key: value[indices] for key, value in self.observations.items()}
        else:
            obs = self.observations[indices]
        if env is not None:
            obs = env.normalize_obs(obs)
        if isinstance(obs, dict):
            obs_tensor: th.Tensor | TensorDict = {key: th.as_tensor(value, device=self.device) for key, value in obs.items()}
        else:
            obs_tensor = th.as_tensor(obs, device=self.device)
        return FeedbackSamples(
            observations=obs_tensor,
            actions=th.as_tensor(self.actions[indices], device=self.device),
            labels=th.as_tensor(self.labels[indices], device=self.device),
            indices=indices,
            trainers=self.trainers[indices],
            weights=None if self._all_weights_one else th.as_tensor(self.weights[indices], device=self.device),
        )
