"""
What the policies of every algorithm share: the default features extractors of ``CnnPolicy`` and
``MultiInputPolicy``, the fused Adam, the cheap switch of training mode and the check that an algorithm got a policy
with the mixins it needs. The policy mixins themselves live beside their algorithm mixins: ``BoltzmannPolicyMixin``
in ``common.boltzmann``, ``FeedbackNetPolicyMixin`` in ``common.feedback``, ``PolicyShapingPolicyMixin`` in
``common.policy_shaping``.
"""

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule

#: What acting takes: SB3's observations as tensors, or a NumPy batch (``predict``'s path to the NumPy twins)
ActingObs = PyTorchObs | np.ndarray

if TYPE_CHECKING:  # the type checker sees what the policy mixins are mixed into; at run time they are plain mixins
    from stable_baselines3.common.policies import BasePolicy
    from torch import nn

    class MixedIntoQValuePolicy(BasePolicy):
        """What the policy mixins are mixed into: a Q-value policy (SB3's ``DQNPolicy``, sb3-contrib's ``QRDQNPolicy``)."""

        activation_fn: type[nn.Module]

        def _build(self, lr_schedule: Schedule) -> None: ...
else:
    MixedIntoQValuePolicy = object


class NatureCnnDefault(MixedIntoQValuePolicy):
    """Policy mixin: ``NatureCNN`` as the default features extractor (SB3's ``CnnPolicy``), for image observations."""

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN, **kwargs: Any) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class CombinedExtractorDefault(MixedIntoQValuePolicy):
    """Policy mixin: ``CombinedExtractor`` as the default features extractor (SB3's ``MultiInputPolicy``), for
    ``Dict`` observations."""

    def __init__(
        self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor, **kwargs: Any
    ) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


def make_adam(params: Iterable[th.nn.Parameter], learning_rate: float, **kwargs: Any) -> th.optim.Adam:
    """
    Adam over ``params``, fused where torch can (much cheaper for small networks on a CPU).

    :param params: the parameters to optimise
    :param learning_rate: the learning rate
    :param kwargs: Adam's other keyword arguments (``weight_decay``, ``betas``, ...)
    """
    params = list(params)
    try:
        return th.optim.Adam(params, lr=learning_rate, fused=True, **kwargs)
    except (RuntimeError, TypeError, ValueError):
        return th.optim.Adam(params, lr=learning_rate, **kwargs)


def set_training_flags(module: th.nn.Module, mode: bool) -> None:
    """
    ``module.train(mode)``, without ``nn.Module.__setattr__``, which makes ``train()`` cost more than a small
    network's forward pass on a CPU (SB3 switches the mode at every ``predict`` and every ``train``). A module
    with its own ``train()`` gets it called.
    """
    # (A TorchScript module keeps its flag on the C++ side, through its own __setattr__)
    if type(module).train is not th.nn.Module.train or type(module).__setattr__ is not th.nn.Module.__setattr__:
        module.train(mode)
        return
    module.__dict__["training"] = mode
    for child in module._modules.values():
        if child is not None:
            set_training_flags(child, mode)


def check_policy_partners(algorithm: Any) -> None:
    """
    Raise a ``ValueError`` naming ``policy`` if the algorithm's policy class lacks a policy mixin that one of the
    algorithm's classes needs (its ``policy_partner``: e.g. ``PolicyShapingMixin`` needs a
    ``PolicyShapingPolicyMixin``). The most specific need is named first.

    :param algorithm: the algorithm, after ``BaseAlgorithm.__init__`` (which sets ``policy_class``)
    """
    policy_class = algorithm.policy_class
    for klass in type(algorithm).__mro__:
        partner = vars(klass).get("policy_partner")
        if partner is None or (isinstance(policy_class, type) and issubclass(policy_class, partner)):
            continue
        aliases = ", ".join(getattr(algorithm, "policy_aliases", {})) or "its own policies"
        name = getattr(policy_class, "__name__", repr(policy_class))
        raise ValueError(
            f"policy: {type(algorithm).__name__} needs a policy derived from {partner.__name__} ({aliases}, or a "
            f"subclass of them), got {name}"
        )


def policy_aliases_of(mlp_policy: type, cnn_policy: type, multi_input_policy: type) -> dict[str, type]:
    """An algorithm's ``policy_aliases``: the policies it knows by SB3's names."""
    return {"MlpPolicy": mlp_policy, "CnnPolicy": cnn_policy, "MultiInputPolicy": multi_input_policy}
