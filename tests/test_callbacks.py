"""The feedback protocol of section 3.4: who is labelled when, and when the feedback network trains."""

import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_policy_shaping import BoltzmannDQN, FeedbackTrainingCallback, PolicyShapingDQN, TamerDQN, TeacherFeedbackCallback
from sb3_policy_shaping.common import FeedbackBuffer
from sb3_policy_shaping.teachers import CallableTeacher

from .conftest import first_action_teacher


class RecordingTeacher(CallableTeacher):
    def __init__(self) -> None:
        super().__init__(first_action_teacher)
        self.calls: list[tuple[np.ndarray, np.ndarray]] = []

    def label(self, observations, actions):
        self.calls.append((np.array(observations), np.array(actions)))
        return super().label(observations, actions)


def record_trainings(model: PolicyShapingDQN) -> list[int]:
    """Make ``model`` note the time step of every training of its feedback network (that had feedback)."""
    trained_at: list[int] = []
    train_feedback = model.train_feedback

    def recording_train_feedback(*args, **kwargs):
        loss = train_feedback(*args, **kwargs)
        if loss is not None:
            trained_at.append(model.num_timesteps)
        return loss

    model.train_feedback = recording_train_feedback
    return trained_at


def small_model(n_envs: int = 1, **kwargs) -> PolicyShapingDQN:
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=0)
    return PolicyShapingDQN("MlpPolicy", env, learning_starts=50, buffer_size=2000, seed=0, **kwargs)


def test_teacher_labels_every_step_until_feedback_stop():
    teacher = RecordingTeacher()
    model = small_model(teacher=teacher, feedback_stop=120)
    observations = []

    class ObsRecorder(BaseCallback):
        def _on_step(self) -> bool:
            observations.append(self.locals["actions"].copy())
            return True

    model.learn(300, callback=ObsRecorder())
    assert len(model.feedback_buffer) == 120
    assert sum(len(actions) for _, actions in teacher.calls) == 120
    assert model.feedback_buffer.timesteps[:120].tolist() == list(range(120))
    # The labelled actions are the actions taken at those steps
    assert model.feedback_buffer.actions[:120].tolist() == np.concatenate(observations[:120]).tolist()
    expected_labels = (model.feedback_buffer.actions[:120] == 0).astype(np.float32)
    assert (model.feedback_buffer.labels[:120] == expected_labels).all()


def test_teacher_sees_the_observation_the_action_was_taken_in():
    teacher = RecordingTeacher()
    model = small_model(teacher=teacher, feedback_stop=30)
    seen = []

    class LastObs(BaseCallback):
        def _on_step(self) -> bool:
            seen.append(self.model._last_obs.copy())
            return True

    # LastObs runs before the teacher's callback, both before the transition is stored
    model.learn(30, callback=LastObs())
    assert np.allclose(np.concatenate(seen)[:30], np.concatenate([obs for obs, _ in teacher.calls]))


def test_training_schedule_every_10_then_every_50():
    model = small_model(teacher=first_action_teacher, feedback_stop=200)
    trained_at = record_trainings(model)
    model.learn(500)
    # From step 0 (the first step already has a label) every 10 steps while feedback comes, every 50 after
    expected = [1, *range(10, 201, 10), *range(250, 501, 50)]
    assert trained_at == expected
    # 4 gradient steps a training while feedback comes, 1 after (the default feedback_gradient_steps_after_stop)
    assert int(model.policy.feedback_updates.item()) == 21 * model.feedback_gradient_steps + 6


def test_schedules_with_several_envs():
    model = small_model(n_envs=4, teacher=first_action_teacher, feedback_stop=100)
    trained_at = record_trainings(model)
    model.learn(400)
    # Every env's step is labelled, up to the 100th time step
    assert len(model.feedback_buffer) == 100
    assert sorted(model.feedback_buffer.timesteps[:100].tolist()) == list(range(100))
    # Time steps advance by 4: the first step that reaches each multiple of the period trains
    assert trained_at == [4, 12, 20, 32, 40, 52, 60, 72, 80, 92, 100, 152, 200, 252, 300, 352, 400]


