from sb3_policy_shaping.boltzmann_dqn.policies import BoltzmannDQNPolicy
from sb3_policy_shaping.common.policies import PolicyShapingPolicyMixin, image_and_dict_variants


class PolicyShapingDQNPolicy(PolicyShapingPolicyMixin, BoltzmannDQNPolicy):
    """
    A ``BoltzmannDQNPolicy`` with a feedback ensemble (``feedback_net``) that shapes its action distribution (eq. 5).
    Takes the parameters of ``DQNPolicy`` and those of ``PolicyShapingPolicyMixin`` (``n_feedback_heads``,
    ``feedback_net_arch``, ``feedback_head_arch``, ``feedback_learning_rate``, ``feedback_l2``), which
    ``PolicyShapingDQN`` fills in from its own arguments.
    """


MlpPolicy = PolicyShapingDQNPolicy

CnnPolicy, MultiInputPolicy = image_and_dict_variants(PolicyShapingDQNPolicy, __name__)
