"""Copies of any registered Gymnasium env stepped together, as the batched engine steps its runs' envs."""

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_policy_shaping.checks import check_copy_actions, check_copy_seeds


class BatchedGymEnv:
    """
    ``n_envs`` copies of a registered Gymnasium env (``gym.make(env_id)``), stepped one after the other in one
    process, with ``BatchedSparseReacher``'s interface: what SB3's ``DummyVecEnv`` of one env gives each run (the
    first ``reset`` seeded, an episode that ends reset at once, unseeded, its last observation kept as the terminal
    observation). The sparse Reacher has a faster copy of its own (``BatchedSparseReacher``: one MuJoCo model).

    :param env_id: the env's id; its actions must be ``Discrete`` and its observations a flat float32 ``Box``
    :param n_envs: the number of copies (>= 1)
    """

    def __init__(self, env_id: str, n_envs: int) -> None:
        if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
            raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
        self.env_id = str(env_id)
        self.n_envs = int(n_envs)
        self.envs: list[Any] = [gym.make(self.env_id) for _ in range(self.n_envs)]
        self.observation_space = self.envs[0].observation_space
        self.action_space = self.envs[0].action_space
        problem = batchable_env_problem(self.observation_space, self.action_space)
        if problem is not None:
            self.close()
            raise ValueError(f"env_id: {self.env_id!r} {problem}")
        self._needs_reset = True

    def reset(self, seeds: Sequence[int | None]) -> np.ndarray:
        """
        Start a new episode in every copy.

        :param seeds: one seed per copy (an integer >= 0, or None: the copy's generator goes on)
        :return: the first observations, shape ``(n_envs, observation size)``, float32
        """
        seeds = check_copy_seeds(seeds, self.n_envs)
        observations = [env.reset(seed=None if seed is None else int(seed))[0] for env, seed in zip(self.envs, seeds)]
        self._needs_reset = False
        return np.asarray(observations, dtype=np.float32)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """
        One step of every copy, resetting those whose episode ends.

        :param actions: one action per copy, integers in ``[0, n - 1]``
        :return: ``(observations, rewards, terminated, truncated, info)`` as ``BatchedSparseReacher.step`` gives
            them: the observations (of the new episode for a copy that was reset), the rewards (float32), the flags,
            and ``info`` with ``dones`` and ``terminal_observations`` (the observations before any reset)
        """
        if self._needs_reset:
            raise RuntimeError("call reset(seeds) before step()")
        actions = check_copy_actions(actions, self.n_envs, int(self.action_space.n))
        size = int(self.observation_space.shape[0])
        observations = np.zeros((self.n_envs, size), dtype=np.float32)
        terminal = np.zeros((self.n_envs, size), dtype=np.float32)
        rewards = np.zeros(self.n_envs, dtype=np.float32)
        terminated = np.zeros(self.n_envs, dtype=bool)
        truncated = np.zeros(self.n_envs, dtype=bool)
        for index, (env, action) in enumerate(zip(self.envs, actions)):
            observation, reward, terminated[index], truncated[index], _ = env.step(int(action))
            rewards[index] = reward
            terminal[index] = observation
            if terminated[index] or truncated[index]:
                observation, _ = env.reset()
            observations[index] = observation
        return (
            observations,
            rewards,
            terminated,
            truncated,
            {"dones": terminated | truncated, "terminal_observations": terminal},
        )

    def close(self) -> None:
        for env in self.envs:
            env.close()


def batchable_env_problem(observation_space: spaces.Space, action_space: spaces.Space) -> str | None:
    """Why the batched engine cannot run an env of these spaces (``None``: it can)."""
    if not isinstance(action_space, spaces.Discrete):
        return f"has {action_space} actions: the batched engine needs Discrete actions"
    if not (isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1):
        return f"has {observation_space} observations: the batched engine needs a flat Box (no images)"
    if observation_space.dtype != np.float32:
        return f"has {observation_space.dtype} observations: the batched engine stores float32 ones"
    return None