def test_callbacks_passed_by_hand():
    model = small_model()  # no teacher
    teacher = TeacherFeedbackCallback(first_action_teacher, feedback_stop=60)
    training = FeedbackTrainingCallback(train_freq=20, train_freq_after_stop=100, gradient_steps=2)
    model.learn(260, callback=[teacher, training])
    assert len(model.feedback_buffer) == 60
    # The training callback follows the teacher callback's stop: 1, 20, 40, 60, then 100, 200 (2 gradient steps
    # each up to the stop, then the model's feedback_gradient_steps_after_stop, 1)
    assert training.n_trainings == 6
    assert int(model.policy.feedback_updates.item()) == 4 * 2 + 2 * 1


def test_no_teacher_is_a_boltzmann_dqn():
    model = small_model()
    model.learn(200)
    assert len(model.feedback_buffer) == 0
    assert int(model.policy.feedback_updates.item()) == 0
    assert not model.policy.has_feedback


def test_without_a_teacher_the_model_says_what_its_feedback_network_does(tmp_path, capsys):
    model = small_model(verbose=1)
    model.learn(100)
    assert "the feedback factor stays uniform" in capsys.readouterr().out
    taught = small_model(teacher=first_action_teacher, verbose=1)
    taught.learn(100)
    taught.save(tmp_path / "taught")
    loaded = PolicyShapingDQN.load(tmp_path / "taught", env=taught.get_env(), verbose=1)  # the teacher is not saved
    capsys.readouterr()
    loaded.learn(100, reset_num_timesteps=False)
    said = capsys.readouterr().out
    assert "no new labels; the feedback network acts with what it has learnt" in said and "uniform" not in said


def test_callbacks_need_a_feedback_algorithm():
    model = BoltzmannDQN("MlpPolicy", "CartPole-v1", learning_starts=10)
    with pytest.raises(TypeError, match="feedback"):
        model.learn(20, callback=TeacherFeedbackCallback(first_action_teacher))


def test_callback_bad_input():
    with pytest.raises(ValueError, match="feedback_stop"):
        TeacherFeedbackCallback(first_action_teacher, feedback_stop=-1)
    with pytest.raises(ValueError, match="train_freq"):
        FeedbackTrainingCallback(train_freq=0)
    with pytest.raises(ValueError, match="train_freq_after_stop"):
        FeedbackTrainingCallback(train_freq_after_stop=-5)
    with pytest.raises(TypeError, match="teacher"):
        TeacherFeedbackCallback("not a teacher")


@pytest.mark.parametrize("after_stop", [1, 3, None])
def test_gradient_steps_after_feedback_stops(after_stop):
    assert small_model().feedback_gradient_steps_after_stop == 1  # (the default)
    model = small_model(teacher=first_action_teacher, feedback_stop=200, feedback_gradient_steps_after_stop=after_stop)
    trained_at = record_trainings(model)
    model.learn(500)
    # 4 gradient steps per training up to the stop (21 trainings), then after_stop (None: 4 as well; 6 trainings)
    assert len(trained_at) == 27 and model.feedback_gradient_steps == 4
    after = model.feedback_gradient_steps if after_stop is None else after_stop
    assert int(model.policy.feedback_updates.item()) == 21 * model.feedback_gradient_steps + 6 * after
    with pytest.raises(ValueError, match="feedback_gradient_steps_after_stop"):
        small_model(feedback_gradient_steps_after_stop=0)


