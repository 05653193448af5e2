import numpy as np
import torch as th
from sb3_contrib.qrdqn.policies import QRDQNPolicy
from stable_baselines3.common.type_aliases import PyTorchObs

from sb3_policy_shaping.common.boltzmann import BoltzmannPolicyMixin
from sb3_policy_shaping.common.policies import CombinedExtractorDefault, NatureCnnDefault
from sb3_policy_shaping.numpy_twin import TwinnableNetwork


class BoltzmannQRDQNPolicy(BoltzmannPolicyMixin, QRDQNPolicy):
    """
    sb3-contrib's ``QRDQNPolicy`` acting by Boltzmann exploration over Q = the mean of the quantiles:
    ``predict(deterministic=False)`` samples from ``softmax(Q / T)``, ``deterministic=True`` takes the greedy action.
    Same parameters as ``QRDQNPolicy``.
    """

    def q_values(self, obs: PyTorchObs) -> th.Tensor:
        return self.quantile_net(obs).mean(dim=1)

    def _q_value_network(self) -> TwinnableNetwork:
        return self.quantile_net.features_extractor, self.observation_space, list(self.quantile_net.quantile_net)

    def _q_values_from_twin(self, outputs: np.ndarray) -> np.ndarray:
        return outputs.reshape(len(outputs), self.n_quantiles, -1).mean(axis=1)


MlpPolicy = BoltzmannQRDQNPolicy


class CnnPolicy(NatureCnnDefault, BoltzmannQRDQNPolicy):
    """``BoltzmannQRDQNPolicy`` for image observations (``NatureCNN`` features extractor by default)."""


class MultiInputPolicy(CombinedExtractorDefault, BoltzmannQRDQNPolicy):
    """``BoltzmannQRDQNPolicy`` for ``Dict`` observations (``CombinedExtractor`` features extractor by default)."""
