"""Smoke tests in the style of sb3-contrib: every kind of environment, wrapper and option DQN supports."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv, SimpleMultiObsEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecFrameStack, VecNormalize

from sb3_policy_shaping import SPARSE_REACHER_ID, BoltzmannDQN, PolicyShapingDQN

from .conftest import first_action_teacher

ALGORITHMS = [BoltzmannDQN, PolicyShapingDQN]
SMALL = dict(learning_starts=20, buffer_size=1000, batch_size=16, target_update_interval=50, seed=0)


def algo_kwargs(algo, teacher=first_action_teacher, **kwargs):
    if algo is PolicyShapingDQN:
        kwargs.update(teacher=teacher, feedback_batch_size=16)
    return {**SMALL, **kwargs}


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_sparse_reacher(algo):
    model = algo("MlpPolicy", SPARSE_REACHER_ID, **algo_kwargs(algo))
    model.learn(200)
    assert model.num_timesteps == 200


def test_default_call_without_teacher_runs():
    PolicyShapingDQN("MlpPolicy", "CartPole-v1").learn(150)


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_image_observations(algo):
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=True)
    model = algo("CnnPolicy", env, **algo_kwargs(algo, buffer_size=200))
    model.learn(60)
    if algo is PolicyShapingDQN:
        # The feedback ensemble learns from pixels with its own CNN
        extractor = model.policy.feedback_net.features_extractor
        assert type(extractor).__name__ == "NatureCNN"
        assert extractor is not model.policy.q_net.features_extractor
        assert model.policy.has_feedback


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_dict_observations(algo):
    model = algo("MultiInputPolicy", SimpleMultiObsEnv(random_start=True), **algo_kwargs(algo, buffer_size=200))
    model.learn(60)
    if algo is PolicyShapingDQN:
        assert type(model.policy.feedback_net.features_extractor).__name__ == "CombinedExtractor"
        assert len(model.feedback_buffer) == 60


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_vec_normalize_and_n_steps(algo):
    env = VecNormalize(make_vec_env("CartPole-v1", n_envs=2, seed=0))
    model = algo("MlpPolicy", env, **algo_kwargs(algo, n_steps=3))
    model.learn(120)
    if algo is PolicyShapingDQN:
        # The buffer keeps the raw observations, as the replay buffer does
        stored = model.feedback_buffer.observations[: len(model.feedback_buffer)]
        assert np.abs(stored).max() < 5.0  # CartPole's raw range, not normalised
        model.train_feedback()


def test_subproc_vec_env():
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    model = PolicyShapingDQN("MlpPolicy", env, **algo_kwargs(PolicyShapingDQN))
    model.learn(100)
    # Every env's step is labelled (the last rollout goes a little past 100 steps)
    assert len(model.feedback_buffer) == model.num_timesteps >= 100
    env.close()


def test_frame_stack():
    env = VecFrameStack(make_vec_env("CartPole-v1", n_envs=2, seed=0), n_stack=4)
    model = PolicyShapingDQN("MlpPolicy", env, **algo_kwargs(PolicyShapingDQN))
    model.learn(60, progress_bar=True)
    assert model.feedback_buffer.observations.shape[1:] == (16,)


def test_set_env_and_evaluate_policy():
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", **algo_kwargs(PolicyShapingDQN))
    model.learn(50)
    model.set_env(DummyVecEnv([lambda: gym.make("CartPole-v1")]))
    model.learn(50, reset_num_timesteps=False)
    mean_reward, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=3)
    assert mean_reward > 0


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_sampling_is_per_env_and_from_the_start(algo):
    """Each env draws its own action, from step 0 (no uniform warm-up replacing the policy)."""
    model = algo("MlpPolicy", make_vec_env("CartPole-v1", n_envs=8, seed=0), **algo_kwargs(algo, learning_starts=1000))
    model.policy.temperature.fill_(1e-3)
    # With a near-zero temperature the policy is greedy: so are the actions sampled during learning_starts
    obs = model.get_env().reset()
    model._last_obs = obs
    actions, _ = model._sample_action(learning_starts=1000, n_envs=8)
    greedy, _ = model.predict(obs, deterministic=True)
    assert (actions == greedy).all()
    # At a high temperature the 8 envs do not all draw the same action
    model.policy.temperature.fill_(1e6)
    draws = np.stack([model.predict(obs)[0] for _ in range(20)])
    assert any(len(set(row)) > 1 for row in draws)


def test_predict_samples_and_deterministic_takes_the_mode():
    model = BoltzmannDQN("MlpPolicy", "CartPole-v1", seed=0)
    obs = np.array([0.1, -0.2, 0.05, 0.3], dtype=np.float32)
    model.policy.temperature.fill_(1e6)
    sampled = {int(model.predict(obs)[0]) for _ in range(60)}
    assert sampled == {0, 1}
    mode = model.predict(obs, deterministic=True)[0]
    assert all(model.predict(obs, deterministic=True)[0] == mode for _ in range(10))
    q = model.policy.q_values(model.policy.obs_to_tensor(obs)[0])
    assert mode == int(q.argmax())


def test_shaping_follows_the_feedback():
    """A teacher that only likes action 0: once trained, DPS with a high temperature takes action 0 mostly."""
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", teacher=first_action_teacher, feedback_gradient_steps=20, seed=0)
    model.learn(400)
    obs = model.get_env().reset()
    model.policy.temperature.fill_(1e6)
    model.policy.beta.fill_(0.49)
    actions = np.array([model.predict(obs)[0][0] for _ in range(200)])
    assert (actions == 0).mean() > 0.9
    # With beta = 0 the feedback no longer matters: back to a uniform choice
    model.policy.beta.fill_(0.0)
    actions = np.array([model.predict(obs)[0][0] for _ in range(400)])
    assert 0.4 < (actions == 0).mean() < 0.6


def test_tensorboard_scalars(tmp_path, reacher_oracle):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = PolicyShapingDQN("MlpPolicy", SPARSE_REACHER_ID, teacher=reacher_oracle, tensorboard_log=str(tmp_path), **SMALL)
    model.learn(400, tb_log_name="dps")
    runs = list(tmp_path.iterdir())
    assert [run.name for run in runs] == ["dps_1"]
    events = EventAccumulator(str(runs[0]))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    expected = {
        "shaping/temperature",
        "shaping/beta",
        "feedback/labels",
        "feedback/positive_rate",
        "feedback/loss",
        "feedback/teacher_agreement",
        "feedback/ensemble_std",
        "rollout/ep_rew_mean",
        "train/loss",
    }
    assert expected <= tags
    labels = [event.value for event in events.Scalars("feedback/labels")]
    assert labels == sorted(labels) and labels[-1] == 400
    temperatures = [event.value for event in events.Scalars("shaping/temperature")]
    assert temperatures == sorted(temperatures, reverse=True)
