"""Torch layers of the feedback networks; each has a NumPy twin (``numpy_twin()``, see ``sb3_policy_shaping.numpy_twin``)."""

import numpy as np
import torch as th
from torch import nn

from sb3_policy_shaping.numpy_twin import NumpyLayer, clip


class MultiHeadLinear(nn.Module):
    """
    ``n_heads`` independent linear layers applied at once.

    Input of shape (batch, in_features) is shared by all heads; input of shape (batch, n_heads, in_features) gives
    each head its own. Output: (batch, n_heads, out_features).

    :param n_heads: number of heads
    :param in_features: size of each input sample
    :param out_features: size of each output sample
    """

    def __init__(self, n_heads: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n_heads, self.in_features, self.out_features = n_heads, in_features, out_features
        self.weight = nn.Parameter(th.empty(n_heads, in_features, out_features))
        self.bias = nn.Parameter(th.empty(n_heads, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # The same initialisation as nn.Linear, for each head independently
        bound = 1.0 / np.sqrt(self.in_features) if self.in_features > 0 else 0.0
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: th.Tensor) -> th.Tensor:
        if x.dim() == 2:
            x = x.unsqueeze(1).expand(-1, self.n_heads, -1)
        # (heads, batch, in) @ (heads, in, out) -> (batch, heads, out)
        return th.baddbmm(self.bias.unsqueeze(1), x.transpose(0, 1), self.weight).transpose(0, 1)

    def numpy_twin(self) -> NumpyLayer:
        weight, bias = self.weight.detach().numpy(), self.bias.detach().numpy()

        def forward(x: np.ndarray) -> np.ndarray:
            if x.ndim == 2:
                x = np.broadcast_to(x[:, None, :], (len(x), self.n_heads, x.shape[1]))
            return np.matmul(x.transpose(1, 0, 2), weight).transpose(1, 0, 2) + bias

        return forward

    def extra_repr(self) -> str:
        return f"n_heads={self.n_heads}, in_features={self.in_features}, out_features={self.out_features}"


class ObservationNormalizer(nn.Module):
    """
    Standardises flat observations feature by feature, ``clip((x - mean) / std, -clip, clip)``, with statistics
    that are set from data (``set_statistics``), not trained. They are buffers: saved with the module.

    :param n_features: number of features of an observation
    :param clip: bound of the standardised values (as VecNormalize's ``clip_obs``)
    :param epsilon: added to the variance (as VecNormalize's)
    """

    mean: th.Tensor
    std: th.Tensor

    def __init__(self, n_features: int, clip: float = 10.0, epsilon: float = 1e-8) -> None:
        super().__init__()
        self.clip, self.epsilon = clip, epsilon
        self.register_buffer("mean", th.zeros(n_features))
        self.register_buffer("std", th.ones(n_features))

    def set_statistics(self, observations: np.ndarray) -> None:
        """
        Take the mean and standard deviation of ``observations`` (shape (n, n_features)); in place, so that NumPy
        twins see them.
        """
        observations = np.asarray(observations, dtype=np.float64).reshape(len(observations), -1)
        if len(observations) == 0:
            return
        self.set_moments(observations.mean(axis=0), observations.var(axis=0))

    def set_moments(self, mean: np.ndarray, variance: np.ndarray) -> None:
        """
        Set the statistics from the observations' mean and variance (shape (n_features,)), in place.

        :param mean: the mean of each feature
        :param variance: the variance of each feature (>= 0)
        """
        self.mean.copy_(th.as_tensor(mean))
        self.std.copy_(th.as_tensor(np.sqrt(variance + self.epsilon)))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return ((x - self.mean) / self.std).clamp(-self.clip, self.clip)

    def numpy_twin(self) -> NumpyLayer:
        mean, std, bound = self.mean.numpy(), self.std.numpy(), self.clip
        return lambda x: clip((x - mean) / std, -bound, bound)

    def extra_repr(self) -> str:
        return f"n_features={len(self.mean)}, clip={self.clip}"
