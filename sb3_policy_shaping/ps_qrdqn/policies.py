from sb3_policy_shaping.boltzmann_qrdqn.policies import BoltzmannQRDQNPolicy
from sb3_policy_shaping.common.policies import CombinedExtractorDefault, NatureCnnDefault
from sb3_policy_shaping.common.policy_shaping import PolicyShapingPolicyMixin


class PolicyShapingQRDQNPolicy(PolicyShapingPolicyMixin, BoltzmannQRDQNPolicy):
    """
    A ``BoltzmannQRDQNPolicy`` with a feedback ensemble that shapes its action distribution (eq. 5). Takes the
    parameters of ``QRDQNPolicy`` and those of ``PolicyShapingPolicyMixin``. Without feedback it is a Boltzmann
    QR-DQN policy.
    """


MlpPolicy = PolicyShapingQRDQNPolicy


class CnnPolicy(NatureCnnDefault, PolicyShapingQRDQNPolicy):
    """``PolicyShapingQRDQNPolicy`` for image observations (``NatureCNN`` features extractors by default)."""


class MultiInputPolicy(CombinedExtractorDefault, PolicyShapingQRDQNPolicy):
    """``PolicyShapingQRDQNPolicy`` for ``Dict`` observations (``CombinedExtractor`` features extractors by default)."""
