from sb3_policy_shaping.ps_dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, PolicyShapingDQNPolicy
from sb3_policy_shaping.ps_dqn.ps_dqn import PolicyShapingDQN

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "PolicyShapingDQN", "PolicyShapingDQNPolicy"]
