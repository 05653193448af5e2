"""Boltzmann exploration for SB3's value-based off-policy algorithms (eq. 4 of the paper)."""

import io
import pathlib
from collections.abc import Iterable
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import GymEnv

from sb3_policy_shaping.common.shaping import boltzmann_temperature
from sb3_policy_shaping.common.utils import atomic_write


def check_positive(value: float, name: str) -> float:
    if not value > 0.0:
        raise ValueError(f"{name} must be > 0, got {value}")
    return float(value)


def make_discrete_env(env: GymEnv | str | None, verbose: int = 0) -> GymEnv | None:
    """
    Make the environment from its id (as SB3 would) and raise a ``ValueError`` if its action space is not
    ``Discrete``, before any model is built.

    :param env: the environment or its Gymnasium id (``None`` when loading a model)
    :param verbose: verbosity level
    """
    env = maybe_make_env(env, verbose)
    if env is not None and not isinstance(env.action_space, spaces.Discrete):
        raise ValueError(
            f"env: the action space must be Discrete (one Q-value per action), got {env.action_space}; "
            "discretise it first (e.g. DiscreteSparseReacher-v0 for Reacher)"
        )
    return env


class BoltzmannExplorationMixin:
    """
    Replaces the epsilon-greedy exploration of a value-based SB3 algorithm (DQN, QR-DQN) by Boltzmann exploration
    over its Q-values with the temperature ``T(t) = T_min + (T_0 - T_min) exp(-t / decay)`` (eq. 4).

    Every environment of a VecEnv draws its own action, and the policy is sampled from the very first step
    (during ``learning_starts`` too), not a uniform action. The policy must be a ``BoltzmannPolicyMixin`` policy.
    Logs ``shaping/temperature``.
    """

    temperature_initial: float
    temperature_final: float
    temperature_decay: float

    def _init_boltzmann(self, temperature_initial: float, temperature_final: float, temperature_decay: float) -> None:
        self.temperature_initial = check_positive(temperature_initial, "temperature_initial")
        self.temperature_final = check_positive(temperature_final, "temperature_final")
        self.temperature_decay = check_positive(temperature_decay, "temperature_decay")

    @property
    def temperature(self) -> float:
        """The Boltzmann temperature at the current time step."""
        return boltzmann_temperature(
            self.num_timesteps,  # type: ignore[attr-defined]
            self.temperature_initial,
            self.temperature_final,
            self.temperature_decay,
        )

    def _update_schedules(self) -> None:
        """Set the policy's time-dependent quantities (here the temperature) from ``num_timesteps``."""
        self.policy.temperature.fill_(self.temperature)  # type: ignore[attr-defined]

    def _log_schedules(self) -> None:
        self.logger.record("shaping/temperature", self.policy.temperature.item())  # type: ignore[attr-defined]

    def _setup_model(self) -> None:
        super()._setup_model()  # type: ignore[misc]
        self._update_schedules()

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        result = super()._setup_learn(*args, **kwargs)  # type: ignore[misc]
        self._update_schedules()
        return result

    def _on_step(self) -> None:
        super()._on_step()  # type: ignore[misc]
        self._update_schedules()
        self._log_schedules()

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        # Sample the Boltzmann policy from step 0: no uniform warm-up before ``learning_starts``
        return super()._sample_action(0, action_noise, n_envs)  # type: ignore[misc]

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        Save the model as SB3 does, but atomically: a crash or a Ctrl-C during the save leaves any earlier file at
        ``path`` intact (the content goes to a temporary file that then replaces it).

        :param path: where to save (``.zip`` is added when the path has no extension), or a file object
        :param exclude: names of parameters not to save, on top of the defaults
        :param include: names of parameters to save that would otherwise be excluded
        """
        atomic_write(path, lambda file: super(BoltzmannExplorationMixin, self).save(file, exclude, include), suffix="zip")  # type: ignore[misc]

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Sample an action from the policy's distribution (``deterministic=False``) or take its mode.

        :param observation: the input observation
        :param state: unused (no recurrent policies)
        :param episode_start: unused
        :param deterministic: whether to take the most probable action
        :return: the action and the state (``None``)
        """
        # No epsilon-greedy here: the policy itself samples
        return self.policy.predict(observation, state, episode_start, deterministic)  # type: ignore[attr-defined]
