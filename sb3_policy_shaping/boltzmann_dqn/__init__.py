from sb3_policy_shaping.boltzmann_dqn.boltzmann_dqn import BoltzmannDQN
from sb3_policy_shaping.boltzmann_dqn.policies import BoltzmannDQNPolicy, CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["BoltzmannDQN", "BoltzmannDQNPolicy", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
