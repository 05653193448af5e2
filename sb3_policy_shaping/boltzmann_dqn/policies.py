import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.dqn.policies import DQNPolicy

from sb3_policy_shaping.common.boltzmann import BoltzmannPolicyMixin
from sb3_policy_shaping.common.policies import CombinedExtractorDefault, NatureCnnDefault
from sb3_policy_shaping.numpy_twin import TwinnableNetwork


class BoltzmannDQNPolicy(BoltzmannPolicyMixin, DQNPolicy):
    """
    SB3's ``DQNPolicy`` acting by Boltzmann exploration over its Q-values: ``predict(deterministic=False)`` samples
    from ``softmax(Q / T)``, ``deterministic=True`` takes the greedy action. Same parameters as ``DQNPolicy``.
    """

    def q_values(self, obs: PyTorchObs) -> th.Tensor:
        return self.q_net(obs)

    def _q_value_network(self) -> TwinnableNetwork:
        return self.q_net.features_extractor, self.observation_space, list(self.q_net.q_net)


MlpPolicy = BoltzmannDQNPolicy


class CnnPolicy(NatureCnnDefault, BoltzmannDQNPolicy):
    """``BoltzmannDQNPolicy`` for image observations (``NatureCNN`` features extractor by default)."""


class MultiInputPolicy(CombinedExtractorDefault, BoltzmannDQNPolicy):
    """``BoltzmannDQNPolicy`` for ``Dict`` observations (``CombinedExtractor`` features extractor by default)."""
