"""Save/load round trips in the style of sb3-contrib's test_save_load.py."""

import os
import pathlib

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_policy_shaping import BoltzmannDQN, PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN
from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQNPolicy
from sb3_policy_shaping.ps_dqn import PolicyShapingDQNPolicy

from .conftest import first_action_teacher

SMALL = dict(learning_starts=20, buffer_size=1000, batch_size=16, target_update_interval=50)


def trained_dps(**kwargs) -> PolicyShapingDQN:
    settings = dict(
        teacher=first_action_teacher,
        consistency=0.8,
        attenuation=0.999,
        feedback_stop=150,
        n_feedback_heads=3,
        feedback_learning_rate=3e-3,
        feedback_l2=1e-3,
        feedback_batch_size=8,
        feedback_net_arch=[16],
        feedback_head_arch=[8],
        temperature_initial=5.0,
        temperature_decay=1000.0,
        seed=0,
        **SMALL,
    )
    settings.update(kwargs)
    model = PolicyShapingDQN("MlpPolicy", make_vec_env("CartPole-v1", n_envs=1, seed=0), **settings)
    model.learn(300)
    return model


def state(module: th.nn.Module) -> dict[str, th.Tensor]:
    return {key: value.clone() for key, value in module.state_dict().items()}


def assert_same_state(first: dict[str, th.Tensor], second: dict[str, th.Tensor]) -> None:
    assert first.keys() == second.keys()
    for key in first:
        assert th.equal(first[key], second[key]), key


def test_save_load_keeps_ensemble_optimizer_and_settings(tmp_path):
    model = trained_dps()
    observations = np.random.default_rng(0).normal(size=(20, 4)).astype(np.float32)
    deterministic_actions = model.predict(observations, deterministic=True)[0]
    policy_state = state(model.policy)
    feedback_optimizer_state = model.policy.feedback_optimizer.state_dict()
    model.save(tmp_path / "dps")

    loaded = PolicyShapingDQN.load(tmp_path / "dps", env=make_vec_env("CartPole-v1", n_envs=1, seed=1))
    assert_same_state(policy_state, state(loaded.policy))
    loaded_optimizer_state = loaded.policy.feedback_optimizer.state_dict()
    assert loaded_optimizer_state["param_groups"] == feedback_optimizer_state["param_groups"]
    for key, value in feedback_optimizer_state["state"].items():
        assert th.equal(value["exp_avg"], loaded_optimizer_state["state"][key]["exp_avg"])
    assert (loaded.predict(observations, deterministic=True)[0] == deterministic_actions).all()
    # Every hyper-parameter survives
    for name in ("consistency", "attenuation", "feedback_stop", "feedback_batch_size", "temperature_initial", "double_q"):
        assert getattr(loaded, name) == getattr(model, name), name
    assert loaded.policy.n_feedback_heads == 3 and loaded.policy.feedback_net_arch == [16]
    assert loaded.policy.feedback_head_arch == [8] and loaded.policy.feedback_l2 == 1e-3
    assert loaded.policy.feedback_optimizer.param_groups[0]["lr"] == 3e-3
    # The schedules are where they were; the teacher is not saved (it may be a person)
    assert loaded.num_timesteps == 300
    assert loaded.policy.temperature.item() == pytest.approx(model.policy.temperature.item())
    assert loaded.policy.beta.item() == pytest.approx(0.5 * 0.999**300)
    assert loaded.teacher is None


def test_learn_continues_the_schedules_after_load(tmp_path):
    model = trained_dps()
    model.save(tmp_path / "dps")
    loaded = PolicyShapingDQN.load(tmp_path / "dps", env=make_vec_env("CartPole-v1", n_envs=1), teacher=first_action_teacher)
    updates_before = int(loaded.policy.feedback_updates.item())
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.num_timesteps == 500
    assert loaded.policy.beta.item() == pytest.approx(0.5 * 0.999**500)
    assert loaded.policy.temperature.item() == pytest.approx(loaded.temperature)
    # Feedback stopped at 150: no new labels
    # The feedback buffer is not in the model file: without it there is nothing to train on
    assert len(loaded.feedback_buffer) == 0
    assert int(loaded.policy.feedback_updates.item()) == updates_before


def test_feedback_buffer_round_trip(tmp_path):
    model = trained_dps()
    model.save_feedback_buffer(tmp_path / "feedback")
    assert (tmp_path / "feedback.pkl").exists()
    other = trained_dps(teacher=None)
    assert len(other.feedback_buffer) == 0
    other.load_feedback_buffer(tmp_path / "feedback.pkl")
    assert len(other.feedback_buffer) == 150
    assert (other.feedback_buffer.labels[:150] == model.feedback_buffer.labels[:150]).all()
    assert (other.feedback_buffer.actions[:150] == model.feedback_buffer.actions[:150]).all()
    # A loaded buffer is trained on after feedback has stopped, every 50 steps
    updates = int(other.policy.feedback_updates.item())
    other.learn(100, reset_num_timesteps=False)
    assert int(other.policy.feedback_updates.item()) == updates + 2 * other.feedback_gradient_steps_after_stop


