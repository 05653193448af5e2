from typing import Any, ClassVar, cast

import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, PyTorchObs, Schedule
from stable_baselines3.dqn.policies import QNetwork
from torch import nn

from sb3_policy_shaping import paper
from sb3_policy_shaping.boltzmann_dqn.policies import BoltzmannDQNPolicy, CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_policy_shaping.checks import check_positive_int
from sb3_policy_shaping.common.boltzmann import NO_EPSILON_GREEDY, BoltzmannExplorationMixin, make_discrete_env
from sb3_policy_shaping.common.policies import policy_aliases_of


class DoubleQTarget:
    """
    What DQN's training reads as its target network when Double-DQN targets are on: the online network picks the
    next action, the target network evaluates it. Its output, shape (batch, 1), is that value, so that DQN's
    ``max`` over it is the Double-DQN value (van Hasselt et al. 2016).

    :param q_net: the online Q-network
    :param q_net_target: the target Q-network
    """

    __slots__ = ("q_net", "q_net_target")

    def __init__(self, q_net: nn.Module, q_net_target: nn.Module) -> None:
        self.q_net, self.q_net_target = q_net, q_net_target

    def __call__(self, next_observations: PyTorchObs) -> th.Tensor:
        next_actions = self.q_net(next_observations).argmax(dim=1, keepdim=True)
        return self.q_net_target(next_observations).gather(1, next_actions)


class BoltzmannDQN(BoltzmannExplorationMixin, DQN):
    """
    DQN with Double-DQN targets and Boltzmann exploration: the paper's "DQN" baseline.

    Actions are sampled from ``softmax(Q / T(t))`` with ``T(t) = T_min + (T_0 - T_min) exp(-t / decay)`` (eq. 4;
    by default 0.05 + 99.95 exp(-t / 25000)), for every environment of a VecEnv on its own and from the first
    step. ``predict(deterministic=True)`` takes the greedy action. Otherwise it is SB3's DQN (same parameters
    except the epsilon-greedy ones), with the paper's learning rate (1e-4) and target update interval (2500) as
    defaults. The Q-network's optimizer is Adam with ``fused=True`` where torch has it (see
    ``BoltzmannExplorationMixin``; ``policy_kwargs=dict(optimizer_kwargs={})`` gives SB3's plain Adam).

    Double DQN: https://arxiv.org/abs/1509.06461

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The learning rate, it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1) default 1 for hard update
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (see ``train_freq``)
        Set to ``-1`` means to do as many gradient steps as steps done in the environment during the rollout.
    :param replay_buffer_class: Replay buffer class to use (for instance ``HerReplayBuffer``).
        If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
    :param n_steps: When n_step > 1, uses n-step returns (with the NStepReplayBuffer) for the Q-value targets
    :param target_update_interval: update the target network every ``target_update_interval`` environment steps.
    :param temperature_initial: T_0, the Boltzmann temperature at step 0 (> 0)
    :param temperature_final: T_min, the temperature it decays to (> 0)
    :param temperature_decay: time constant of the decay, in environment steps (> 0)
    :param double_q: use Double-DQN targets (the online network picks the next action, the target network
        evaluates it); ``False`` gives SB3's DQN target
    :param max_grad_norm: The maximum value for the gradient clipping
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = policy_aliases_of(MlpPolicy, CnnPolicy, MultiInputPolicy)
    policy: BoltzmannDQNPolicy
    policy_partner: type = BoltzmannDQNPolicy

    def __init__(
        self,
        policy: str | type[BoltzmannDQNPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = paper.DQN_LEARNING_RATE,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 4,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_update_interval: int = paper.TARGET_UPDATE_INTERVAL,
        temperature_initial: float = paper.TEMPERATURE_INITIAL,
        temperature_final: float = paper.TEMPERATURE_FINAL,
        temperature_decay: float = paper.TEMPERATURE_DECAY,
        double_q: bool = True,
        max_grad_norm: float = 10,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        self._init_boltzmann(temperature_initial, temperature_final, temperature_decay, policy_kwargs)
        check_positive_int(target_update_interval, "target_update_interval")
        self.double_q = bool(double_q)
        super().__init__(
            policy,
            make_discrete_env(env, verbose),  # type: ignore[arg-type]  # (SB3's annotation omits the None its load() passes)
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            target_update_interval=target_update_interval,
            **NO_EPSILON_GREEDY,
            max_grad_norm=max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if not self.double_q:
            super().train(gradient_steps, batch_size)
            return
        # DQN's training, with a target network that gives the Double-DQN value of the next state
        q_net_target = self.q_net_target
        # (DQN.train only calls its target network: the stand-in answers with the Double-DQN value)
        self.q_net_target = cast(QNetwork, DoubleQTarget(self.q_net, q_net_target))
        try:
            super().train(gradient_steps, batch_size)
        finally:
            self.q_net_target = q_net_target
