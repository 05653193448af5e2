import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.dqn.policies import DQNPolicy
from torch import nn

from sb3_policy_shaping.common.policies import BoltzmannPolicyMixin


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


class CnnPolicy(BoltzmannDQNPolicy):
    """``BoltzmannDQNPolicy`` for image observations (``NatureCNN`` features extractor)."""

    def __init__(self, *args, features_extractor_class=NatureCNN, **kwargs) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class MultiInputPolicy(BoltzmannDQNPolicy):
    """``BoltzmannDQNPolicy`` for ``Dict`` observations (``CombinedExtractor`` features extractor)."""

    def __init__(self, *args, features_extractor_class=CombinedExtractor, **kwargs) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)
