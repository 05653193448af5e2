from sb3_policy_shaping.boltzmann_dqn.policies import BoltzmannDQNPolicy
from sb3_policy_shaping.common.policies import CombinedExtractorDefault, NatureCnnDefault
from sb3_policy_shaping.common.policy_shaping import PolicyShapingPolicyMixin


class PolicyShapingDQNPolicy(PolicyShapingPolicyMixin, BoltzmannDQNPolicy):
    """
    A ``BoltzmannDQNPolicy`` with a feedback ensemble (``feedback_net``) that shapes its action distribution (eq. 5).
    Takes the parameters of ``DQNPolicy`` and those of ``PolicyShapingPolicyMixin`` (``n_feedback_heads``,
    ``feedback_head_arch``, ``feedback_net_arch``, ``feedback_learning_rate``, ``feedback_l2``, ...), which
    ``PolicyShapingDQN`` fills in from its own arguments.
    """


MlpPolicy = PolicyShapingDQNPolicy


class CnnPolicy(NatureCnnDefault, PolicyShapingDQNPolicy):
    """``PolicyShapingDQNPolicy`` for image observations (``NatureCNN`` features extractors by default)."""


class MultiInputPolicy(CombinedExtractorDefault, PolicyShapingDQNPolicy):
    """``PolicyShapingDQNPolicy`` for ``Dict`` observations (``CombinedExtractor`` features extractors by default)."""
