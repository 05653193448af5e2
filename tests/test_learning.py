"""
Learning claims, tested as statistical comparisons over several seeds (not one lucky run).
Marked ``slow``: a minute or two on 2 cores; CI runs them too.
"""

import numpy as np
import pytest
from scipy import stats

from sb3_policy_shaping.experiments import RunSpec, train_run

SEEDS = range(5)
STEPS = 4000


def cumulative_rewards(algorithm: str, correctness: float = 1.0) -> np.ndarray:
    return np.array([train_run(RunSpec(algorithm, seed, STEPS, correctness)).final_reward for seed in SEEDS])


@pytest.mark.slow
def test_dps_with_a_correct_teacher_collects_more_reward_than_boltzmann_dqn():
    dps = cumulative_rewards("dps", correctness=1.0)
    dqn = cumulative_rewards("dqn")
    # One-sided Mann-Whitney U over 5 + 5 seeds: p = 1/252 when every DPS run beats every DQN run
    test = stats.mannwhitneyu(dps, dqn, alternative="greater")
    assert test.pvalue < 0.01, (dps, dqn)
    assert dps.mean() > 3 * dqn.mean(), (dps, dqn)
