"""One path for every label: recent steps kept in a ring, labels delivered late or not at all."""

import pickle

import numpy as np
import pytest
from gymnasium import spaces

from sb3_policy_shaping import PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.common import FeedbackBuffer, LabelingCallback, RecentSteps, TeacherFeedbackCallback

BOX = spaces.Box(-1, 1, shape=(3,), dtype=np.float32)


def test_recent_steps_keep_the_last_steps_only():
    ring = RecentSteps(BOX, capacity=6)
    for first in range(0, 10, 2):  # two environments: steps (0, 1), (2, 3), ... (8, 9)
        timesteps = ring.record(first, np.full((2, 3), first, dtype=np.float32) + [[0], [1]], np.array([first % 5, 4]))
        assert timesteps.tolist() == [first, first + 1]
    assert ring.contains(np.arange(12)).tolist() == [False] * 4 + [True] * 6 + [False] * 2
    observations, actions, envs = ring.get(np.array([9, 4]))
    assert observations[:, 0].tolist() == [9.0, 4.0] and actions.tolist() == [4, 4] and envs.tolist() == [1, 0]
    with pytest.raises(KeyError, match=r"\[3\]"):
        ring.get(np.array([3]))
    assert not ring.contains(np.array([-1])).any()


def test_recent_steps_of_dict_observations():
    space = spaces.Dict({"a": spaces.Box(0, 1, (2,)), "b": spaces.Discrete(3)})
    ring = RecentSteps(space, capacity=2)
    ring.record(0, {"a": np.array([[0.5, 0.25]]), "b": np.array([2])}, np.array([1]))
    observations, _, _ = ring.get(np.array([0]))
    assert observations["a"].tolist() == [[0.5, 0.25]] and observations["b"].tolist() == [
        [2]
    ]  # (SB3 stores a Discrete observation with shape (1,))


class LateLabels(LabelingCallback):
    """Labels, at each step, the step ``delay`` steps back: action 0 optimal, every other one not; NaN where told."""

    def __init__(self, delay: int, history: int, abstain_every: int = 0) -> None:
        super().__init__(history=history)
        self.delay, self.abstain_every = delay, abstain_every
        self.stored: list[bool] = []
        self.seen: dict[int, tuple[np.ndarray, int]] = {}

    def _on_step(self) -> bool:
        (step,) = self.record_current_step()
        self.seen[int(step)] = (self.learner.current_observations()[0].copy(), int(self.locals["actions"][0]))
        target = step - self.delay
        if target >= 0:
            _, action = self.seen[int(target)]
            label = np.nan if self.abstain_every and target % self.abstain_every == 0 else float(action == 0)
            self.stored += self.deliver_labels(np.array([target]), np.array([action]), np.array([label]), "late").tolist()
        return True


def test_late_labels_get_the_observation_of_their_own_step():
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", learning_starts=1000, seed=0)
    callback = LateLabels(delay=3, history=5, abstain_every=4)
    model.learn(60, callback=callback)
    buffer = model.feedback_buffer
    # Steps 0..56 labelled, but every 4th abstained (NaN: nothing stored)
    expected = [step for step in range(57) if step % 4]
    assert buffer.timesteps[: len(buffer)].tolist() == expected
    for index, step in enumerate(expected):
        observation, action = callback.seen[step]
        assert np.array_equal(buffer.observations[index], observation)
        assert buffer.actions[index] == action and buffer.labels[index] == float(action == 0)
        assert buffer.trainer_of(index) == "late"


def test_labels_for_steps_no_longer_kept_are_refused():
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", learning_starts=1000, seed=0)
    callback = LateLabels(delay=3, history=3)  # the step 3 back has just left the ring
    model.learn(30, callback=callback)
    assert len(model.feedback_buffer) == 0 and callback.stored and not any(callback.stored)


