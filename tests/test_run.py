"""Smoke tests in the style of sb3-contrib: every kind of environment, wrapper and option DQN supports."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv, SimpleMultiObsEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecFrameStack, VecNormalize

from sb3_policy_shaping import SPARSE_REACHER_ID, BoltzmannDQN, BoltzmannQRDQN, PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN
from sb3_policy_shaping.common.boltzmann import fused_adam_supported
from sb3_policy_shaping.common.feedback import FeedbackMixin

from .conftest import first_action_teacher

ALGORITHMS = [BoltzmannDQN, PolicyShapingDQN, TamerDQN, BoltzmannQRDQN, PolicyShapingQRDQN]
FEEDBACK_ALGORITHMS = [PolicyShapingDQN, TamerDQN, PolicyShapingQRDQN]
SMALL = dict(learning_starts=20, buffer_size=1000, batch_size=16, target_update_interval=50, seed=0)


def q_network(model):
    return model.policy.quantile_net if isinstance(model, BoltzmannQRDQN) else model.policy.q_net


def algo_kwargs(algo, teacher=first_action_teacher, **kwargs):
    if issubclass(algo, FeedbackMixin):
        kwargs.update(teacher=teacher, feedback_batch_size=16)
    if issubclass(algo, BoltzmannQRDQN):
        kwargs.setdefault("policy_kwargs", dict(n_quantiles=10))
    return {**SMALL, **kwargs}


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_sparse_reacher(algo):
    model = algo("MlpPolicy", SPARSE_REACHER_ID, **algo_kwargs(algo))
    model.learn(200)
    assert model.num_timesteps == 200


@pytest.mark.parametrize("algo", FEEDBACK_ALGORITHMS)
def test_default_call_without_teacher_runs(algo):
    model = algo("MlpPolicy", "CartPole-v1")
    model.learn(150)
    assert not model.policy.has_feedback


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_image_observations(algo):
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=True)
    model = algo("CnnPolicy", env, **algo_kwargs(algo, buffer_size=200))
    model.learn(60)
    # The Q-network sees the (channel-first) images through a CNN; the replay buffer holds the 60 of them
    assert type(q_network(model).features_extractor).__name__ == "NatureCNN"
    assert model.replay_buffer.pos == 60 and model.replay_buffer.observations.shape[1:] == (1, 1, 36, 36)
    if issubclass(algo, FeedbackMixin):
        # The feedback network learns from pixels with its own CNN
        extractor = model.policy.feedback_net.features_extractor
        assert type(extractor).__name__ == "NatureCNN"
        assert all(extractor is not module for module in model.policy.children())
        assert model.policy.has_feedback


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_dict_observations(algo):
    env = SimpleMultiObsEnv(random_start=True)
    model = algo("MultiInputPolicy", env, **algo_kwargs(algo, buffer_size=200))
    model.learn(60)
    # One extractor per key for the Q-network, and a dict replay buffer with every key
    assert type(q_network(model).features_extractor).__name__ == "CombinedExtractor"
    assert set(model.replay_buffer.observations) == set(env.observation_space.spaces) and model.replay_buffer.pos == 60
    if issubclass(algo, FeedbackMixin):
        assert type(model.policy.feedback_net.features_extractor).__name__ == "CombinedExtractor"
        assert len(model.feedback_buffer) == 60


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_vec_normalize_and_n_steps(algo):
    env = VecNormalize(make_vec_env("CartPole-v1", n_envs=2, seed=0))
    model = algo("MlpPolicy", env, **algo_kwargs(algo, n_steps=3))
    raw = []

    class RawObs(BaseCallback):
        def _on_step(self) -> bool:
            raw.append(self.model._last_original_obs.copy())  # the observation the action was taken in
            return True

    model.learn(120, callback=RawObs())
    # n-step returns: the replay buffer computes 3-step targets
    assert isinstance(model.replay_buffer, NStepReplayBuffer) and model.replay_buffer.n_steps == 3
    # The replay buffer keeps the raw observations, which are not the normalised ones the policy sees
    raw = np.stack(raw)
    assert np.array_equal(model.replay_buffer.observations[:60], raw)
    assert not np.allclose(env.normalize_obs(raw), raw, atol=0.1)
    if issubclass(algo, FeedbackMixin):
        # So does the feedback buffer
        assert np.array_equal(model.feedback_buffer.observations[: len(model.feedback_buffer)], raw.reshape(120, 4))
        assert model.train_feedback() is not None


@pytest.mark.parametrize("algo", FEEDBACK_ALGORITHMS)
def test_subproc_vec_env(algo):
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    model = algo("MlpPolicy", env, **algo_kwargs(algo))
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
    before = model.num_timesteps
    env = DummyVecEnv([lambda: Monitor(gym.make("CartPole-v1"))])
    model.set_env(env)
    model.learn(50, reset_num_timesteps=False)
    # Learning went on in the new environment (to a multiple of train_freq = 4)
    assert model.get_env() is env and env.envs[0].get_total_steps() == model.num_timesteps - before >= 50
    # evaluate_policy plays the greedy policy: the episodes of a greedy rollout by hand from the same seed
    env.seed(7)
    episode_rewards, _ = evaluate_policy(model, env, n_eval_episodes=3, return_episode_rewards=True)
    env.seed(7)
    obs, by_hand, episode_reward = env.reset(), [], 0.0
    while len(by_hand) < 3:
        obs, reward, done, _ = env.step(model.predict(obs, deterministic=True)[0])
        episode_reward += float(reward[0])
        if done[0]:
            by_hand, episode_reward = [*by_hand, episode_reward], 0.0
    assert episode_rewards == by_hand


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


COMMON_SCALARS = {
    "shaping/temperature",
    "feedback/labels",
    "feedback/positive_rate",
    "feedback/loss",
    "feedback/teacher_agreement",
    "rollout/ep_rew_mean",
    "train/loss",
}
SCALARS = {
    PolicyShapingDQN: {"shaping/beta", "feedback/ensemble_std"},
    PolicyShapingQRDQN: {"shaping/beta", "feedback/ensemble_std"},
    TamerDQN: {"tamer/alpha_h"},
}


@pytest.mark.parametrize("algo", FEEDBACK_ALGORITHMS)
def test_tensorboard_scalars(tmp_path, reacher_oracle, algo):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = algo("MlpPolicy", SPARSE_REACHER_ID, tensorboard_log=str(tmp_path), **algo_kwargs(algo, teacher=reacher_oracle))
    model.learn(400, tb_log_name="run")
    runs = list(tmp_path.iterdir())
    assert [run.name for run in runs] == ["run_1"]
    events = EventAccumulator(str(runs[0]))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert COMMON_SCALARS | SCALARS[algo] <= tags
    labels = [event.value for event in events.Scalars("feedback/labels")]
    assert labels == sorted(labels) and labels[-1] == 400
    temperatures = [event.value for event in events.Scalars("shaping/temperature")]
    assert temperatures == sorted(temperatures, reverse=True)


def test_tamer_alpha_schedule_and_human_reward():
    """alpha_h = attenuation^t, alpha_q = 1 - alpha_h; H is regressed to +1 / -1 on the labelled actions."""
    model = TamerDQN("MlpPolicy", "CartPole-v1", teacher=first_action_teacher, attenuation=0.999, feedback_stop=300, **SMALL)
    model.learn(400)
    assert model.policy.alpha_h.item() == pytest.approx(0.999**400)
    obs = th.as_tensor(model.feedback_buffer.observations[:300])
    with th.no_grad():
        human_reward = model.policy.human_reward(obs).numpy()
    # The teacher likes action 0 only: H(s, 0) near +1, H(s, 1) near -1 on the states it labelled
    assert np.mean(np.abs(human_reward[:, 0] - 1.0)) < 0.25
    assert np.mean(np.abs(human_reward[:, 1] + 1.0)) < 0.25
    # The policy's logits are Boltzmann over alpha_q Q + alpha_h H
    q = model.policy.q_values(obs).detach().numpy()
    alpha_h, temperature = model.policy.alpha_h.item(), model.policy.temperature.item()
    combined = ((1 - alpha_h) * q + alpha_h * human_reward) / temperature
    expected = combined - combined.max(axis=1, keepdims=True)
    assert np.allclose(model.policy.action_logits(obs), expected, atol=1e-4)


def test_qrdqn_q_values_are_the_mean_of_the_quantiles():
    model = PolicyShapingQRDQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(n_quantiles=7), **SMALL)
    model.learn(60)
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32))
    with th.no_grad():
        quantiles = model.policy.quantile_net(obs)
    assert quantiles.shape == (5, 7, 2)
    assert np.allclose(model.policy.q_values_numpy(obs), quantiles.mean(dim=1).numpy(), atol=1e-5)


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_default_adam_is_fused_unless_chosen(algo):
    model = algo("MlpPolicy", "CartPole-v1", **algo_kwargs(algo))
    optimizer = model.policy.optimizer
    assert isinstance(optimizer, th.optim.Adam)
    assert bool(optimizer.defaults["fused"]) == fused_adam_supported(th.device("cpu"))
    # The optimizer still covers exactly the online network's parameters, with the learning rate
    q_params = {id(p) for group in optimizer.param_groups for p in group["params"]}
    online = model.policy.quantile_net if issubclass(algo, BoltzmannQRDQN) else model.policy.q_net
    assert q_params == {id(p) for p in online.parameters()}
    assert optimizer.param_groups[0]["lr"] == pytest.approx(model.learning_rate)
    # A choice in optimizer_kwargs (or another optimizer class) is left alone
    # (QR-DQN replaces optimizer_kwargs by its own unless optimizer_class is given too)
    policy_kwargs = dict(optimizer_class=th.optim.Adam, optimizer_kwargs=dict(foreach=False, weight_decay=0.1))
    if issubclass(algo, BoltzmannQRDQN):
        policy_kwargs["n_quantiles"] = 10
    chosen = algo("MlpPolicy", "CartPole-v1", **{**algo_kwargs(algo), "policy_kwargs": policy_kwargs}).policy.optimizer
    assert not chosen.defaults["fused"] and chosen.defaults["foreach"] is False and chosen.defaults["weight_decay"] == 0.1
    policy_kwargs = dict(optimizer_class=th.optim.SGD, **(dict(n_quantiles=10) if issubclass(algo, BoltzmannQRDQN) else {}))
    sgd = algo("MlpPolicy", "CartPole-v1", **{**algo_kwargs(algo), "policy_kwargs": policy_kwargs}).policy.optimizer
    assert isinstance(sgd, th.optim.SGD)


class _CustomTrain(th.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.calls: list[bool] = []
        self.inner = th.nn.Dropout(0.5)

    def train(self, mode: bool = True):  # type: ignore[override]
        self.calls.append(mode)
        return super().train(mode)


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_set_training_mode_sets_every_module(algo):
    policy = algo("MlpPolicy", "CartPole-v1", **algo_kwargs(algo)).policy
    policy.extra = _CustomTrain()
    for mode in (True, False, True, False):
        policy.set_training_mode(mode)
        assert all(module.training is mode for module in policy.modules())
    assert policy.extra.calls == [True, False, True, False]
