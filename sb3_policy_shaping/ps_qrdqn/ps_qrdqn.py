from typing import ClassVar

from stable_baselines3.common.policies import BasePolicy

from sb3_policy_shaping.boltzmann_qrdqn import BoltzmannQRDQN
from sb3_policy_shaping.common.feedback import PolicyShapingMixin
from sb3_policy_shaping.common.feedback_settings import takes_settings
from sb3_policy_shaping.common.policies import policy_aliases_of
from sb3_policy_shaping.ps_qrdqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, PolicyShapingQRDQNPolicy


@takes_settings
class PolicyShapingQRDQN(PolicyShapingMixin, BoltzmannQRDQN):
    """
    Deep Policy Shaping on sb3-contrib's QR-DQN: the paper's claim that DPS shapes any off-policy algorithm with
    an action distribution. A ``BoltzmannQRDQN`` (Boltzmann exploration over Q, the mean of the quantiles) whose
    action distribution is shaped by the feedback ensemble as in ``PolicyShapingDQN`` (eq. 5), with the same
    teacher, callbacks, schedule, save/load and TensorBoard scalars. QR-DQN's own targets are kept (no Double-Q).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param teacher: the source of feedback (see ``PolicyShapingDQN``)
    :param kwargs: the parameters of ``BoltzmannQRDQN`` (``temperature_initial``, ``learning_rate``,
        ``target_update_interval``, ``buffer_size``, ``seed``, ...)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = policy_aliases_of(MlpPolicy, CnnPolicy, MultiInputPolicy)
    policy: PolicyShapingQRDQNPolicy
