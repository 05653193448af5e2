# The baseline of DPS on QR-DQN (BoltzmannQRDQN: QR-DQN with Boltzmann exploration), no feedback.
DiscreteSparseReacher-v0:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-4
  target_update_interval: 2500
  temperature_initial: 100.0
  temperature_final: 0.05
  temperature_decay: 25000

CartPole-v1:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  learning_rate: !!float 2.3e-3
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  gamma: 0.99
  target_update_interval: 10
  train_freq: 256
  gradient_steps: 128
  temperature_initial: 1.0
  temperature_final: 0.05
  temperature_decay: 10000
  policy_kwargs: "dict(net_arch=[256, 256])"