def test_policy_save_load_keeps_shaping(tmp_path):
    model = trained_dps()
    model.policy.save(tmp_path / "policy.pth")
    policy = PolicyShapingDQNPolicy.load(tmp_path / "policy.pth")
    assert_same_state(state(model.policy), state(policy))
    observations = np.random.default_rng(1).normal(size=(30, 4)).astype(np.float32)
    obs_tensor = policy.obs_to_tensor(observations)[0]
    with th.no_grad():
        assert np.allclose(policy.action_log_probs(obs_tensor), model.policy.action_log_probs(obs_tensor))
        assert policy.has_feedback

    boltzmann = BoltzmannDQN("MlpPolicy", "CartPole-v1", **SMALL)
    boltzmann.learn(100)
    boltzmann.policy.save(tmp_path / "boltzmann.pth")
    loaded = BoltzmannDQNPolicy.load(tmp_path / "boltzmann.pth")
    assert loaded.temperature.item() == pytest.approx(boltzmann.policy.temperature.item())


def test_save_exclude_and_include(tmp_path):
    model = trained_dps()
    model.save(tmp_path / "without_consistency", exclude=["consistency"])
    loaded = PolicyShapingDQN.load(tmp_path / "without_consistency")
    assert loaded.consistency == 1.0  # the default, since it was not saved
    model.save(tmp_path / "with_buffer", include=["feedback_buffer"])
    loaded = PolicyShapingDQN.load(tmp_path / "with_buffer")
    assert len(loaded.feedback_buffer) == 150


@pytest.mark.parametrize("algo", [BoltzmannDQN, PolicyShapingDQN])
def test_save_is_atomic(tmp_path, monkeypatch, algo):
    """A crash in the middle of a save leaves the earlier file intact and no stray file behind."""
    model = trained_dps() if algo is PolicyShapingDQN else BoltzmannDQN("MlpPolicy", "CartPole-v1", **SMALL)
    path = tmp_path / "dps.zip"
    model.save(path)
    before = path.read_bytes()

    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("stable_baselines3.common.base_class.save_to_zip_file", crash)
    with pytest.raises(KeyboardInterrupt):
        model.save(path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["dps.zip"]
    algo.load(path)


def test_save_to_a_file_object(tmp_path):
    model = trained_dps()
    with open(tmp_path / "dps.zip", "wb") as file:
        model.save(file)
    loaded = PolicyShapingDQN.load(pathlib.Path(tmp_path / "dps.zip"))
    assert loaded.num_timesteps == 300


@pytest.mark.parametrize("algo", [BoltzmannDQN, PolicyShapingDQN])
def test_boltzmann_round_trip_predictions(tmp_path, algo):
    model = algo("MlpPolicy", "CartPole-v1", seed=0, **SMALL)
    model.learn(120)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model")
    observations = np.random.default_rng(2).normal(size=(16, 4)).astype(np.float32)
    np.random.seed(5)
    first = model.predict(observations)[0]
    np.random.seed(5)
    second = loaded.predict(observations)[0]
    assert (first == second).all()


@pytest.mark.parametrize("algo", [TamerDQN, PolicyShapingQRDQN])
def test_sibling_round_trip(tmp_path, algo):
    """Predictions, parameters (H / the ensemble), its optimizer and the schedules survive save/load."""
    extra = dict(policy_kwargs=dict(n_quantiles=10)) if algo is PolicyShapingQRDQN else {}
    model = algo(
        "MlpPolicy",
        "CartPole-v1",
        teacher=first_action_teacher,
        attenuation=0.999,
        feedback_learning_rate=2e-3,
        feedback_net_arch=[32],
        seed=0,
        **SMALL,
        **extra,
    )
    model.learn(300)
    observations = np.random.default_rng(3).normal(size=(12, 4)).astype(np.float32)
    policy_state = state(model.policy)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model")
    assert_same_state(policy_state, state(loaded.policy))
    assert loaded.policy.feedback_optimizer.param_groups[0]["lr"] == 2e-3
    assert loaded.policy.feedback_net_arch == [32] and loaded.attenuation == 0.999
    assert len(loaded.policy.feedback_optimizer.state_dict()["state"]) > 0
    np.random.seed(1)
    first = model.predict(observations)[0]
    np.random.seed(1)
    assert (loaded.predict(observations)[0] == first).all()
    assert (loaded.predict(observations, deterministic=True)[0] == model.predict(observations, deterministic=True)[0]).all()
    loaded.set_env(make_vec_env("CartPole-v1", n_envs=1))
    loaded.learn(100, reset_num_timesteps=False)
    schedule = loaded.policy.alpha_h if algo is TamerDQN else loaded.policy.beta
    assert schedule.item() == pytest.approx((0.999**400) * (0.5 if algo is PolicyShapingQRDQN else 1.0))


@pytest.mark.parametrize("algo", [PolicyShapingDQN, TamerDQN])
def test_image_policy_round_trip(tmp_path, algo):
    from stable_baselines3.common.envs import FakeImageEnv

    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=True)
    model = algo("CnnPolicy", env, teacher=first_action_teacher, buffer_size=100, learning_starts=10, seed=0)
    model.learn(30)
    model.save(tmp_path / "cnn")
    loaded = algo.load(tmp_path / "cnn")
    assert type(loaded.policy) is type(model.policy) and type(model.policy).__name__ == "CnnPolicy"
    assert_same_state(state(model.policy), state(loaded.policy))


