"""Advice from simulated teachers: AdviceTeacher, the wrappers and panels that hold one, and how advice is stored."""

import numpy as np
import pytest

from sb3_policy_shaping import PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.teachers import (
    AdviceTeacher,
    NoisyTeacher,
    PeriodicTeacher,
    RateLimitedTeacher,
    SparseTeacher,
    TeacherPanel,
)


class TwoOptimal:
    """An oracle of 5 actions on 1-d observations: actions 1 and 3 optimal when the observation is > 0, else 0 alone."""

    observation_space = None

    def optimal_actions(self, observations):
        positive = np.asarray(observations).reshape(len(observations), -1)[:, 0] > 0
        optimal = np.zeros((len(positive), 5), dtype=bool)
        optimal[positive, 1] = optimal[positive, 3] = True
        optimal[~positive, 0] = True
        return optimal

    def label(self, observations, actions):
        optimal = self.optimal_actions(observations)
        return optimal[np.arange(len(optimal)), np.asarray(actions, dtype=np.int64).reshape(-1)].astype(np.float32)


class CartPoleOracle(TwoOptimal):
    """Two actions: push right (1) when the cart is right of the centre, else left (0)."""

    def optimal_actions(self, observations):
        right = np.asarray(observations).reshape(len(observations), -1)[:, 0] > 0
        return np.stack([~right, right], axis=1)


def observations(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, 1)).astype(np.float32)


@pytest.mark.parametrize("correctness", [1.0, 0.8, 0.0])
def test_advice_names_an_optimal_action_with_probability_p(correctness):
    n = 20_000
    obs = observations(n)
    advice = AdviceTeacher(TwoOptimal(), correctness, seed=1).advise(obs)
    assert advice.dtype == np.int64 and ((advice >= 0) & (advice < 5)).all()
    right = TwoOptimal().optimal_actions(obs)[np.arange(n), advice]
    assert abs(right.mean() - correctness) <= 4 * np.sqrt(max(correctness * (1 - correctness), 1e-4) / n)
    # Uniformly among the optimal actions (1 and 3 when both are), and among the others when wrong
    positive = obs[:, 0] > 0
    if correctness == 1.0:
        named = advice[positive]
        assert set(np.unique(named)) == {1, 3} and abs((named == 1).mean() - 0.5) < 0.03
        assert (advice[~positive] == 0).all()
    if correctness == 0.0:
        assert set(np.unique(advice[~positive])) == {1, 2, 3, 4}
        assert set(np.unique(advice[positive])) == {0, 2, 4}


def test_advice_rate_and_labels():
    obs = observations(10_000)
    teacher = AdviceTeacher(TwoOptimal(), 1.0, rate=0.3, seed=2)
    advice = teacher.advise(obs)
    assert abs((advice >= 0).mean() - 0.3) < 0.02 and ((advice == -1) | (advice >= 0)).all()
    assert np.isnan(teacher.label(obs, np.zeros(len(obs), dtype=np.int64))).all()  # advice only by default
    labelling = AdviceTeacher(TwoOptimal(), 1.0, labels=True, seed=2)
    assert np.array_equal(labelling.label(obs, np.ones(len(obs))), (obs[:, 0] > 0).astype(np.float32))
    # Seeded: the same advice again
    assert np.array_equal(
        AdviceTeacher(TwoOptimal(), 0.7, seed=5).advise(obs), AdviceTeacher(TwoOptimal(), 0.7, seed=5).advise(obs)
    )


def test_wrappers_keep_advice_on_the_steps_they_pass_on():
    obs = observations(4000)
    sparse = SparseTeacher(AdviceTeacher(TwoOptimal(), 1.0, seed=0), 0.25, seed=1)
    sparse.label(obs, np.zeros(len(obs), dtype=np.int64))
    advice = sparse.advise(obs)
    assert abs((advice >= 0).mean() - 0.25) < 0.03
    assert np.array_equal(advice >= 0, sparse._kept)
    periodic = PeriodicTeacher(AdviceTeacher(TwoOptimal(), 1.0, seed=0), period=3)
    given = []
    for index in range(9):
        periodic.label(obs[index : index + 1], np.zeros(1, dtype=np.int64))
        given.append(bool(periodic.advise(obs[index : index + 1])[0] >= 0))
    assert given == [True, False, False] * 3
    # Advice takes a token of a rate-limited teacher as a label does: 1 a second at 10 fps, one step in ten
    limited = RateLimitedTeacher(AdviceTeacher(TwoOptimal(), 1.0, seed=0), labels_per_second=1.0, fps=10.0)
    passed = 0
    for index in range(100):
        limited.label(obs[index : index + 1], np.zeros(1, dtype=np.int64))
        passed += int(limited.advise(obs[index : index + 1])[0] >= 0)
    assert 10 <= passed <= 11
    # A wrapper around a teacher without advice advises nothing
    plain = SparseTeacher(NoisyTeacher(TwoOptimal(), 1.0), 1.0)
    plain.label(obs[:5], np.zeros(5, dtype=np.int64))
    assert (plain.advise(obs[:5]) == -1).all()


