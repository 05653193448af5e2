"""The feedback networks: a shared base with several sigmoid heads (a "TreeNet" ensemble, section 3.2)."""

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn

from sb3_policy_shaping.common.torch_layers import MultiHeadLinear, ObservationNormalizer
from sb3_policy_shaping.numpy_twin import NumpyTwin, TwinnableNetwork


class FeedbackEnsemble(BaseModel):
    """
    The feedback network of Deep Policy Shaping: P(a is optimal | s) for every discrete action, from ``n_heads``
    sigmoid heads on one shared base. The mean over the heads is what shapes the policy; their spread measures
    how uncertain the network is.

    :param observation_space: observation space
    :param action_space: ``Discrete`` action space
    :param features_extractor: the features extractor (of the same kind as the policy's, but its own instance)
    :param features_dim: number of features it outputs
    :param n_heads: number of heads of the ensemble (>= 1)
    :param net_arch: layer sizes of the shared base (after the features extractor)
    :param head_arch: hidden layer sizes of each head before its output layer (default none: linear heads)
    :param activation_fn: activation function
    :param normalize_images: whether to divide images by 255
    :param normalize_observations: whether to standardise flat observations (``Box`` spaces with a
        ``FlattenExtractor``) feature by feature, with statistics set by ``set_observation_statistics``
        (from the labelled observations); other observations are left as they are
    """

    action_space: spaces.Discrete
    features_extractor: BaseFeaturesExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        n_heads: int = 5,
        net_arch: list[int] | None = None,
        head_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        normalize_observations: bool = True,
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        if n_heads < 1:
            raise ValueError(f"n_heads (the ensemble size) must be >= 1, got {n_heads}")
        self.n_heads = n_heads
        self.net_arch = [64, 64] if net_arch is None else list(net_arch)
        self.head_arch = [] if head_arch is None else list(head_arch)
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.n_actions = int(action_space.n)
        self.normalize_observations = normalize_observations
        # Flat observations (features = the flattened observation) mix scales, e.g. angles and velocities
        # (not images: SB3 divides them by 255 before the network, and their pixels need no standardisation)
        flat = (
            isinstance(features_extractor, FlattenExtractor)
            and isinstance(observation_space, spaces.Box)
            and not is_image_space(observation_space, check_channels=False)
        )
        self.observation_normalizer = ObservationNormalizer(features_dim) if normalize_observations and flat else None
        self.base = nn.Sequential(*create_mlp(features_dim, -1, self.net_arch, activation_fn))
        base_dim = self.net_arch[-1] if self.net_arch else features_dim
        # The first layer of the heads reads the shared base: one wide linear layer serves all heads at once
        sizes = [*self.head_arch, self.n_actions]
        layers: list[nn.Module] = [nn.Linear(base_dim, n_heads * sizes[0]), nn.Unflatten(1, (n_heads, sizes[0]))]
        for in_size, out_size in zip(sizes[:-1], sizes[1:]):
            layers += [activation_fn(), MultiHeadLinear(n_heads, in_size, out_size)]
        self.heads = nn.Sequential(*layers)
        # Called through .forward(): the module-call machinery costs more than these small layers on a CPU
        normalizer = [] if self.observation_normalizer is None else [self.observation_normalizer]
        self._layers = [*normalizer, *self.base, *self.heads]
        #: ``forward`` computed with NumPy, for acting: ``numpy_twin(observations)`` gives the logits (float32), or
        #: ``None`` when the network has no twin (not a flat Box observation, or not on the CPU)
        self.numpy_twin = NumpyTwin(self._twin_network)

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: a batch of observations
        :return: the logits of every head, shape (batch, n_heads, n_actions)
        """
        x = self.extract_features(obs, self.features_extractor)
        for layer in self._layers:
            x = layer.forward(x)
        return x

    def set_observation_statistics(self, observations: np.ndarray) -> None:
        """
        Set the statistics of the observation standardisation (if any) from a batch of observations.

        :param observations: shape ``(n, *observation_shape)``, as the network receives them
        """
        if self.observation_normalizer is not None:
            self.observation_normalizer.set_statistics(observations)

    def _twin_network(self) -> TwinnableNetwork:
        return self.features_extractor, self.observation_space, self._layers

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                features_extractor=self.features_extractor,
                features_dim=self.features_dim,
                n_heads=self.n_heads,
                net_arch=self.net_arch,
                head_arch=self.head_arch,
                activation_fn=self.activation_fn,
                normalize_observations=self.normalize_observations,
            )
        )
        return data
