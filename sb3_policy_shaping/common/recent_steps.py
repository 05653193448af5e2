"""
The recent steps of training, kept so that a label that arrives late (a person's key press, a delayed teacher)
finds the observation and the action of the step it is about, or is refused.
"""

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_obs_shape

from sb3_policy_shaping.checks import check_positive_int


class RecentSteps:
    """
    A ring of the last ``capacity`` time steps: for each, the observation the action was taken in (as the
    environment gave it), the action and the environment index. Time steps are the global step numbers of
    training (with ``n_envs`` environments, one ``env.step`` makes ``n_envs`` of them, environment ``i`` the
    ``i``-th).

    :param observation_space: the observation space
    :param capacity: how many of the most recent steps are kept (>= 1)
    """

    def __init__(self, observation_space: spaces.Space, capacity: int) -> None:
        self.capacity = check_positive_int(capacity, "capacity")
        self.observation_space = observation_space
        obs_shape = get_obs_shape(observation_space)
        if isinstance(observation_space, spaces.Dict):
            assert isinstance(obs_shape, dict)
            self.observations: np.ndarray | dict[str, np.ndarray] = {
                key: np.zeros((self.capacity, *shape), dtype=observation_space[key].dtype) for key, shape in obs_shape.items()
            }
        else:
            assert isinstance(obs_shape, tuple)
            self.observations = np.zeros((self.capacity, *obs_shape), dtype=observation_space.dtype)
        self.actions = np.zeros(self.capacity, dtype=np.int64)
        self.env_indices = np.zeros(self.capacity, dtype=np.int64)
        self.timesteps = np.full(self.capacity, -1, dtype=np.int64)  # -1: an empty slot

    def record(self, first_timestep: int, observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        """
        Keep the steps of one ``env.step`` of every environment.

        :param first_timestep: the time step of environment 0
        :param observations: one observation per environment
        :param actions: the action each environment took
        :return: the time steps recorded, one per environment
        """
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        timesteps = first_timestep + np.arange(len(actions))
        start = first_timestep % self.capacity
        # (a slice where the steps do not wrap around the ring: cheaper than indexing by an array)
        slots: slice | np.ndarray = (
            slice(start, start + len(actions)) if start + len(actions) <= self.capacity else timesteps % self.capacity
        )
        if isinstance(self.observations, dict):
            for key, value in self.observations.items():
                value[slots] = np.asarray(observations[key]).reshape((len(actions), *value.shape[1:]))
        else:
            self.observations[slots] = np.asarray(observations).reshape((len(actions), *self.observations.shape[1:]))
        self.actions[slots] = actions
        self.env_indices[slots] = np.arange(len(actions))
        self.timesteps[slots] = timesteps
        return timesteps

    def contains(self, timesteps: np.ndarray) -> np.ndarray:
        """Whether each of ``timesteps`` is still kept (a boolean array)."""
        timesteps = np.asarray(timesteps, dtype=np.int64).reshape(-1)
        return (timesteps >= 0) & (self.timesteps[timesteps % self.capacity] == timesteps)

    def get(self, timesteps: np.ndarray) -> tuple[np.ndarray | dict[str, np.ndarray], np.ndarray, np.ndarray]:
        """
        The observations, actions and environment indices of ``timesteps`` (copies); every one must be kept
        (``contains``).
        """
        timesteps = np.asarray(timesteps, dtype=np.int64).reshape(-1)
        kept = self.contains(timesteps)
        if not kept.all():
            missing = timesteps[~kept]
            raise KeyError(f"time steps {missing.tolist()} are not among the {self.capacity} most recent steps")
        slots = timesteps % self.capacity
        if isinstance(self.observations, dict):
            observations: np.ndarray | dict[str, np.ndarray] = {key: value[slots] for key, value in self.observations.items()}
        else:
            observations = self.observations[slots]
        return observations, self.actions[slots], self.env_indices[slots]

    def get_step(self, timestep: int) -> tuple[np.ndarray | dict[str, np.ndarray], int, int]:
        """The observation, action and environment index of one kept time step (see ``get``)."""
        observations, actions, env_indices = self.get(np.array([timestep]))
        if isinstance(observations, dict):
            return {key: value[0] for key, value in observations.items()}, int(actions[0]), int(env_indices[0])
        return observations[0], int(actions[0]), int(env_indices[0])
