# Deep Policy Shaping on QR-DQN (PolicyShapingQRDQN): the paper's protocol on the sparse Reacher (section 3.4).
DiscreteSparseReacher-v0:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-4
  target_update_interval: 2500
  consistency: 0.75               # C = P
  attenuation: 0.99999
  feedback_stop: 10000
  callback:
    - sb3_policy_shaping.zoo.OracleFeedbackCallback:
        oracle: reacher_oracle
        correctness: 0.75
        seed: 0
        feedback_stop: 10000

# CartPole with an oracle of your own: a DQN saved by `rl_zoo3 train --algo dqn --env CartPole-v1`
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
  consistency: 1.0
  policy_kwargs: "dict(net_arch=[256, 256])"
