"""
NumPy twins of small flat-input networks, for acting on a CPU.

Choosing an action runs one tiny network on one observation per environment: on a CPU torch's overhead per
operation costs more than the arithmetic, and a few NumPy matrix products cost far less.
A twin reads the parameters through NumPy views of the (CPU) tensors, so it sees every in-place update
(optimizer steps, ``load_state_dict``); ``NumpyTwin`` rebuilds it when a tensor has moved (``.to()``, a cast) or
been replaced (``load_state_dict(assign=True)``). Replacing a whole layer of the network is not seen: build a new
twin then.
"""

from collections.abc import Callable, Sequence

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from torch import nn

NumpyLayer = Callable[[np.ndarray], np.ndarray]


def clip(values: np.ndarray, low: float | np.ndarray, high: float | np.ndarray) -> np.ndarray:
    """
    ``np.clip(values, low, high)`` (NaN stays NaN) for ``low <= high``, as two ufuncs: ``np.clip``'s Python wrapper
    costs more than the clipping itself on the few values of one step.
    """
    return np.minimum(np.maximum(values, low), high)


#: A network with a possible twin: its features extractor, its observation space and the layers after the extractor
TwinnableNetwork = tuple[BaseFeaturesExtractor, spaces.Space, Sequence[nn.Module]]

_ACTIVATIONS: dict[type[nn.Module], NumpyLayer] = {
    nn.ReLU: lambda x: np.maximum(x, 0.0),
    nn.Tanh: np.tanh,
}


def layer_twin(layer: nn.Module) -> NumpyLayer | None:
    """
    The NumPy twin of one layer: ``Linear``, ``Flatten``, ``Unflatten``, ReLU, Tanh, or any layer with a
    ``numpy_twin()`` method (``None`` for other layers).
    """
    own_twin = getattr(layer, "numpy_twin", None)
    if callable(own_twin):
        return own_twin()
    if isinstance(layer, nn.Linear):
        weight_t = layer.weight.detach().numpy().T
        if layer.bias is None:
            return lambda x: x @ weight_t
        bias = layer.bias.detach().numpy()
        return lambda x: x @ weight_t + bias
    if isinstance(layer, nn.Unflatten):
        sizes = tuple(layer.unflattened_size)
        return lambda x: x.reshape(len(x), *sizes)
    if isinstance(layer, nn.Flatten):
        return lambda x: x.reshape(len(x), -1)
    return _ACTIVATIONS.get(type(layer))


def _tensor_slots(layers: Sequence[nn.Module]) -> list[tuple[dict, str]]:
    """Where each tensor of the layers lives: (the layer's ``_parameters`` or ``_buffers``, its name)."""
    return [
        (tensors, name)
        for layer in layers
        for module in layer.modules()
        for tensors in (module._parameters, module._buffers)
        for name, tensor in tensors.items()
        if tensor is not None
    ]


