import numpy as np
import torch as th
from sb3_contrib.qrdqn.policies import QRDQNPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn

from sb3_policy_shaping.common.policies import BoltzmannPolicyMixin, PolicyShapingPolicyMixin, image_and_dict_variants


class PolicyShapingQRDQNPolicy(PolicyShapingPolicyMixin, BoltzmannPolicyMixin, QRDQNPolicy):
    """
    sb3-contrib's ``QRDQNPolicy`` acting by Boltzmann exploration over Q = the mean of the quantiles, shaped by a
    feedback ensemble (eq. 5). Takes the parameters of ``QRDQNPolicy`` and those of ``PolicyShapingPolicyMixin``.
    Without feedback it is a Boltzmann QR-DQN policy.
    """

    def q_values(self, obs: PyTorchObs) -> th.Tensor:
        return self.quantile_net(obs).mean(dim=1)

    def _q_value_layers(self) -> tuple[BaseFeaturesExtractor, list[nn.Module]]:
        return self.quantile_net.features_extractor, list(self.quantile_net.quantile_net)

    def _q_values_from_twin(self, outputs: np.ndarray) -> np.ndarray:
        return outputs.reshape(len(outputs), self.n_quantiles, -1).mean(axis=1)


MlpPolicy = PolicyShapingQRDQNPolicy

CnnPolicy, MultiInputPolicy = image_and_dict_variants(PolicyShapingQRDQNPolicy, __name__)