def test_panel_advice_comes_from_the_trainer_of_each_step():
    obs = observations(6)
    panel = TeacherPanel([AdviceTeacher(TwoOptimal(), 1.0, seed=0, name="adviser"), NoisyTeacher(TwoOptimal(), 1.0)])
    panel.label(obs, np.zeros(6, dtype=np.int64))
    advice = panel.advise(obs)
    assert list(panel.last_trainers) == ["adviser", "trainer1"] * 3
    assert (advice[1::2] == -1).all() and (advice[0::2] >= 0).all()


@pytest.mark.parametrize("algorithm", [PolicyShapingDQN, TamerDQN])
def test_advice_is_stored_as_the_named_action_labelled_optimal(algorithm):
    adviser = AdviceTeacher(CartPoleOracle(), 1.0, others_weight=0.0, seed=0, name="adviser")
    teacher = TeacherPanel([adviser, NoisyTeacher(CartPoleOracle(), 1.0)])
    model = algorithm("MlpPolicy", "CartPole-v1", teacher=teacher, feedback_stop=40, learning_starts=1000, seed=0)
    model.learn(60)
    buffer = model.feedback_buffer
    size = len(buffer)
    trainers = np.array(buffer.trainer_names)[buffer.trainers[:size]]
    advised = trainers == "adviser"
    # 20 advised steps (every other one of 40), 20 labels of the other trainer; others_weight=0: nothing else
    assert advised.sum() == 20 and (~advised).sum() == 20
    assert (buffer.labels[:size][advised] == 1).all()
    optimal = CartPoleOracle().optimal_actions(buffer.observations[:size])
    assert optimal[np.arange(size), buffer.actions[:size].reshape(-1)][advised].all()


def test_by_default_the_actions_not_named_are_labelled_not_optimal_at_half_weight():
    teacher = AdviceTeacher(CartPoleOracle(), 1.0, seed=0)
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", teacher=teacher, feedback_stop=40)
    model.learn(50)
    buffer = model.feedback_buffer
    size = len(buffer)
    labels, weights = buffer.labels[:size].reshape(-1), buffer.weights[:size].reshape(-1)
    assert size == 80 and (labels == 1).sum() == 40
    assert np.all(weights[labels == 0] == 0.5) and np.all(weights[labels == 1] == 1.0)


class BadAdviser(AdviceTeacher):
    def __init__(self, advice):
        super().__init__(CartPoleOracle(), 1.0)
        self.advice = advice

    def advise(self, observations):
        return np.full(len(observations), self.advice)


@pytest.mark.parametrize("advice", [5, -2, 1.5])
def test_advice_out_of_range_is_refused(advice):
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", teacher=BadAdviser(advice), feedback_stop=10)
    with pytest.raises(ValueError, match=r"advice: teacher.advise must return one action per step, an integer in \[-1, 2\)"):
        model.learn(5)
    assert len(model.feedback_buffer) == 0


def test_advice_teacher_bad_input():
    with pytest.raises(TypeError, match="oracle: advice needs a teacher with optimal_actions"):
        AdviceTeacher(lambda observations, actions: actions)
    with pytest.raises(ValueError, match="correctness"):
        AdviceTeacher(TwoOptimal(), 1.5)
    with pytest.raises(ValueError, match=r"rate must be in \(0, 1\]"):
        AdviceTeacher(TwoOptimal(), 1.0, rate=0.0)


def test_others_weight_labels_the_actions_not_named_not_optimal():
    teacher = AdviceTeacher(TwoOptimal(), 1.0, others_weight=0.4, seed=0)
    model = PolicyShapingDQN(
        "MlpPolicy", "DiscreteSparseReacher-v0", teacher=teacher, feedback_stop=30, learning_starts=1000, seed=0
    )
    model.learn(40)
    buffer = model.feedback_buffer
    size = len(buffer)
    assert size == 30 * 5  # per step: the named action, and the 4 others
    labels, weights = buffer.labels[:size].reshape(-1), buffer.weights[:size].reshape(-1)
    assert (labels == 1).sum() == 30 and np.all(weights[labels == 1] == 1.0) and np.allclose(weights[labels == 0], 0.4)
    steps = buffer.timesteps[:size].reshape(-1)
    for step in range(30):
        actions = buffer.actions[:size].reshape(-1)[steps == step]
        assert sorted(actions.tolist()) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match=r"others_weight must be in \(0, 1\]"):
        AdviceTeacher(TwoOptimal(), 1.0, others_weight=1.5)


def test_a_panel_applies_its_advisers_others_weight():
    adviser = AdviceTeacher(CartPoleOracle(), 1.0, others_weight=0.3, seed=0, name="adviser")
    panel = TeacherPanel([adviser, NoisyTeacher(CartPoleOracle(), 1.0)])
    assert panel.advice_others_weight == 0.3
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", teacher=panel, feedback_stop=20, learning_starts=1000, seed=0)
    model.learn(30)
    buffer = model.feedback_buffer
    size = len(buffer)
    advised = np.array(buffer.trainer_names)[buffer.trainers[:size]] == "adviser"
    # 10 advised steps: the named action (weight 1) and the other one (label 0, weight 0.3)
    assert advised.sum() == 20 and np.allclose(np.sort(buffer.weights[:size][advised].reshape(-1)), [0.3] * 10 + [1.0] * 10)
    with pytest.raises(ValueError, match="the advising trainers of a panel must have the same others_weight"):
        TeacherPanel([adviser, AdviceTeacher(CartPoleOracle(), 1.0, others_weight=0.5)])