def test_pretraining_on_a_loaded_feedback_buffer_before_learn(tmp_path):
    """Feedback collected beforehand (e.g. from a person) can train the ensemble before the first learn()."""
    trained_dps().save_feedback_buffer(tmp_path / "feedback")
    fresh = PolicyShapingDQN("MlpPolicy", "CartPole-v1", **SMALL)
    fresh.load_feedback_buffer(tmp_path / "feedback.pkl")
    assert fresh.train_feedback(gradient_steps=3) > 0.0
    assert int(fresh.policy.feedback_updates.item()) == 3
    assert fresh.policy.has_feedback


def test_settings_survive_a_round_trip(tmp_path):
    model = PolicyShapingDQN(
        "MlpPolicy", "CartPole-v1", feedback_normalize_observations=False, feedback_bootstrap=0.5, **SMALL
    )
    model.save(tmp_path / "model")
    loaded = PolicyShapingDQN.load(tmp_path / "model")
    assert loaded.policy.feedback_net.observation_normalizer is None and loaded.feedback_bootstrap == 0.5
    assert loaded.bootstrap_seed == model.bootstrap_seed
    assert_same_state(state(model.policy), state(loaded.policy))


def test_loading_a_feedback_buffer_takes_its_statistics(tmp_path):
    model = trained_dps()
    model.save_feedback_buffer(tmp_path / "feedback")
    other = trained_dps()
    buffer = other.feedback_buffer
    buffer.observations[: len(buffer)] = buffer.observations[: len(buffer)] * 3.0 + 1.0  # same size, other data
    other.save_feedback_buffer(tmp_path / "scaled")
    model.load_feedback_buffer(tmp_path / "scaled.pkl")
    model.train_feedback(1)
    labelled = model.feedback_buffer.observations[: len(model.feedback_buffer)].astype(np.float64)
    assert np.allclose(model.policy.feedback_net.observation_normalizer.mean.numpy(), labelled.mean(axis=0), atol=1e-5)


def test_saved_files_get_the_usual_permissions(tmp_path):
    """Atomic writes go through a private temporary file: the file written has the permissions of a plain write."""
    import stat

    umask = os.umask(0o022)
    try:
        model = BoltzmannDQN("MlpPolicy", "CartPole-v1", **SMALL)
        model.save(tmp_path / "model.zip")
        assert stat.S_IMODE((tmp_path / "model.zip").stat().st_mode) == 0o644
        os.chmod(tmp_path / "model.zip", 0o640)  # a file saved again keeps its own mode
        model.save(tmp_path / "model.zip")
        assert stat.S_IMODE((tmp_path / "model.zip").stat().st_mode) == 0o640
    finally:
        os.umask(umask)


def test_a_save_during_learn_keeps_none_of_the_runs_callbacks(tmp_path):
    """A checkpoint saved while learn() runs (with a SubprocVecEnv, whose connections cannot be pickled) holds the
    model, not the run's callbacks or teacher."""
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.save_util import load_from_zip_file
    from stable_baselines3.common.vec_env import SubprocVecEnv

    env = make_vec_env("CartPole-v1", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        model = PolicyShapingDQN("MlpPolicy", env, teacher=first_action_teacher, feedback_stop=60, seed=0, **SMALL)
        model.learn(120, callback=CheckpointCallback(save_freq=20, save_path=str(tmp_path), name_prefix="dps"))
    finally:
        env.close()
    saved = sorted(tmp_path.glob("dps_*_steps.zip"))
    assert len(saved) == 3
    data, _, _ = load_from_zip_file(saved[0])
    assert not {"_label_sources", "teacher", "feedback_buffer"} & set(data)
    assert PolicyShapingDQN.load(tmp_path / "dps_120_steps.zip").num_timesteps == 120
