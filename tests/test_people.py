"""Simulated people: sparse, rate-limited, delayed, Boltzmann-rational teachers and panels of trainers."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import DQN

from sb3_policy_shaping import PolicyShapingDQN
from sb3_policy_shaping.common import TeacherFeedbackCallback
from sb3_policy_shaping.teachers import (
    BoltzmannRationalTeacher,
    DelayedTeacher,
    PeriodicTeacher,
    QValueOracle,
    RateLimitedTeacher,
    SparseTeacher,
    TeacherPanel,
)


class AlwaysTeacher:
    """Labels every step: 1 where the action is 0."""

    def __init__(self, name: str | None = None) -> None:
        self.name = name
        self.calls = 0

    def label(self, observations, actions):
        self.calls += len(actions)
        return (np.asarray(actions) == 0).astype(np.float32)


def steps(n: int, batch: int = 1):
    """n steps in batches of ``batch``: (observations, actions) with observation i = [i, 0, 0, 0]."""
    for start in range(0, n, batch):
        index = np.arange(start, min(n, start + batch))
        yield np.stack([index, 0 * index, 0 * index, 0 * index], axis=1).astype(np.float32), index % 2


def test_sparse_teacher_label_rate():
    n = 20_000
    for rate in (0.1, 0.3, 1.0):
        teacher = SparseTeacher(AlwaysTeacher("ann"), rate, seed=1)
        labels = np.concatenate([teacher.label(obs, actions) for obs, actions in steps(n, batch=4)])
        given = ~np.isnan(labels)
        error = np.sqrt(rate * (1 - rate) / n)
        assert abs(given.mean() - rate) <= 4 * error + 1e-12
        assert np.array_equal(labels[given], (np.arange(n)[given] % 2 == 0).astype(np.float32))
        assert teacher.name == "ann"
    # Seeded: the same steps are labelled again
    first = SparseTeacher(AlwaysTeacher(), 0.5, seed=3).label(*next(steps(100, 100)))
    again = SparseTeacher(AlwaysTeacher(), 0.5, seed=3).label(*next(steps(100, 100)))
    assert np.array_equal(np.isnan(first), np.isnan(again))


@pytest.mark.parametrize("period", [1, 3, 10])
def test_periodic_teacher_labels_one_step_in_period(period):
    teacher = PeriodicTeacher(AlwaysTeacher("ann"), period)
    labels = [teacher.label(obs, actions) for obs, actions in steps(100, batch=2)]
    labelled = [index for index, step_labels in enumerate(labels) if not np.isnan(step_labels).any()]
    # Steps 0, period, 2 period, ...: every env of such a step, none of the others; the labels are the teacher's
    assert labelled == list(range(0, 50, period)) and all(np.isnan(labels[i]).all() for i in set(range(50)) - set(labelled))
    assert all(np.array_equal(labels[i], [1.0, 0.0]) for i in labelled) and teacher.name == "ann"
    # The wrapped teacher is asked about the kept steps only (its random draws and turns are those of its labels)
    assert teacher.teacher.calls == 2 * len(labelled)
    with pytest.raises(ValueError, match="period must be an integer >= 1"):
        PeriodicTeacher(AlwaysTeacher(), 0)


@pytest.mark.parametrize("labels_per_second, fps, burst", [(1.0, 20.0, 1.0), (2.0, 15.0, 5.0), (30.0, 20.0, 1.0)])
def test_rate_limited_teacher_never_exceeds_its_rate(labels_per_second, fps, burst):
    n = 6000
    teacher = RateLimitedTeacher(AlwaysTeacher(), labels_per_second, fps, burst=burst)
    labels = np.concatenate([teacher.label(obs, actions) for obs, actions in steps(n, batch=3)])
    given = np.cumsum(~np.isnan(labels))
    seconds = np.arange(1, n + 1) / fps
    # Never more than the rate allows (plus the burst), at any step; and all of it when the teacher always labels
    assert (given <= labels_per_second * seconds + burst + 1e-9).all()
    assert given[-1] >= min(n, labels_per_second * seconds[-1]) - 1


def test_rate_limited_teacher_passes_abstentions():
    teacher = RateLimitedTeacher(SparseTeacher(AlwaysTeacher(), 0.5, seed=0), labels_per_second=1.0, fps=2.0)
    labels = np.concatenate([teacher.label(obs, actions) for obs, actions in steps(4000)])
    sparse = SparseTeacher(AlwaysTeacher(), 0.5, seed=0)
    inner = np.concatenate([sparse.label(obs, actions) for obs, actions in steps(4000)])
    given = ~np.isnan(labels)
    # Only the wrapped teacher's labels pass, unchanged; the bucket (half a label a step, burst 1) drops some
    assert not (given & np.isnan(inner)).any() and np.array_equal(labels[given], inner[given])
    assert 0.6 * 2000 < given.sum() <= 2001 and given.sum() < (~np.isnan(inner)).sum()


def test_delayed_teacher_delays():
    teacher = DelayedTeacher(AlwaysTeacher(), delay_steps=4, jitter_steps=2, seed=0)
    obs, actions = next(steps(8, 8))
    assert np.array_equal(teacher.label(obs, actions), (actions == 0).astype(np.float32))  # labels unchanged
    delays = teacher.delays(20_000)
    assert delays.dtype.kind == "i" and delays.min() == 2 and delays.max() == 6
    assert abs(delays.mean() - 4) < 4 * np.sqrt(2.0 / 20_000)  # uniform on 2..6: variance 2
    assert set(np.unique(delays).tolist()) == {2, 3, 4, 5, 6}
    assert (DelayedTeacher(AlwaysTeacher(), 3, 0).delays(50) == 3).all()
    # Wrappers around a delayed teacher pass its delays through
    assert SparseTeacher(teacher, 0.5).delays(3).shape == (3,)
    assert not hasattr(SparseTeacher(AlwaysTeacher(), 0.5), "delays")


class RecordingTeacher:
    """Labels 1 where the action is 0, and keeps every observation and action it judged, in order."""

    name = "recorder"

    def __init__(self) -> None:
        self.judged: list[tuple[np.ndarray, int]] = []

    def label(self, observations, actions):
        for observation, action in zip(np.asarray(observations), np.asarray(actions)):
            self.judged.append((observation.copy(), int(action)))
        return (np.asarray(actions) == 0).astype(np.float32)


def run_delayed(delay: int, credit_delay: int, feedback_stop: int = 60, total: int = 60):
    recorder = RecordingTeacher()
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", learning_starts=1000, seed=0)
    callback = TeacherFeedbackCallback(
        DelayedTeacher(recorder, delay, 0), feedback_stop=feedback_stop, credit_delay=credit_delay
    )
    assert callback.history == credit_delay + 1
    model.learn(total, callback=callback)
    return model.feedback_buffer, recorder


def test_delayed_labels_credited_to_the_step_they_judged():
    buffer, recorder = run_delayed(delay=3, credit_delay=3)
    # Labels of steps 57..59 would arrive after training: dropped
    assert len(recorder.judged) == 60 and len(buffer) == 57
    assert buffer.timesteps[: len(buffer)].tolist() == list(range(57))
    for index in range(len(buffer)):
        observation, action = recorder.judged[index]
        assert np.array_equal(buffer.observations[index], observation)
        assert buffer.actions[index] == action and buffer.labels[index] == float(action == 0)
        assert buffer.trainer_of(index) == "recorder"
    # Labels keep arriving after feedback stops
    buffer, recorder = run_delayed(delay=3, credit_delay=3, feedback_stop=40, total=60)
    assert len(recorder.judged) == 40 and buffer.timesteps[: len(buffer)].tolist() == list(range(40))


@pytest.mark.parametrize("credit_delay", [0, 5])
def test_a_wrong_credit_delay_mislabels(credit_delay):
    buffer, recorder = run_delayed(delay=3, credit_delay=credit_delay)
    shift = 3 - credit_delay
    first = max(0, -shift)  # a label credited before step 0 is refused
    assert buffer.timesteps[: len(buffer)].tolist() == [judged + shift for judged in range(first, 57)]
    judged_observations = np.array([observation for observation, _ in recorder.judged])
    same = [np.array_equal(buffer.observations[i], judged_observations[first + i]) for i in range(len(buffer))]
    assert not any(same)  # every label sits on another step's observation
    # ... and on that step's action, which the label did not judge: some labels are wrong for their action
    judged_actions = np.array([action for _, action in recorder.judged])
    stored_actions = buffer.actions[: len(buffer)]
    assert np.array_equal(buffer.labels[: len(buffer)], (judged_actions[first : first + len(buffer)] == 0).astype(np.float32))
    assert (buffer.labels[: len(buffer)] != (stored_actions == 0)).any()


class FixedQOracle(QValueOracle):
    """A QValueOracle with Q-values given in advance, looked up by the first observation entry."""

    def __init__(self, table: np.ndarray) -> None:
        super().__init__(DQN("MlpPolicy", gym.make("CartPole-v1")))
        self.table = table

    def q_values(self, observations):
        return self.table[np.asarray(observations)[:, 0].astype(int)]


def test_boltzmann_rational_teacher_errs_near_the_threshold():
    rng = np.random.default_rng(0)
    n = 30_000
    # Two actions: action 0 best (Q = 10), action 1 at a margin of -2.5..+0.25 around the threshold 9.75
    table = np.stack([np.full(n, 10.0), 9.75 + rng.uniform(-0.5, 0.25, size=n)], axis=1)
    oracle = FixedQOracle(table)
    teacher = BoltzmannRationalTeacher(oracle, rationality=2.0, seed=1)
    observations = np.zeros((n, 4), dtype=np.float32)
    observations[:, 0] = np.arange(n)
    actions = np.ones(n, dtype=np.int64)
    labels = np.concatenate([teacher.label(observations[i : i + 100], actions[i : i + 100]) for i in range(0, n, 100)])
    right = labels == oracle.label(observations, actions)
    margins = np.abs(table[:, 1] - 9.75)
    bins = np.digitize(margins, [0.05, 0.15, 0.3])
    accuracy = [right[bins == b].mean() for b in range(4)]
    assert all(a < b for a, b in zip(accuracy, accuracy[1:])), accuracy
    assert accuracy[0] < 0.62 and accuracy[-1] > 0.95
    # Each bin's accuracy is the model's: sigmoid(2 * |margin| / 0.25)
    expected = teacher.right_probability(observations, actions)
    for b in range(4):
        count = (bins == b).sum()
        assert abs(accuracy[b] - expected[bins == b].mean()) < 4 * np.sqrt(0.25 / count)
    # correctness: the fraction of right labels; the expected one agrees
    assert teacher.correctness == pytest.approx(right.mean())
    assert abs(teacher.expected_correctness - right.mean()) < 4 * np.sqrt(0.25 / n)
    # The best action (margin = the band) is right with probability sigmoid(rationality)
    best = teacher.right_probability(observations[:5], np.zeros(5, dtype=np.int64))
    assert np.allclose(best, 1 / (1 + np.exp(-2.0)))


def test_boltzmann_rational_teacher_from_a_model():
    teacher = BoltzmannRationalTeacher(DQN("MlpPolicy", "CartPole-v1", seed=0), rationality=1.0, seed=0)
    assert np.isnan(teacher.correctness)
    labels = teacher.label(np.zeros((6, 4), dtype=np.float32), np.array([0, 1, 0, 1, 0, 1]))
    assert set(labels.tolist()) <= {0.0, 1.0} and teacher.n_labels == 6 and 0 <= teacher.correctness <= 1
    assert teacher.observation_space is not None


def test_panel_round_robin_and_random():
    panel = TeacherPanel([AlwaysTeacher("ann"), AlwaysTeacher(), AlwaysTeacher("cy")])
    assert panel.trainer_names == ["ann", "trainer1", "cy"]
    names = []
    for obs, actions in steps(10, batch=3):
        panel.label(obs, actions)
        names += list(panel.last_trainers)
    assert names == ["ann", "trainer1", "cy"] * 3 + ["ann"]
    assert [teacher.calls for teacher in panel.teachers] == [4, 3, 3]  # only the chosen trainer is asked

    panel = TeacherPanel([AlwaysTeacher("a"), AlwaysTeacher("b"), AlwaysTeacher("c")], schedule="random", seed=0)
    n = 9000
    names = []
    for obs, actions in steps(n, batch=4):
        panel.label(obs, actions)
        names += list(panel.last_trainers)
    counts = np.array([names.count(name) for name in "abc"])
    assert counts.sum() == n and (np.abs(counts - n / 3) < 4 * np.sqrt(n * (1 / 3) * (2 / 3))).all()
    assert names[:30] != ["a", "b", "c"] * 10


def test_panel_labels_keep_their_trainer_in_the_buffer():
    from stable_baselines3.common.env_util import make_vec_env

    ann, bob = SparseTeacher(AlwaysTeacher("ann"), 1.0), AlwaysTeacher("bob")
    model = PolicyShapingDQN("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), learning_starts=1000, seed=0)
    model.learn(40, callback=TeacherFeedbackCallback(TeacherPanel([ann, bob]), feedback_stop=30))
    buffer = model.feedback_buffer
    assert buffer.timesteps[: len(buffer)].tolist() == list(range(30))
    # Round robin over the steps of both environments: even steps ann's, odd ones bob's
    assert [buffer.trainer_of(i) for i in range(len(buffer))] == ["ann", "bob"] * 15
    # A delayed panel: each label still keeps its trainer
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", learning_starts=1000, seed=0)
    delayed = DelayedTeacher(TeacherPanel([AlwaysTeacher("ann"), AlwaysTeacher("bob")]), 2, 0)
    model.learn(20, callback=TeacherFeedbackCallback(delayed, feedback_stop=20, credit_delay=2))
    buffer = model.feedback_buffer
    assert buffer.timesteps[: len(buffer)].tolist() == list(range(18))
    assert [buffer.trainer_of(i) for i in range(len(buffer))] == ["ann", "bob"] * 9


def test_deliver_labels_with_one_trainer_per_label():
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", learning_starts=1000, seed=0)
    callback = TeacherFeedbackCallback(lambda obs, actions: np.full(len(actions), np.nan), feedback_stop=10)
    model.learn(4, callback=callback)
    stored = callback.deliver_labels(
        np.array([3, 3, 3, 3]), np.array([0, 1, 0, 1]), np.array([1, 0, np.nan, 1]), ["a", "a", "b", "b"]
    )
    assert stored.tolist() == [True, True, False, True]
    buffer = model.feedback_buffer
    assert [buffer.trainer_of(i) for i in range(3)] == ["a", "a", "b"] and buffer.labels[:3].tolist() == [1, 0, 1]
    with pytest.raises(ValueError, match="trainer: got 1 trainer names for 2 labels"):
        callback.deliver_labels(np.array([3, 3]), np.array([0, 1]), np.array([1, 0]), ["a"])


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: SparseTeacher(AlwaysTeacher(), 0.0), r"rate must be in \(0, 1\]"),
        (lambda: SparseTeacher(AlwaysTeacher(), 1.5), r"rate must be in \(0, 1\]"),
        (lambda: RateLimitedTeacher(AlwaysTeacher(), 0, 20), "labels_per_second must be > 0"),
        (lambda: RateLimitedTeacher(AlwaysTeacher(), 1, -1), "fps must be > 0"),
        (lambda: RateLimitedTeacher(AlwaysTeacher(), 1, 20, burst=0.5), "burst must be >= 1"),
        (lambda: DelayedTeacher(AlwaysTeacher(), -1, 0), "delay_steps must be an integer >= 0"),
        (lambda: DelayedTeacher(AlwaysTeacher(), 2, -1), "jitter_steps must be an integer >= 0"),
        (lambda: DelayedTeacher(AlwaysTeacher(), 2, 3), r"jitter_steps must be in \[0, delay_steps\]"),
        (lambda: DelayedTeacher(AlwaysTeacher(), 1.5, 0), "delay_steps must be an integer >= 0"),
        (lambda: TeacherPanel([]), "teachers must be a non-empty list"),
        (lambda: TeacherPanel([AlwaysTeacher()], schedule="best"), "schedule must be one of 'round_robin', 'random'"),
        (lambda: TeacherPanel([AlwaysTeacher("a"), AlwaysTeacher("a")]), "names must differ"),
        (lambda: TeacherPanel([DelayedTeacher(AlwaysTeacher(), 1)]), "cannot hold delayed teachers"),
        (lambda: BoltzmannRationalTeacher(FixedQOracle(np.zeros((1, 2))), 0.0), "rationality must be > 0"),
        (lambda: TeacherFeedbackCallback(AlwaysTeacher(), credit_delay=-2), "credit_delay must be an integer >= 0"),
    ],
)
def test_bad_input(make, message):
    with pytest.raises(ValueError, match=message):
        make()
