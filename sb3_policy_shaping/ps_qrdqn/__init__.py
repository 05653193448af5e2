from sb3_policy_shaping.ps_qrdqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, PolicyShapingQRDQNPolicy
from sb3_policy_shaping.ps_qrdqn.ps_qrdqn import PolicyShapingQRDQN

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "PolicyShapingQRDQN", "PolicyShapingQRDQNPolicy"]
