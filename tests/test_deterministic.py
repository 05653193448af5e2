"""Same seed, same run: actions, feedback and parameters (sb3-contrib's test_deterministic.py)."""

import numpy as np
import pytest
import torch as th

from sb3_policy_shaping import SPARSE_REACHER_ID, BoltzmannDQN, PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN
from sb3_policy_shaping.common.feedback import FeedbackMixin
from sb3_policy_shaping.teachers import NoisyTeacher


def run(algo, seed: int, teacher_seed: int = 0, **kwargs):
    if algo is PolicyShapingQRDQN:
        kwargs["policy_kwargs"] = dict(n_quantiles=10)
    if issubclass(algo, FeedbackMixin):
        from sb3_policy_shaping.teachers import load_reacher_oracle

        kwargs["teacher"] = NoisyTeacher(load_reacher_oracle(), correctness=0.75, seed=teacher_seed)
    model = algo("MlpPolicy", SPARSE_REACHER_ID, learning_starts=50, buffer_size=2000, seed=seed, **kwargs)
    model.learn(400)
    observations = np.random.default_rng(0).normal(size=(10, 10)).astype(np.float32)
    np.random.seed(123)
    actions = model.predict(observations)[0]
    parameters = th.cat([p.detach().flatten() for p in model.policy.parameters()])
    return model, actions, parameters


@pytest.mark.parametrize("algo", [BoltzmannDQN, PolicyShapingDQN, TamerDQN, PolicyShapingQRDQN])
def test_same_seed_same_run(algo):
    first, first_actions, first_parameters = run(algo, seed=3)
    second, second_actions, second_parameters = run(algo, seed=3)
    assert (first_actions == second_actions).all()
    assert th.equal(first_parameters, second_parameters)
    assert (first.replay_buffer.actions[:400] == second.replay_buffer.actions[:400]).all()
    if issubclass(algo, FeedbackMixin):
        assert (first.feedback_buffer.labels[:400] == second.feedback_buffer.labels[:400]).all()
    _, _, other_parameters = run(algo, seed=4)
    assert not th.equal(first_parameters, other_parameters)


def test_teacher_seed_changes_only_the_noise():
    first, *_ = run(PolicyShapingDQN, seed=3, teacher_seed=0)
    second, *_ = run(PolicyShapingDQN, seed=3, teacher_seed=1)
    # Same agent seed, different flips: the first labels differ
    assert not (first.feedback_buffer.labels[:100] == second.feedback_buffer.labels[:100]).all()
