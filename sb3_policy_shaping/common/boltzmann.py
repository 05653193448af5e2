"""Boltzmann exploration for SB3's value-based off-policy algorithms (eq. 4 of the paper): the policy side
(``BoltzmannPolicyMixin``) and the algorithm side (``BoltzmannExplorationMixin``)."""

import io
import pathlib
import warnings
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, Schedule
from stable_baselines3.common.utils import is_vectorized_observation, obs_as_tensor

from sb3_policy_shaping.checks import check_positive
from sb3_policy_shaping.common.files import atomic_write
from sb3_policy_shaping.common.policies import ActingObs, MixedIntoQValuePolicy, check_policy_partners, set_training_flags
from sb3_policy_shaping.common.shaping import _log_softmax, boltzmann_logits_np, boltzmann_temperature, sample_from_logits
from sb3_policy_shaping.numpy_twin import BufferValues, NumpyTwin, TwinnableNetwork
from sb3_policy_shaping.subnormals import subnormals_flushed

if TYPE_CHECKING:  # the type checker sees what the mixin is mixed into; at run time it is a plain mixin
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm as _MixedInto
else:
    _MixedInto = object

SelfBoltzmann = TypeVar("SelfBoltzmann", bound="BoltzmannExplorationMixin")

#: The epsilon-greedy parameters of DQN / QR-DQN, turned off: exploration is the Boltzmann policy's own sampling
NO_EPSILON_GREEDY: dict[str, float] = {
    "exploration_fraction": 0.0,
    "exploration_initial_eps": 0.0,
    "exploration_final_eps": 0.0,
}

#: Every output format of SB3's logger (a key recorded with all of them excluded is written nowhere)
_ALL_LOG_FORMATS = ("stdout", "log", "json", "csv", "tensorboard")


class UnsupportedActionSpaceError(AssertionError, ValueError):
    """
    An environment whose action space the algorithm does not support. An ``AssertionError``, as SB3's own check
    raises (so code written for SB3's DQN catches it), and a ``ValueError``, as for any other bad input.
    """


def make_discrete_env(env: GymEnv | str | None, verbose: int = 0) -> GymEnv | None:
    """
    Make the environment from its id (as SB3 would) and raise an ``UnsupportedActionSpaceError`` if its action
    space is not ``Discrete``, before any model is built.

    :param env: the environment or its Gymnasium id (``None`` when loading a model)
    :param verbose: verbosity level
    """
    if env is None:
        return None
    env = maybe_make_env(env, verbose)
    if env is not None and not isinstance(env.action_space, spaces.Discrete):
        raise UnsupportedActionSpaceError(
            f"env: the action space must be Discrete (one Q-value per action), got {env.action_space}; "
            "discretise it first (e.g. DiscreteSparseReacher-v0 for Reacher)"
        )
    return env


def fused_adam_supported(device: th.device) -> bool:
    """Whether torch has a fused Adam for tensors on ``device`` (CUDA, and the CPU from torch 2.4 on)."""
    try:
        th.optim.Adam([th.zeros(1, device=device, requires_grad=True)], fused=True)
    except (RuntimeError, TypeError, ValueError):
        return False
    return True


