"""
Learning claims, tested as statistical comparisons over several seeds (not one lucky run).
Marked ``slow``: about a minute each on 2 cores; CI runs them too.
"""

import numpy as np
import pytest
from scipy import stats

from sb3_policy_shaping.experiments import RunSpec, train_run

SEEDS = range(5)
STEPS = 4000


def cumulative_rewards(algorithm: str, correctness: float = 1.0, steps: int = STEPS, **hyperparameters) -> np.ndarray:
    """The cumulative reward at the end of each seed's run (the teacher: the bundled oracle, right with probability P)."""
    specs = [
        RunSpec(algorithm, seed, steps, correctness, hyperparameters=tuple(sorted(hyperparameters.items()))) for seed in SEEDS
    ]
    return np.array([train_run(spec).final_reward for spec in specs])


def assert_collects_more(better: np.ndarray, baseline: np.ndarray, factor: float) -> None:
    # One-sided Mann-Whitney U over 5 + 5 seeds: p = 1/252 when every run of one beats every run of the other
    test = stats.mannwhitneyu(better, baseline, alternative="greater")
    assert test.pvalue < 0.01, (better, baseline)
    assert better.mean() > factor * baseline.mean(), (better, baseline)


@pytest.mark.slow
def test_dps_with_a_correct_teacher_collects_more_reward_than_boltzmann_dqn():
    assert_collects_more(cumulative_rewards("dps", correctness=1.0), cumulative_rewards("dqn"), factor=3)


@pytest.mark.slow
def test_dqn_tamer_with_a_correct_teacher_collects_more_reward_than_boltzmann_dqn():
    """
    DQN-TAMER's H only counts through a Boltzmann choice over ``alpha_q Q + alpha_h H``, with H in [-1, 1]: at the
    paper's initial temperature of 100 its logits differ by at most 0.02 and the agent acts at random for the whole
    short run. Both agents therefore start at temperature 1 (``temperature_initial=1.0``), the same for both so that
    the difference is the feedback's. The paper's attenuation 0.99999 is kept: alpha_h = 0.99999^t stays above 0.96
    over 4000 steps, H gets nearly all the weight. Measured over seeds 0-14: every DQN-TAMER run beat every DQN run.
    """
    tamer = cumulative_rewards("tamer", correctness=1.0, temperature_initial=1.0)
    dqn = cumulative_rewards("dqn", temperature_initial=1.0)
    assert_collects_more(tamer, dqn, factor=2)


@pytest.mark.slow
def test_dps_with_a_75_percent_correct_teacher_collects_more_reward_than_boltzmann_dqn():
    """
    P = 0.75 with the paper's C = P and the default hyper-parameters, over 8000 steps: a teacher wrong one time in
    four needs more labels than a correct one before its effect is clear. Measured: every DPS run (seeds 0-14) beat
    every DQN run (seeds 0-9); at 6000 steps some sets of 5 seeds got only p = 0.01 to 0.014.
    """
    dps = cumulative_rewards("dps", correctness=0.75, steps=8000, consistency=0.75)
    dqn = cumulative_rewards("dqn", steps=8000)
    assert_collects_more(dps, dqn, factor=2)
