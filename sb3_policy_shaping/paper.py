"""
The numbers of the paper (section 3), in one place: the algorithms' defaults, the oracle and the protocol of
section 3.4 all read them from here.
"""

#: Boltzmann exploration (eq. 4): T(t) = T_min + (T_0 - T_min) exp(-t / decay)
TEMPERATURE_INITIAL = 100.0
TEMPERATURE_FINAL = 0.05
TEMPERATURE_DECAY = 25_000.0

#: The DQN's learning rate and target network update period
DQN_LEARNING_RATE = 1e-4
TARGET_UPDATE_INTERVAL = 2500

#: The simulated teacher: an action is optimal when its Q-value is within 2.5% of the best
ORACLE_TOLERANCE = 0.025

#: Feedback: given for the first 10,000 steps; the feedback network trains every 10 steps, then every 50
FEEDBACK_STOP = 10_000
FEEDBACK_TRAIN_FREQ = 10
FEEDBACK_TRAIN_FREQ_AFTER_STOP = 50

#: The protocol: 100,000 steps a run, three teacher correctness values (C = P)
STEPS = 100_000
CORRECTNESS = (1.0, 0.75, 0.6)

#: Random search: every range is sampled log-uniformly
SEARCH_RANGES: dict[str, tuple[float, float]] = {
    "feedback_learning_rate": (5e-5, 0.05),
    "feedback_l2": (1e-5, 0.01),
    "attenuation": (0.99997, 0.999997),
}

#: The two experiments: the best of 10 settings x 10 runs, and the mean over 100 settings x 1 run
BEST_SETTINGS = 10
BEST_RUNS = 10
AVERAGE_SETTINGS = 100
