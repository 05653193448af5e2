from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule

from sb3_policy_shaping.boltzmann_dqn.policies import BoltzmannDQNPolicy
from sb3_policy_shaping.common.feedback_ensemble import FeedbackEnsemble
from sb3_policy_shaping.common.policies import FeedbackNetPolicyMixin, image_and_dict_variants
from sb3_policy_shaping.common.shaping import boltzmann_logits_np


class TamerDQNPolicy(FeedbackNetPolicyMixin, BoltzmannDQNPolicy):
    """
    A ``BoltzmannDQNPolicy`` with a human-reward network H(s, .) (``feedback_net``, one output per action) that
    acts by Boltzmann exploration over ``alpha_q(t) Q(s, .) + alpha_h(t) H(s, .)``, alpha_q = 1 - alpha_h
    (DQN-TAMER, Arakawa et al. 2018). Until H has been trained there is no human reward to weigh in, and the
    policy is the Boltzmann policy over Q. ``alpha_h`` is a buffer set by the algorithm from its schedule.

    :param feedback_net_arch: hidden layer sizes of H
    :param feedback_learning_rate: learning rate of H
    :param feedback_l2: L2 regularisation of H's weights
    :param feedback_normalize_observations: whether H standardises flat observations with the statistics of the
        labelled ones
    """

    alpha_h: th.Tensor
    feedback_net: FeedbackEnsemble

    def __init__(self, *args: Any, feedback_net_arch: list[int] | None = None, **kwargs: Any) -> None:
        self.feedback_net_arch = [64, 64] if feedback_net_arch is None else list(feedback_net_arch)
        super().__init__(*args, **kwargs)

    def make_feedback_net(self) -> FeedbackEnsemble:
        features_extractor = self.make_features_extractor()
        # One "head": H(s, a) for every action
        return FeedbackEnsemble(
            self.observation_space,
            self.action_space,
            features_extractor=features_extractor,
            features_dim=features_extractor.features_dim,
            n_heads=1,
            net_arch=self.feedback_net_arch,
            head_arch=[],
            activation_fn=self.activation_fn,
            normalize_images=self.normalize_images,
            normalize_observations=self.feedback_normalize_observations,
        ).to(self.device)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.register_buffer("alpha_h", th.tensor(1.0, device=self.device))

    def human_reward(self, obs: PyTorchObs) -> th.Tensor:
        """H(s, .), the learned human reward of every action, shape (batch, n_actions)."""
        return self.feedback_net(obs)[:, 0, :]

    def action_logits(self, obs: PyTorchObs) -> np.ndarray:
        q_values = self.q_values_numpy(obs)
        if not self.has_feedback:
            return boltzmann_logits_np(q_values, self.temperature.item())
        alpha_h = self.alpha_h.item()
        human_reward = self.feedback_outputs_numpy(obs)[:, 0, :]
        return boltzmann_logits_np((1.0 - alpha_h) * q_values + alpha_h * human_reward, self.temperature.item())

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(feedback_net_arch=self.feedback_net_arch)
        return data


MlpPolicy = TamerDQNPolicy

CnnPolicy, MultiInputPolicy = image_and_dict_variants(TamerDQNPolicy, __name__)
