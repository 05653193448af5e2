from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from torch.nn import functional as F

from sb3_policy_shaping import paper
from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
from sb3_policy_shaping.common.feedback import FeedbackMixin
from sb3_policy_shaping.common.feedback_buffer import FeedbackSamples, relative_weights
from sb3_policy_shaping.common.feedback_settings import FeedbackSettings
from sb3_policy_shaping.common.policies import policy_aliases_of
from sb3_policy_shaping.common.shaping import attenuation_weight, human_reward_target
from sb3_policy_shaping.tamer_dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, TamerDQNPolicy
from sb3_policy_shaping.teachers.base import Teacher


class TamerDQN(FeedbackMixin, BoltzmannDQN):
    """
    DQN-TAMER (Arakawa et al., 2018, https://arxiv.org/abs/1810.11748): the paper's sibling baseline.

    A human-reward network H(s, .) is regressed (mean squared error) on the teacher's feedback on the action
    taken, +1 for positive and -1 for negative, and the agent acts by Boltzmann exploration (the same temperature
    schedule as ``BoltzmannDQN``) over ``alpha_q(t) Q(s, .) + alpha_h(t) H(s, .)`` with ``alpha_h(t) = attenuation^t``
    and ``alpha_q(t) = 1 - alpha_h(t)``, the weighting of Knox and Stone (2010) that the paper uses. The DQN
    learns from the environment's rewards. The teacher, callbacks and feedback schedule are those of
    ``PolicyShapingDQN`` (``sb3_policy_shaping.common.feedback``); without any feedback H is not used and this is a
    ``BoltzmannDQN``.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param teacher: the source of feedback (a ``Teacher`` or a callable ``(observations, actions) -> labels``);
        labels are 0 or 1, and 0 becomes -1 for H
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
    :param attenuation: alpha in (0, 1): the feedback's influence decays as ``alpha^t`` (DPS clamps pi_F to
        ``0.5 +- 0.5 alpha^t``, DQN-TAMER weighs its human reward by ``alpha^t``)
    :param feedback_stop: number of steps during which the teacher gives feedback (>= 0)
    :param feedback_learning_rate: learning rate of the feedback network (Adam, fused where torch can)
    :param feedback_l2: L2 regularisation of the feedback network's weights (>= 0): the loss gets ``l2 * ||w||^2``
    :param feedback_normalize_observations: whether the feedback network standardises flat (``Box``) observations
        feature by feature, with the mean and standard deviation of the labelled observations (the paper does not)
    :param feedback_net_arch: layer sizes of the feedback network's base (default [64, 64])
    :param feedback_batch_size: minibatch size of the feedback network's training (>= 1)
    :param feedback_gradient_steps: gradient steps each time the feedback network is trained (>= 1)
    :param feedback_gradient_steps_after_stop: gradient steps per training after ``feedback_stop`` (>= 1; default 1:
        the labels no longer change, and more buy nothing measurable, see the ablation in the docs; ``None``: as many as
        ``feedback_gradient_steps``)
    :param feedback_train_freq: train the feedback network every this many steps while feedback comes (>= 1)
    :param feedback_train_freq_after_stop: train it every this many steps after ``feedback_stop`` (>= 1)
    :param feedback_query: which steps of the feedback period the teacher is asked about: ``"every_step"`` (the
        paper), ``"random"`` (``feedback_budget`` steps drawn at random), ``"uncertainty"`` (the steps where the
        feedback ensemble's heads disagree most on the action taken, spread over the period; Deep Policy Shaping only)
        or ``"auto"`` (the default: every step without a budget, else the package's measured best way to spend the
        budget, ``queries.budget_choice``)
    :param feedback_budget: the number of labels to ask for in the feedback period (1 to ``feedback_stop``;
        ``None``: no limit, only with ``"every_step"`` or ``"auto"``)
    :param feedback_representation: what the feedback network reads: ``"raw"`` (the observation, the paper),
        ``"dynamics"`` (the observation, through a base also trained without labels on the replay buffer's
        transitions: the change of observation an action makes, and the action between two observations; flat
        ``Box`` observations only) or ``"q_features"`` (the Q-network's last hidden layer, detached)
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param policy_kwargs: additional arguments to be passed to the policy on creation (the feedback network's
        settings are given as the algorithm's own)
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = policy_aliases_of(MlpPolicy, CnnPolicy, MultiInputPolicy)
    policy: TamerDQNPolicy
    policy_partner: type = TamerDQNPolicy

    def __init__(
        self,
        policy: str | type[TamerDQNPolicy],
        env: GymEnv | str,
        teacher: Teacher | Any | None = None,
        *,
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
        attenuation: float = 0.99999,
        feedback_stop: int = paper.FEEDBACK_STOP,
        feedback_learning_rate: float = 5e-3,
        feedback_l2: float = 1e-4,
        feedback_normalize_observations: bool = True,
        feedback_net_arch: list[int] | None = None,
        feedback_batch_size: int = 256,
        feedback_gradient_steps: int = 4,
        feedback_gradient_steps_after_stop: int | None = 1,
        feedback_train_freq: int = paper.FEEDBACK_TRAIN_FREQ,
        feedback_train_freq_after_stop: int = paper.FEEDBACK_TRAIN_FREQ_AFTER_STOP,
        feedback_query: str = "auto",
        feedback_budget: int | None = None,
        feedback_representation: str = "raw",
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        arguments = locals()  # (the settings classes take their fields from the signature by name)
        policy_kwargs = self._init_feedback(
            teacher,
            policy_kwargs,
            FeedbackSettings.from_arguments(arguments),
        )
        super().__init__(
            policy,
            env,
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
            temperature_initial=temperature_initial,
            temperature_final=temperature_final,
            temperature_decay=temperature_decay,
            double_q=double_q,
            max_grad_norm=max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    @property
    def alpha_h(self) -> float:
        """The weight of the human reward at the current time step, ``attenuation ** t``."""
        return float(attenuation_weight(self.num_timesteps, self.attenuation))

    def _update_schedules(self) -> None:
        super()._update_schedules()
        self.policy.buffer_values.set("alpha_h", self.alpha_h)

    def _log_schedules(self) -> None:
        super()._log_schedules()
        self.logger.record("tamer/alpha_h", self.policy.buffer_values.get("alpha_h"))

    def _feedback_loss(self, samples: FeedbackSamples, with_scalars: bool = False) -> tuple[th.Tensor, dict[str, float]]:
        human_reward = self.policy.human_reward(samples.observations)
        predicted = human_reward.gather(1, samples.actions.long().view(-1, 1)).squeeze(1)
        target = human_reward_target(samples.labels)
        label_weights = relative_weights(samples.weights)  # (a press credited to several frames: see FeedbackBuffer.add)
        if label_weights is None:
            loss = F.mse_loss(predicted, target)
        else:
            loss = (F.mse_loss(predicted, target, reduction="none") * label_weights).mean()
        if not with_scalars:
            return loss, {}
        with th.no_grad():
            sign_accuracy = ((predicted > 0) == (target > 0)).float().mean().item()
        return loss, {"label_accuracy": sign_accuracy}
