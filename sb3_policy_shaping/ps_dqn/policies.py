from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN

from sb3_policy_shaping.boltzmann_dqn.policies import BoltzmannDQNPolicy
from sb3_policy_shaping.common.policies import PolicyShapingPolicyMixin


class PolicyShapingDQNPolicy(PolicyShapingPolicyMixin, BoltzmannDQNPolicy):
    """
    A ``BoltzmannDQNPolicy`` with a feedback ensemble (``feedback_net``) that shapes its action distribution (eq. 5).
    Takes the parameters of ``DQNPolicy`` and those of ``PolicyShapingPolicyMixin`` (``n_feedback_heads``,
    ``feedback_net_arch``, ``feedback_head_arch``, ``feedback_learning_rate``, ``feedback_l2``), which
    ``PolicyShapingDQN`` fills in from its own arguments.
    """


MlpPolicy = PolicyShapingDQNPolicy


class CnnPolicy(PolicyShapingDQNPolicy):
    """``PolicyShapingDQNPolicy`` for image observations: the Q-network and the ensemble each get a ``NatureCNN``."""

    def __init__(self, *args, features_extractor_class=NatureCNN, **kwargs) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class MultiInputPolicy(PolicyShapingDQNPolicy):
    """``PolicyShapingDQNPolicy`` for ``Dict`` observations (``CombinedExtractor`` features extractors)."""

    def __init__(self, *args, features_extractor_class=CombinedExtractor, **kwargs) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)