class BoltzmannPolicyMixin(MixedIntoQValuePolicy):
    """
    Makes a Q-value policy (SB3's ``DQNPolicy``, sb3-contrib's ``QRDQNPolicy``) act by Boltzmann exploration:
    ``predict(deterministic=False)`` samples from ``softmax(Q / T)``, ``deterministic=True`` takes the mode.

    The temperature is a buffer of the policy, so that ``policy.save()`` keeps it; the algorithm sets it at every
    step from its schedule. Subclasses define ``q_values(obs)``.
    """

    temperature: th.Tensor

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.register_buffer("temperature", th.tensor(1.0, device=self.device))
        self._q_twin = NumpyTwin(self._q_value_network)
        #: The 0-d buffers' values (temperature, and those of subclasses), read and set cheaply at every step
        self.buffer_values = BufferValues(self)

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the policy in training or evaluation mode (as SB3's, with a cheaper walk over the modules).

        :param mode: True for training mode
        """
        set_training_flags(self, mode)

    def q_values(self, obs: PyTorchObs) -> th.Tensor:
        """Q-values of every action, shape (batch, n_actions)."""
        raise NotImplementedError

    def _q_value_network(self) -> TwinnableNetwork | None:
        """
        The network of the Q-values, for their NumPy twin: features extractor, observation space, layers after the
        extractor (``None``: no twin, ``q_values`` is always used).
        """
        return None

    def _q_values_from_twin(self, outputs: np.ndarray) -> np.ndarray:
        """Q-values from the outputs of the NumPy twin of ``_q_value_network`` (the identity for a Q-network)."""
        return outputs

    def q_values_numpy(self, obs: ActingObs) -> np.ndarray:
        """``q_values`` as a float64 NumPy array, computed with NumPy when the Q-network is a CPU MLP."""
        outputs = self._q_twin(obs)
        if outputs is not None:
            return self._q_values_from_twin(outputs.astype(np.float64))
        if isinstance(obs, np.ndarray):
            obs = obs_as_tensor(obs, self.device)
        with th.no_grad():
            return self.q_values(obs).cpu().numpy().astype(np.float64)

    def action_logits(self, obs: ActingObs) -> np.ndarray:
        """
        Unnormalised log-probabilities of the policy's action distribution, a float64 NumPy array (batch, n_actions).
        (Action selection runs in NumPy: on a CPU, a few small NumPy operations cost less than their torch twins.)
        """
        return boltzmann_logits_np(self.q_values_numpy(obs), self.buffer_values.get("temperature"))

    def action_log_probs(self, obs: ActingObs) -> np.ndarray:
        """Log-probabilities of the policy's action distribution, a float64 NumPy array (batch, n_actions)."""
        return _log_softmax(self.action_logits(obs))

    def _predict(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # A CPU tensor: BasePolicy.predict moves it to NumPy at once
        return th.from_numpy(self._actions(obs, deterministic))

    def _actions(self, obs: ActingObs, deterministic: bool) -> np.ndarray:
        """The actions for a batch of observations: the mode of the policy's distribution, or a draw from it."""
        logits = self.action_logits(obs)
        return logits.argmax(axis=1) if deterministic else sample_from_logits(logits)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        The policy's action, as SB3's ``BasePolicy.predict``. A NumPy observation goes straight to the networks'
        NumPy twins when they have them (flat ``Box`` observations on the CPU), without the round trip through a
        tensor (which costs more than these small networks); anything else takes SB3's path.

        :param observation: the input observation
        :param state: unused (no recurrent policies)
        :param episode_start: unused
        :param deterministic: whether to take the most probable action
        :return: the action and the state (``None``)
        """
        if not isinstance(observation, np.ndarray) or not self._acts_in_numpy():
            return super().predict(observation, state, episode_start, deterministic)
        if self.training:
            self.set_training_mode(False)
        vectorized = is_vectorized_observation(observation, self.observation_space)
        actions = self._actions(observation.reshape((-1, *(self.observation_space.shape or ()))), deterministic)
        return (actions if vectorized else actions.squeeze(axis=0)), None

    def _acts_in_numpy(self) -> bool:
        """Whether the Q-network has a NumPy twin now (the feedback networks take NumPy observations either way)."""
        return self._q_twin.available


class BoltzmannExplorationMixin(_MixedInto):
    """
    Replaces the epsilon-greedy exploration of a value-based SB3 algorithm (DQN, QR-DQN) by Boltzmann exploration
    over its Q-values with the temperature ``T(t) = T_min + (T_0 - T_min) exp(-t / decay)`` (eq. 4).

    Every environment of a VecEnv draws its own action, and the policy is sampled from the very first step
    (during ``learning_starts`` too), not a uniform action. The policy must be a ``BoltzmannPolicyMixin`` policy.
    Logs ``shaping/temperature`` (and not SB3's ``rollout/exploration_rate``, always 0 here).

    The optimizer of the Q-network: SB3's default, Adam, with ``fused=True`` where torch has a fused Adam for the
    device (on a CPU it makes a gradient step of a small network much cheaper: the same algorithm, rounded
    differently). Said once at ``verbose >= 1``; a ``policy_kwargs`` with its own ``optimizer_class`` or
    ``optimizer_kwargs`` is used as given (``optimizer_kwargs={}`` for SB3's plain Adam). A model saved with the
    fused Adam and loaded where torch has none gets the plain Adam, with a warning.
    """

    #: The policy mixin the algorithm's policy needs (``check_policy_partners`` checks every class's)
    policy_partner: type = BoltzmannPolicyMixin
    policy: BoltzmannPolicyMixin
    temperature_initial: float
    temperature_final: float
    temperature_decay: float

    def _init_boltzmann(
        self,
        temperature_initial: float,
        temperature_final: float,
        temperature_decay: float,
        policy_kwargs: dict[str, Any] | None,
    ) -> None:
        # Whether the optimizer is the algorithm's default (Adam, then fused), or the user's choice (left as it is)
        self._default_optimizer = not {"optimizer_class", "optimizer_kwargs"} & set(policy_kwargs or {})
        self.temperature_initial = check_positive(temperature_initial, "temperature_initial")
        self.temperature_final = check_positive(temperature_final, "temperature_final")
        self.temperature_decay = check_positive(temperature_decay, "temperature_decay")

    @property
    def temperature(self) -> float:
        """The Boltzmann temperature at the current time step."""
        return float(
            boltzmann_temperature(self.num_timesteps, self.temperature_initial, self.temperature_final, self.temperature_decay)
        )

    def _update_schedules(self) -> None:
        """Set the policy's time-dependent quantities (here the temperature) from ``num_timesteps``."""
        self.policy.buffer_values.set("temperature", self.temperature)

    def _log_schedules(self) -> None:
        self.logger.record("shaping/temperature", self.policy.buffer_values.get("temperature"))

    def _setup_model(self) -> None:
        check_policy_partners(self)
        self._default_to_fused_adam()
        super()._setup_model()
        self._update_schedules()

    def _default_to_fused_adam(self) -> None:
        """Add ``fused=True`` to the default optimizer's keyword arguments (QR-DQN's own ``eps`` kept), if torch can."""
        policy_kwargs = self.policy_kwargs = dict(self.policy_kwargs)  # (not the user's dict)
        optimizer_kwargs = dict(policy_kwargs.get("optimizer_kwargs") or {})
        supported = fused_adam_supported(self.device)
        if self._default_optimizer and optimizer_kwargs.get("fused") and not supported:
            # A model saved where torch had a fused Adam, loaded where it has none: the plain Adam, same algorithm
            del optimizer_kwargs["fused"]
            policy_kwargs["optimizer_kwargs"] = optimizer_kwargs
            warnings.warn(f"{type(self).__name__}: no fused Adam on {self.device} here: the Q-network uses the plain Adam")
            return
        if (
            not self._default_optimizer
            or policy_kwargs.get("optimizer_class", th.optim.Adam) is not th.optim.Adam
            or {"fused", "foreach"} & set(optimizer_kwargs)
            or not supported
        ):
            return
        policy_kwargs["optimizer_kwargs"] = {**optimizer_kwargs, "fused": True}
        if self.verbose >= 1:
            print(
                f"{type(self).__name__}: the Q-network's optimizer is Adam with fused=True (faster: the same algorithm, "
                "rounded differently); "
                "policy_kwargs=dict(optimizer_kwargs={}) gives SB3's plain Adam"
            )

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        result = super()._setup_learn(*args, **kwargs)
        self._update_schedules()
        return result

    def _on_step(self) -> None:
        super()._on_step()
        # SB3's exploration rate is the (zero) epsilon of epsilon-greedy: the temperature is logged instead
        self.logger.record("rollout/exploration_rate", 0.0, exclude=_ALL_LOG_FORMATS)
        self._update_schedules()
        self._log_schedules()

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        # Sample the Boltzmann policy from step 0: no uniform warm-up before ``learning_starts``
        return super()._sample_action(0, action_noise, n_envs)

    def learn(
        self: SelfBoltzmann,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBoltzmann:
        """
        Train the model, as SB3's ``learn``.

        :param total_timesteps: the total number of samples (env steps) to train on
        :param callback: callback(s) called at every step with state of the algorithm
        :param log_interval: the number of episodes before logging
        :param tb_log_name: the name of the run for TensorBoard logging (default: the algorithm's class name)
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: display a progress bar using tqdm and rich
        :return: the trained model
        """
        try:
            return super().learn(
                total_timesteps=total_timesteps,
                callback=callback,
                log_interval=log_interval,
                tb_log_name=type(self).__name__ if tb_log_name is None else tb_log_name,
                reset_num_timesteps=reset_num_timesteps,
                progress_bar=progress_bar,
            )
        finally:
            self._on_learn_exit()

    def _on_learn_exit(self) -> None:
        """What to do when ``learn()`` returns or raises (SB3 calls its callbacks' ``on_training_end`` only when it
        returns)."""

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
        atomic_write(path, lambda file: super(BoltzmannExplorationMixin, self).save(file, exclude, include), suffix="zip")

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
        # No epsilon-greedy here: the policy itself samples (see subnormals for the flushing)
        with subnormals_flushed():
            return self.policy.predict(observation, state, episode_start, deterministic)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """
        Train the Q-network as the parent algorithm does, with subnormal floats flushed to zero meanwhile (the
        thread's setting is put back afterwards): the subnormal moments of dead units would slow the products down.

        :param gradient_steps: number of gradient steps
        :param batch_size: minibatch size
        """
        with subnormals_flushed():
            super().train(gradient_steps, batch_size)
