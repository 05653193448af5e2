import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.dqn.policies import DQNPolicy
from torch import nn

from sb3_policy_shaping.common.policies import BoltzmannPolicyMixin, image_and_dict_variants


class BoltzmannDQNPolicy(BoltzmannPolicyMixin, DQNPolicy):
    """
    SB3's ``DQNPolicy`` acting by Boltzmann exploration over its Q-values: ``predict(deterministic=False)`` samples
    from ``softmax(Q / T)``, ``deterministic=True`` takes the greedy action. Same parameters as ``DQNPolicy``.
    """

    def q_values(self, obs: PyTorchObs) -> th.Tensor:
        return self.q_net(obs)

    def _q_value_layers(self) -> tuple[BaseFeaturesExtractor, list[nn.Module]]:
        return self.q_net.features_extractor, list(self.q_net.q_net)


MlpPolicy = BoltzmannDQNPolicy

CnnPolicy, MultiInputPolicy = image_and_dict_variants(BoltzmannDQNPolicy, __name__)
