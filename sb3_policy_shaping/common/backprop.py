"""
The gradient of a small chain of layers written out by hand, for the feedback networks' training on a CPU.

A gradient step of the feedback ensemble on 256 labels (loss, gradients and Adam's step) took 0.82 ms with autograd
on this project's 2-core CPU and 0.51 ms with ``ChainBackprop``: for these small networks autograd's bookkeeping
(recording the graph, then replaying it op by op) is a large part of the cost. ``ChainBackprop`` computes the same
forward pass and the same gradients with plain tensor operations under ``no_grad`` (a Linear's ``x W^T + b`` and
``g^T x``, ``g.sum(0)``, ``g W``; ReLU's and Tanh's derivatives with the kernels autograd runs, from their
outputs), and leaves them in the parameters' ``.grad``: the optimizer's step is the optimizer's own.
"""

from collections.abc import Sequence

import torch as th
from torch import nn

#: Layers without parameters that may come before the first Linear (the input's transforms: no gradient needed)
_INPUT_LAYERS = (nn.Flatten,)


class ChainBackprop:
    """
    The forward and backward passes of ``layers`` (applied in order) without autograd, for chains of ``nn.Linear``,
    ``nn.ReLU``, ``nn.Tanh`` and ``nn.Unflatten`` layers, after any parameter-free input layers (``nn.Flatten``, or
    a layer named in ``input_layers``, applied forward only). ``supports(layers)`` says whether a chain qualifies.

    The layers are read at every call (an optimizer's in-place steps, ``load_state_dict`` and ``.to()`` are seen).

    :param layers: the chain
    :param input_layers: more layer classes allowed before the first Linear
    """

    def __init__(self, layers: Sequence[nn.Module], input_layers: tuple[type[nn.Module], ...] = ()) -> None:
        if not self.supports(layers, input_layers):
            raise ValueError(f"layers: ChainBackprop takes Linear, ReLU, Tanh and Unflatten layers, got {list(layers)}")
        first_linear = next(i for i, layer in enumerate(layers) if isinstance(layer, nn.Linear))
        self.input_layers = list(layers[:first_linear])
        self.layers = list(layers[first_linear:])
        self._saved: list[th.Tensor] = []

    @staticmethod
    def supports(layers: Sequence[nn.Module], input_layers: tuple[type[nn.Module], ...] = ()) -> bool:
        """Whether ``ChainBackprop`` computes the gradients of ``layers`` (see the class)."""
        linear = [i for i, layer in enumerate(layers) if isinstance(layer, nn.Linear)]
        if not linear:
            return False
        before = layers[: linear[0]]
        if not all(isinstance(layer, (*_INPUT_LAYERS, *input_layers)) for layer in before):
            return False
        if any(len(list(layer.parameters())) for layer in before):
            return False
        allowed = (nn.Linear, nn.ReLU, nn.Tanh, nn.Unflatten)
        # (exact types: a subclass may compute something else)
        return all(type(layer) in allowed for layer in layers[linear[0] :])

    @th.no_grad()
    def forward(self, x: th.Tensor) -> th.Tensor:
        """
        The chain's output for ``x``, keeping what ``backward`` needs.

        :param x: the input, shape (batch, in_features)
        """
        for layer in self.input_layers:
            x = layer.forward(x)
        saved = self._saved = []
        for layer in self.layers:
            if isinstance(layer, nn.Linear):
                saved.append(x)
                x = th.addmm(layer.bias, x, layer.weight.t()) if layer.bias is not None else x @ layer.weight.t()
            elif isinstance(layer, nn.ReLU):
                x = th.relu(x)
                saved.append(x)
            elif isinstance(layer, nn.Tanh):
                x = th.tanh(x)
                saved.append(x)
            else:  # nn.Unflatten
                saved.append(x)
                x = layer.forward(x)
        return x

    @th.no_grad()
    def backward(self, grad_output: th.Tensor) -> None:
        """
        Put the gradients of ``sum(grad_output * output)`` with respect to the parameters in their ``.grad`` (of
        the last ``forward``): every parameter's ``.grad`` is replaced, so there is nothing to zero before.

        :param grad_output: the derivative of the loss with respect to the output of the last ``forward``
        """
        grad = grad_output
        # (self.layers starts with the first Linear: no gradient is needed before it)
        for index in range(len(self.layers) - 1, -1, -1):
            layer, saved = self.layers[index], self._saved[index]
            if isinstance(layer, nn.Linear):
                layer.weight.grad = grad.t() @ saved
                if layer.bias is not None:
                    layer.bias.grad = grad.sum(dim=0)
                if index > 0:
                    grad = grad @ layer.weight
            # (the kernels autograd itself runs for these layers: the gradient where the output is > 0, else 0;
            # grad * (1 - output^2). A th.where on the mask costs 15 times more on a CPU)
            elif isinstance(layer, nn.ReLU):
                grad = th.ops.aten.threshold_backward(grad, saved, 0)
            elif isinstance(layer, nn.Tanh):
                grad = th.ops.aten.tanh_backward(grad, saved)
            else:  # nn.Unflatten: back to the input's shape
                grad = grad.reshape(saved.shape)
        self._saved = []
