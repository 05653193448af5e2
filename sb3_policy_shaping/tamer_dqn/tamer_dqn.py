from typing import ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from torch.nn import functional as F

from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQN
from sb3_policy_shaping.common.feedback import FeedbackMixin
from sb3_policy_shaping.common.feedback_buffer import FeedbackSamples
from sb3_policy_shaping.common.feedback_settings import takes_settings
from sb3_policy_shaping.common.policies import policy_aliases_of
from sb3_policy_shaping.common.shaping import attenuation_weight, human_reward_target
from sb3_policy_shaping.tamer_dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, TamerDQNPolicy


@takes_settings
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
    :param kwargs: the parameters of ``BoltzmannDQN`` (``learning_rate``, ``temperature_initial``, ``double_q``,
        ``tensorboard_log``, ``seed``, ...)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = policy_aliases_of(MlpPolicy, CnnPolicy, MultiInputPolicy)
    policy: TamerDQNPolicy
    policy_partner: type = TamerDQNPolicy

    @property
    def alpha_h(self) -> float:
        """The weight of the human reward at the current time step, ``attenuation ** t``."""
        return attenuation_weight(self.num_timesteps, self.attenuation)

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
        loss = F.mse_loss(predicted, target)
        if not with_scalars:
            return loss, {}
        with th.no_grad():
            sign_accuracy = ((predicted > 0) == (target > 0)).float().mean().item()
        return loss, {"label_accuracy": sign_accuracy}