def test_labels_about_another_action_and_bad_actions():
    model = TamerDQN("MlpPolicy", "CartPole-v1", learning_starts=1000, seed=0)

    class Advice(LabelingCallback):
        def _on_step(self) -> bool:
            (step,) = self.record_current_step()
            # "action 1 was the right one", "the taken one was not", and an action that does not exist
            self.result = self.deliver_labels(np.array([step] * 3), np.array([1, 0, 7]), np.array([1.0, 0.0, 1.0]), "advisor")
            return True

    callback = Advice()
    model.learn(5, callback=callback)
    assert callback.result.tolist() == [True, True, False]
    assert model.feedback_buffer.actions[:2].tolist() == [1, 0] and model.feedback_buffer.labels[:2].tolist() == [1.0, 0.0]
    with pytest.raises(ValueError, match="labels must be 0, 1 or NaN"):
        callback.deliver_labels(np.array([model.num_timesteps - 1]), np.array([0]), np.array([0.5]))
    with pytest.raises(ValueError, match="2 time steps, 1 actions and 2 labels"):
        callback.deliver_labels(np.array([4, 4]), np.array([0]), np.array([0.0, 1.0]))


def test_a_teacher_may_abstain_and_names_its_labels():
    class HalfTeacher:
        name = "half"

        def label(self, observations, actions):
            return np.where(np.arange(len(actions)) % 2 == 0, np.nan, (np.asarray(actions) == 0).astype(np.float32))

    from stable_baselines3.common.env_util import make_vec_env

    model = PolicyShapingDQN("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), learning_starts=1000, seed=0)
    model.learn(40, callback=TeacherFeedbackCallback(HalfTeacher(), feedback_stop=30))
    buffer = model.feedback_buffer
    # Two environments, 15 env.step calls with feedback: environment 1's label of each (odd time steps) is kept
    assert buffer.timesteps[: len(buffer)].tolist() == list(range(1, 30, 2))
    assert {buffer.trainer_of(i) for i in range(len(buffer))} == {"half"}


def test_buffer_trainers_and_old_pickles():
    buffer = FeedbackBuffer(BOX, spaces.Discrete(2), initial_capacity=1)
    buffer.add(np.zeros((2, 3)), [0, 1], [1, 0], [0, 1], trainer="ann")
    buffer.add(np.zeros((3, 3)), [0, 1, 1], [1, 1, 0], [2, 3, 4], trainer="bob")
    buffer.add(np.zeros((1, 3)), [0], [0], [5], trainer="ann")
    assert [buffer.trainer_of(i) for i in range(len(buffer))] == ["ann", "ann", "bob", "bob", "bob", "ann"]
    with pytest.raises(IndexError):
        buffer.trainer_of(6)
    restored = pickle.loads(pickle.dumps(buffer))
    assert [restored.trainer_of(i) for i in range(6)] == [buffer.trainer_of(i) for i in range(6)]
    # A buffer pickled before labels had trainers: every label is the teacher's
    state = dict(buffer.__dict__)
    del state["trainers"], state["trainer_names"]
    old = FeedbackBuffer.__new__(FeedbackBuffer)
    old.__setstate__(state)
    assert old.trainer_of(5) == "teacher"
    old.add(np.zeros((1, 3)), [1], [1], [6], trainer="cy")
    assert old.trainer_of(6) == "cy"


def test_every_source_of_labels_hears_that_learn_ended_and_a_failing_one_hides_no_error():
    heard = []

    class Source(LabelingCallback):
        def __init__(self, name: str, fails: bool = False) -> None:
            super().__init__()
            self.name, self.fails = name, fails

        def _on_step(self) -> bool:
            if self.name == "crash" and self.num_timesteps == 30:
                raise RuntimeError("the run's own error")
            return True

        def on_learn_exit(self) -> None:
            heard.append(self.name)
            if self.fails:
                raise OSError("could not let go")

    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", learning_starts=10, seed=0)
    with pytest.warns(UserWarning, match="Source.on_learn_exit failed: OSError"):
        model.learn(50, callback=[Source("first", fails=True), Source("second")])
    assert heard == ["first", "second"]
    heard.clear()
    with pytest.warns(UserWarning, match="on_learn_exit failed"), pytest.raises(RuntimeError, match="the run's own error"):
        model.learn(50, callback=[Source("first", fails=True), Source("crash")])
    assert heard == ["first", "crash"]
