from sb3_policy_shaping.boltzmann_qrdqn.boltzmann_qrdqn import BoltzmannQRDQN
from sb3_policy_shaping.boltzmann_qrdqn.policies import BoltzmannQRDQNPolicy, CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["BoltzmannQRDQN", "BoltzmannQRDQNPolicy", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