class NumpyTwin:
    """
    The NumPy twin of a network, built on first use and rebuilt when one of its tensors has moved.

    A network has a twin when its input is a flat ``Box`` observation read by a ``FlattenExtractor``, every
    layer has a ``layer_twin`` and every tensor lives on the CPU. Calling the twin of a network that has none
    returns ``None`` (the caller then uses the torch network).

    :param network: returns the network: (features extractor, observation space, layers after the extractor), or
        ``None`` for a network without a twin
    """

    def __init__(self, network: Callable[[], TwinnableNetwork | None]) -> None:
        self.network = network
        self._forward: Callable[[np.ndarray], np.ndarray] | None = None
        self._slots: list[tuple[dict, str]] = []
        self._tensors: list[th.Tensor] = []
        self._pointers: list[int] | None = None

    def _stale(self) -> bool:
        if self._pointers is None:
            return True
        for (tensors, name), tensor, pointer in zip(self._slots, self._tensors, self._pointers):
            if tensors.get(name) is not tensor or tensor.data_ptr() != pointer:
                return True
        return False

    def _build(self) -> None:
        network = self.network()
        if network is None:
            self._slots, self._tensors, self._pointers, self._forward = [], [], [], None
            return
        features_extractor, observation_space, layers = network
        layers = list(layers)
        self._slots = _tensor_slots(layers)
        self._tensors = [tensors[name] for tensors, name in self._slots]
        self._pointers = [tensor.data_ptr() for tensor in self._tensors]
        twins = [layer_twin(layer) for layer in layers]
        eligible = (
            isinstance(features_extractor, FlattenExtractor)
            and isinstance(observation_space, spaces.Box)
            and all(twin is not None for twin in twins)
            and all(tensor.device.type == "cpu" for tensor in self._tensors)
        )
        self._forward = _chain([twin for twin in twins if twin is not None]) if eligible else None

    @property
    def available(self) -> bool:
        """Whether the network has a twin now."""
        if self._stale():
            self._build()
        return self._forward is not None

    def __call__(self, observations: np.ndarray | th.Tensor | dict[str, th.Tensor]) -> np.ndarray | None:
        """
        The network's output for a batch of observations (float32), or ``None`` if it has no twin (or the
        observations are not a NumPy array or a CPU tensor: a ``Dict`` observation, a GPU tensor).

        :param observations: shape (batch, *observation_shape)
        """
        if isinstance(observations, th.Tensor):
            if observations.device.type != "cpu":
                return None
            observations = observations.numpy()
        elif not isinstance(observations, np.ndarray):
            return None
        if self._stale():
            self._build()
        return None if self._forward is None else self._forward(observations)

    # The views of the tensors are not copied or pickled: a copy builds its own twin on first use
    def __getstate__(self) -> dict:
        return {"network": self.network}

    def __setstate__(self, state: dict) -> None:
        NumpyTwin.__init__(self, state["network"])


def _chain(twins: list[NumpyLayer]) -> Callable[[np.ndarray], np.ndarray]:
    def forward(observations: np.ndarray) -> np.ndarray:
        x = np.asarray(observations, dtype=np.float32).reshape(len(observations), -1)
        for twin in twins:
            x = twin(x)
        return x

    return forward


class BufferValues:
    """
    The values of a module's 0-d buffers (a temperature, a counter of updates), read and written through NumPy views
    of them where they live on the CPU. Acting reads several at every step, and the algorithm sets some of them at
    every step: there ``Tensor.item()``, ``fill_`` and ``nn.Module``'s attribute lookup of a buffer cost more than
    the arithmetic they serve. A buffer replaced (``load_state_dict(assign=True)``, a cast) or moved is seen at the
    next access; a buffer that is not on the CPU is read with ``item()`` and written with ``fill_``.

    :param module: the module whose buffers they are
    """

    def __init__(self, module: nn.Module) -> None:
        self._buffers = module._buffers
        self._views: dict[str, tuple[th.Tensor, int, np.ndarray | None]] = {}

    def _bound(self, name: str) -> tuple[th.Tensor, int, np.ndarray | None]:
        tensor = self._buffers[name]
        assert tensor is not None, f"{name}: not a buffer of the module"
        bound = self._views.get(name)
        if bound is None or bound[0] is not tensor or bound[1] != tensor.data_ptr():
            view = tensor.detach().numpy() if tensor.device.type == "cpu" and tensor.dim() == 0 else None
            bound = self._views[name] = (tensor, tensor.data_ptr(), view)
        return bound

    def get(self, name: str) -> float:
        """The value of buffer ``name``."""
        tensor, _, view = self._bound(name)
        return float(view) if view is not None else tensor.item()

    def set(self, name: str, value: float) -> None:
        """Set buffer ``name`` to ``value`` (rounded to its dtype, as ``fill_`` does)."""
        tensor, _, view = self._bound(name)
        if view is not None:
            view[()] = value
        else:
            tensor.fill_(value)

    # The views are not copied or pickled: a copy binds its own on first use
    def __getstate__(self) -> dict:
        return {"_buffers": self._buffers}

    def __setstate__(self, state: dict) -> None:
        self._buffers, self._views = state["_buffers"], {}
