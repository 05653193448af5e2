from typing import Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from torch.nn import functional as F

from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
from sb3_policy_shaping.common.feedback import FeedbackMixin
from sb3_policy_shaping.common.feedback_buffer import FeedbackSamples
from sb3_policy_shaping.common.shaping import check_attenuation
from sb3_policy_shaping.tamer_dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, TamerDQNPolicy
from sb3_policy_shaping.teachers.base import Teacher

SelfTamerDQN = TypeVar("SelfTamerDQN", bound="TamerDQN")


class TamerDQN(FeedbackMixin, BoltzmannDQN):
    """
    DQN-TAMER (Arakawa et al., 2018, https://arxiv.org/abs/1810.11748): the paper's sibling baseline.

    A human-reward network H(s, .) is regressed (mean squared error) on the teacher's feedback on the action
    taken, +1 for positive and -1 for negative, and the agent acts by Boltzmann exploration (the same temperature
    schedule as ``BoltzmannDQN``) over ``alpha_q(t) Q(s, .) + alpha_h(t) H(s, .)`` with ``alpha_h(t) = attenuation^t``
    and ``alpha_q(t) = 1 - alpha_h(t)``, the weighting of Knox and Stone (2010) that the paper uses. The DQN
    learns from the environment's rewards. The teacher, callbacks and feedback schedule are those of
    ``PolicyShapingDQN``; without any feedback H is not used and this is a ``BoltzmannDQN``.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param teacher: the source of feedback (a ``Teacher`` or a callable ``(observations, actions) -> labels``);
        labels are 0 or 1, and 0 becomes -1 for H
    :param attenuation: alpha in (0, 1): ``alpha_h(t) = alpha^t``
    :param feedback_stop: number of steps during which the teacher gives feedback (>= 0)
    :param feedback_learning_rate: learning rate of H (Adam)
    :param feedback_l2: L2 regularisation of H's weights (>= 0)
    :param feedback_normalize_observations: whether H standardises flat (``Box``) observations feature by
        feature, with the mean and standard deviation of the labelled observations
    :param feedback_batch_size: minibatch size of H's training
    :param feedback_gradient_steps: gradient steps each time H is trained
    :param feedback_net_arch: hidden layer sizes of H (default [64, 64])
    :param feedback_train_freq: train H every this many steps while feedback comes
    :param feedback_train_freq_after_stop: train it every this many steps after ``feedback_stop``
    :param feedback_gradient_steps_after_stop: gradient steps per training after ``feedback_stop``
        (default: ``feedback_gradient_steps``; fewer make the long tail of a run cheaper)
    :param kwargs: the parameters of ``BoltzmannDQN`` (``learning_rate``, ``temperature_initial``, ``double_q``,
        ``tensorboard_log``, ``policy_kwargs``, ``seed``, ...)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: TamerDQNPolicy

    def __init__(
        self,
        policy: str | type[TamerDQNPolicy],
        env: GymEnv | str,
        teacher: Teacher | Any | None = None,
        attenuation: float = 0.99999,
        feedback_stop: int = 10_000,
        feedback_learning_rate: float = 5e-3,
        feedback_l2: float = 1e-4,
        feedback_normalize_observations: bool = True,
        feedback_batch_size: int = 256,
        feedback_gradient_steps: int = 4,
        feedback_net_arch: list[int] | None = None,
        feedback_train_freq: int = 10,
        feedback_train_freq_after_stop: int = 50,
        feedback_gradient_steps_after_stop: int | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        self.attenuation = check_attenuation(attenuation)
        policy_kwargs = self._init_feedback(
            teacher,
            feedback_stop,
            feedback_batch_size,
            feedback_gradient_steps,
            feedback_train_freq,
            feedback_train_freq_after_stop,
            policy_kwargs,
            feedback_gradient_steps_after_stop,
            feedback_learning_rate=feedback_learning_rate,
            feedback_l2=feedback_l2,
            feedback_normalize_observations=feedback_normalize_observations,
            feedback_net_arch=feedback_net_arch,
        )
        super().__init__(policy, env, policy_kwargs=policy_kwargs, _init_setup_model=_init_setup_model, **kwargs)

    @property
    def alpha_h(self) -> float:
        """The weight of the human reward at the current time step, ``attenuation ** t``."""
        return self.attenuation**self.num_timesteps

    def _update_schedules(self) -> None:
        super()._update_schedules()
        self.policy.alpha_h.fill_(self.alpha_h)

    def _log_schedules(self) -> None:
        super()._log_schedules()
        self.logger.record("tamer/alpha_h", self.policy.alpha_h.item())

    def _feedback_loss(self, samples: FeedbackSamples, with_scalars: bool = False) -> tuple[th.Tensor, dict[str, float]]:
        human_reward = self.policy.human_reward(samples.observations)
        predicted = human_reward.gather(1, samples.actions.long().view(-1, 1)).squeeze(1)
        target = 2.0 * samples.labels - 1.0  # positive feedback +1, negative -1
        loss = F.mse_loss(predicted, target)
        if not with_scalars:
            return loss, {}
        with th.no_grad():
            sign_accuracy = ((predicted > 0) == (target > 0)).float().mean().item()
        return loss, {"label_accuracy": sign_accuracy}

    def learn(
        self: SelfTamerDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "TamerDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfTamerDQN:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
