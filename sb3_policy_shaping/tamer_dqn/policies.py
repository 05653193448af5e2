import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule

from sb3_policy_shaping.boltzmann_dqn.policies import BoltzmannDQNPolicy
from sb3_policy_shaping.common.feedback import FeedbackNetPolicyMixin
from sb3_policy_shaping.common.feedback_ensemble import FeedbackEnsemble
from sb3_policy_shaping.common.policies import ActingObs, CombinedExtractorDefault, NatureCnnDefault
from sb3_policy_shaping.common.shaping import boltzmann_logits_np


class TamerDQNPolicy(FeedbackNetPolicyMixin, BoltzmannDQNPolicy):
    """
    A ``BoltzmannDQNPolicy`` with a human-reward network H(s, .) (``feedback_net``, one output per action) that
    acts by Boltzmann exploration over ``alpha_q(t) Q(s, .) + alpha_h(t) H(s, .)``, alpha_q = 1 - alpha_h
    (DQN-TAMER, Arakawa et al. 2018). Until H has been trained there is no human reward to weigh in, and the
    policy is the Boltzmann policy over Q. ``alpha_h`` is a buffer set by the algorithm from its schedule.
    Takes the parameters of ``DQNPolicy`` and those of ``FeedbackNetPolicyMixin``.
    """

    alpha_h: th.Tensor

    def make_feedback_net(self) -> FeedbackEnsemble:
        # One "head": H(s, a) for every action
        return self._make_feedback_ensemble(n_heads=1, head_arch=[])

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.register_buffer("alpha_h", th.tensor(1.0, device=self.device))

    def human_reward(self, obs: PyTorchObs) -> th.Tensor:
        """H(s, .), the learned human reward of every action, shape (batch, n_actions)."""
        return self.feedback_net(obs)[:, 0, :]

    def action_logits(self, obs: ActingObs) -> np.ndarray:
        q_values = self.q_values_numpy(obs)
        if not self.has_feedback:
            return boltzmann_logits_np(q_values, self.buffer_values.get("temperature"))
        alpha_h = self.buffer_values.get("alpha_h")
        human_reward = self.feedback_outputs_numpy(obs)[:, 0, :]
        return boltzmann_logits_np((1.0 - alpha_h) * q_values + alpha_h * human_reward, self.buffer_values.get("temperature"))


MlpPolicy = TamerDQNPolicy


class CnnPolicy(NatureCnnDefault, TamerDQNPolicy):
    """``TamerDQNPolicy`` for image observations (``NatureCNN`` features extractors by default)."""


class MultiInputPolicy(CombinedExtractorDefault, TamerDQNPolicy):
    """``TamerDQNPolicy`` for ``Dict`` observations (``CombinedExtractor`` features extractors by default)."""
