from sb3_policy_shaping.tamer_dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, TamerDQNPolicy
from sb3_policy_shaping.tamer_dqn.tamer_dqn import TamerDQN

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "TamerDQN", "TamerDQNPolicy"]