@pytest.mark.parametrize("algo", [PolicyShapingDQN, TamerDQN])
def test_feedback_net_standardises_with_the_labelled_observations(algo):
    model = algo("MlpPolicy", "CartPole-v1", teacher=first_action_teacher, feedback_stop=120, feedback_batch_size=16, seed=0)
    model.learn(300)
    labelled = model.feedback_buffer.observations[: len(model.feedback_buffer)].astype(np.float64)
    assert len(labelled) == 120
    normalizer = model.policy.feedback_net.observation_normalizer
    assert np.allclose(normalizer.mean.numpy(), labelled.mean(axis=0), atol=1e-5)
    assert np.allclose(normalizer.std.numpy(), labelled.std(axis=0), rtol=1e-4, atol=1e-4)
    off = algo("MlpPolicy", "CartPole-v1", teacher=first_action_teacher, feedback_normalize_observations=False, seed=0)
    assert off.policy.feedback_net.observation_normalizer is None
    # (running sums over the labels added since the last training:) another buffer put in place is taken whole
    other = FeedbackBuffer(model.observation_space, model.action_space)  # (its first 120 labels differ from the old)
    rng = np.random.default_rng(0)
    observations = rng.normal(5.0, [10.0, 0.1, 3.0, 1.0], size=(240, 4)).astype(np.float32)
    other.add(observations, np.zeros(240, dtype=np.int64), np.ones(240, np.float32), 0)
    model.feedback_buffer = other
    model.train_feedback(1)
    labelled = other.observations[: len(other)].astype(np.float64)
    assert np.allclose(normalizer.mean.numpy(), labelled.mean(axis=0), atol=1e-5)
    assert np.allclose(normalizer.std.numpy(), labelled.std(axis=0), rtol=1e-4, atol=1e-4)
    # One of the same size (far from the last one), and more labels after it
    same_size = FeedbackBuffer(model.observation_space, model.action_space)
    far = rng.normal(1e4, 1e-2, size=(240, 4)).astype(np.float32)
    same_size.add(far, np.zeros(240, np.int64), np.ones(240, np.float32), 0)
    model.feedback_buffer = same_size
    model.train_feedback(1)
    same_size.add(rng.normal(1e4, 1e-2, size=(60, 4)).astype(np.float32), np.zeros(60, np.int64), np.ones(60, np.float32), 0)
    model.train_feedback(1)
    labelled = same_size.observations[: len(same_size)].astype(np.float64)
    assert len(labelled) == 300
    np.testing.assert_allclose(normalizer.mean.numpy(), labelled.mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(normalizer.std.numpy(), np.sqrt(labelled.var(axis=0) + 1e-8), rtol=1e-3)


def test_feedback_net_trains_in_training_mode_and_acts_in_evaluation_mode():
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", teacher=first_action_teacher, feedback_batch_size=16, seed=0)
    model.learn(30)
    seen = []
    loss = model._feedback_loss

    def recording_loss(samples, with_scalars=False):
        seen.append(all(module.training for module in model.policy.feedback_net.modules()))
        return loss(samples, with_scalars)

    model._feedback_loss = recording_loss
    model.train_feedback(2)
    assert seen == [True, True]
    assert not any(module.training for module in model.policy.feedback_net.modules())


@pytest.mark.parametrize("cls", [PolicyShapingDQN, TamerDQN])
def test_a_plain_function_is_a_callback_as_in_sb3(cls):
    # SB3 takes a function (locals, globals) -> bool as callback; the teacher's callbacks join it
    calls = []

    def stop_after_30_steps(locals_, globals_):
        calls.append(locals_["self"].num_timesteps)
        return len(calls) < 30

    teacher = RecordingTeacher()
    model = cls("MlpPolicy", "DiscreteSparseReacher-v0", teacher=teacher, learning_starts=10, seed=0)
    model.learn(100, callback=stop_after_30_steps)
    assert calls == list(range(1, 31)) and model.num_timesteps == 30
    assert len(teacher.calls) == 30


def test_the_feedback_diagnostics_are_computed_when_the_logs_are_written(tmp_path):
    from stable_baselines3.common.logger import configure

    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", teacher=first_action_teacher, feedback_batch_size=16, seed=0)
    assert model.feedback_diagnostics() == {}
    model.set_logger(configure(str(tmp_path), ["csv"]))
    computed = []
    diagnostics = model.feedback_diagnostics

    def recording_diagnostics():
        computed.append(model.num_timesteps)
        return diagnostics()

    model.feedback_diagnostics = recording_diagnostics
    trainings = record_trainings(model)
    model.learn(400, log_interval=1)
    # Once per log written after a training, not at every training
    assert 0 < len(computed) < len(trainings)
    import pandas as pd

    progress = pd.read_csv(tmp_path / "progress.csv")
    assert {"feedback/ensemble_std", "feedback/label_accuracy"} <= set(progress)
    assert progress["feedback/label_accuracy"].dropna().between(0.0, 1.0).all()
    assert len(progress["feedback/label_accuracy"].dropna()) == len(computed)
    # On the last training's last minibatch, with the network as it is now: also after the logs have had them
    model.dump_logs()
    assert len(computed) == len(progress["feedback/label_accuracy"].dropna()) + 1
    model.dump_logs()  # (nothing new since: not again)
    assert len(computed) == len(progress["feedback/label_accuracy"].dropna()) + 1
    last = diagnostics()
    assert set(last) >= {"ensemble_std", "label_accuracy"} and last["ensemble_std"] >= 0.0
