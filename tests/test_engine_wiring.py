"""
The batched engine's wiring, end to end: ``train_in_lockstep`` trains each run as its SB3 class's ``learn()`` does.

One run, and a batch of three runs with settings of their own, train through both engines on the same random draws:
``learn()`` draws its Boltzmann actions, replay minibatches and feedback minibatches from the engine's generators of
the run (``run_generator``), and the teachers' label noise, the heads' bootstrap views, the initial weights and the
environment are the same by their seeds. Every setting the engine reads and lets vary has a value other than its
default (the shared ones alike in a batch, the per-run ones different from run to run). Then the Q-networks, the
target networks, the feedback networks and their observation statistics, the feedback buffers and the cumulative
rewards must agree.

Floating point: both engines compute in float64 (``policy.double()``, SB3's float32 minibatches and observations
kept in float64), where they agree to about 1e-14 relative after these runs, so a near-tie in sampling that rounding
could tip (and send the trajectories apart) has a probability of about 1e-9 a test, while a wiring slip moves the
weights by 1e-3 or more: the comparison at 1e-6 relative holds on any CPU's rounding and fails every slip.
"""

from unittest import mock

import numpy as np
import pytest
import torch as th
from stable_baselines3.common import policies as sb3_policies

from sb3_policy_shaping import BoltzmannDQN, PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.engine.lockstep import ACTING_DRAWS, LABEL_DRAWS, REPLAY_DRAWS, run_generator, train_in_lockstep
from sb3_policy_shaping.experiments.monitoring import RewardCurveCallback
from sb3_policy_shaping.teachers import NoisyTeacher, PeriodicTeacher

ENV = "DiscreteSparseReacher-v0"
STEPS = 1800  # (a multiple of train_freq: learn() ends with a whole rollout)
RTOL = 1e-6

#: The settings a batch shares, none at its default: the replay buffer (smaller than the run: it wraps around) and
#: the Double DQN's schedule
SHARED = dict(
    buffer_size=1000,
    learning_starts=150,
    batch_size=24,
    train_freq=3,
    gradient_steps=2,
    target_update_interval=250,
    policy_kwargs=dict(net_arch=[32, 32]),
)
#: ... and the feedback network's schedule (feedback stops half-way: both schedules are seen)
FEEDBACK = dict(
    feedback_stop=900,
    feedback_batch_size=20,
    feedback_gradient_steps=3,
    feedback_gradient_steps_after_stop=2,
    feedback_train_freq=7,
    feedback_train_freq_after_stop=23,
    feedback_net_arch=[32],
)
ALGORITHM_SETTINGS = {
    # (DPS standardises the labelled observations, as by default; TAMER does not)
    PolicyShapingDQN: dict(n_feedback_heads=3),
    TamerDQN: dict(feedback_normalize_observations=False),
    BoltzmannDQN: {},
}
#: Each run's own settings, none at its default and each different from run to run (gradient clipping at work, a
#: temperature and a beta that move over the run, a teacher that errs and a consistency below 1)
RUNS = [
    dict(
        seed=3,
        learning_rate=5e-4,
        gamma=0.95,
        max_grad_norm=0.3,
        temperature_initial=5.0,
        temperature_final=0.2,
        temperature_decay=800.0,
        attenuation=0.999,
        feedback_learning_rate=3e-3,
        feedback_l2=3e-4,
        consistency=0.8,
        feedback_bootstrap=0.7,
        correctness=0.8,
    ),
    dict(
        seed=11,
        learning_rate=2e-4,
        gamma=0.9,
        max_grad_norm=1.0,
        temperature_initial=2.0,
        temperature_final=0.1,
        temperature_decay=1500.0,
        attenuation=0.9985,
        feedback_learning_rate=1e-3,
        feedback_l2=3e-5,
        consistency=0.7,
        feedback_bootstrap=1.0,
        correctness=0.7,
    ),
    dict(
        seed=7,
        learning_rate=1e-3,
        gamma=0.97,
        max_grad_norm=0.1,
        temperature_initial=10.0,
        temperature_final=0.3,
        temperature_decay=500.0,
        attenuation=0.9995,
        feedback_learning_rate=8e-3,
        feedback_l2=1e-3,
        consistency=0.9,
        feedback_bootstrap=0.5,
        correctness=0.9,
    ),
]
FEEDBACK_ONLY = ("attenuation", "feedback_learning_rate", "feedback_l2")
DPS_ONLY = ("consistency", "feedback_bootstrap")


def teacher_of(cls, run: dict, oracle):
    """The run's teacher (TAMER's labels one step in two: the engine's periodic path)."""
    noisy = NoisyTeacher(oracle, run["correctness"], seed=run["seed"] + 100)
    return PeriodicTeacher(noisy, 2) if cls is TamerDQN else noisy


def build(cls, run: dict, oracle=None, env: str = ENV):
    """A float64 model of ``run`` on ``env`` (with its teacher, for learn(), where ``oracle`` is given)."""
    dropped = {"correctness", *(() if cls is PolicyShapingDQN else DPS_ONLY), *(FEEDBACK_ONLY if cls is BoltzmannDQN else ())}
    kwargs = {key: value for key, value in run.items() if key not in dropped}
    if cls is not BoltzmannDQN:
        kwargs.update(FEEDBACK)
        if oracle is not None:
            kwargs["teacher"] = teacher_of(cls, run, oracle)
    model = cls("MlpPolicy", env, **SHARED, **ALGORITHM_SETTINGS[cls], **kwargs)
    model.policy.double()
    return model


def integers(generator: np.random.Generator, size: int, high: int) -> np.ndarray:
    """``size`` integers uniform in [0, high), as the engine makes them from its uniform draws."""
    return np.minimum((generator.random(size) * high).astype(np.int64), high - 1)


class RewardLog(RewardCurveCallback):
    """(the cumulative rewards and episode returns of a run, as a sweep records them)"""


def learn_on_the_engines_draws(model, steps: int) -> tuple[np.ndarray, dict[str, int]]:
    """
    ``model.learn(steps)`` with its random choices drawn from the engine's generators of its run, in float64; the
    cumulative reward at every step, and how many draws of each kind it made.
    """
    seed = model.seed
    acting, replay, labels = (run_generator(seed, use) for use in (ACTING_DRAWS, REPLAY_DRAWS, LABEL_DRAWS))
    counts = {"acting": 0, "replay": 0, "labels": 0}
    replay_buffer = model.replay_buffer

    def sample_replay(batch_size, env=None):
        counts["replay"] += 1
        upper = replay_buffer.buffer_size if replay_buffer.full else replay_buffer.pos
        batch = replay_buffer._get_samples(integers(replay, batch_size, upper), env)
        return batch._replace(
            observations=batch.observations.double(),
            next_observations=batch.next_observations.double(),
            rewards=batch.rewards.double(),
            dones=batch.dones.double(),
        )

    replay_buffer.sample = sample_replay
    if hasattr(model, "feedback_buffer"):
        feedback_buffer = model.feedback_buffer

        def sample_labels(batch_size, env=None):
            counts["labels"] += 1
            batch = feedback_buffer._get_samples(integers(labels, batch_size, feedback_buffer.size), env)
            return batch._replace(observations=batch.observations.double(), labels=batch.labels.double())

        feedback_buffer.sample = sample_labels

    def acting_draws(size=None):
        # (the Boltzmann policy's inverse-transform sampling draws from NumPy's global generator)
        counts["acting"] += 1
        return acting.random(size)

    preprocess = sb3_policies.preprocess_obs

    def keep_float64(obs, observation_space, normalize_images=True):
        # (SB3 casts Box observations to float32 before the networks)
        if isinstance(obs, th.Tensor) and obs.dtype == th.float64:
            return obs
        return preprocess(obs, observation_space, normalize_images)

    log = RewardLog()
    with mock.patch.object(np.random, "random", acting_draws), mock.patch.object(sb3_policies, "preprocess_obs", keep_float64):
        model.learn(steps, callback=log)
    model.episode_returns_seen = (log.episode_returns, log.episode_ends)
    return np.cumsum(log.rewards), counts


def flat(parameters) -> np.ndarray:
    return np.concatenate([p.detach().cpu().numpy().ravel() for p in parameters])


def assert_close(actual: np.ndarray, expected: np.ndarray, what: str) -> None:
    """Equal to ``RTOL`` of the largest magnitude (rounding apart, a weight near zero has nothing of its own)."""
    error = np.abs(actual - expected).max()
    assert error <= RTOL * np.abs(expected).max(), f"{what}: the engine differs from learn() by {error:.3g}"


def assert_same_run(
    engine_model, sb3_model, engine_rewards: np.ndarray, sb3_rewards: np.ndarray, run: int, episodes=None
) -> None:
    where = f"run {run} ({type(sb3_model).__name__}, seed {sb3_model.seed})"
    np.testing.assert_allclose(engine_rewards, sb3_rewards, atol=1e-9, err_msg=f"{where}: cumulative rewards")
    if episodes is not None:  # (the episodes that ended: their returns, and when)
        np.testing.assert_allclose(episodes[0], sb3_model.episode_returns_seen[0], atol=1e-9, err_msg=where)
        assert episodes[1] == sb3_model.episode_returns_seen[1], where
    assert engine_model._n_updates == sb3_model._n_updates, where
    for name in ("q_net", "q_net_target"):
        assert_close(
            flat(getattr(engine_model, name).parameters()), flat(getattr(sb3_model, name).parameters()), f"{where}: {name}"
        )
    if not hasattr(sb3_model, "feedback_buffer"):
        return
    engine_net, sb3_net = engine_model.policy.feedback_net, sb3_model.policy.feedback_net
    assert_close(flat(engine_net.parameters()), flat(sb3_net.parameters()), f"{where}: feedback network")
    if sb3_net.observation_normalizer is not None:
        for name in ("mean", "std"):
            assert_close(
                getattr(engine_net.observation_normalizer, name).numpy(),
                getattr(sb3_net.observation_normalizer, name).numpy(),
                f"{where}: the feedback network's observation {name}",
            )
    assert engine_model.policy.feedback_updates.item() == sb3_model.policy.feedback_updates.item(), where
    engine_buffer, sb3_buffer = engine_model.feedback_buffer, sb3_model.feedback_buffer
    n = len(sb3_buffer)
    assert len(engine_buffer) == n > 0, where
    for name in ("observations", "actions", "labels", "timesteps"):
        np.testing.assert_array_equal(
            getattr(engine_buffer, name)[:n], getattr(sb3_buffer, name)[:n], err_msg=f"{where}: the labels' {name}"
        )


@pytest.mark.parametrize("env", [ENV, "CartPole-v1"])  # (the Reacher in one MuJoCo model; another env in copies)
@pytest.mark.parametrize("cls", [PolicyShapingDQN, TamerDQN, BoltzmannDQN])
def test_the_engine_trains_each_run_as_learn_does_on_the_same_draws(cls, env, reacher_oracle):
    from sb3_policy_shaping.teachers.oracles import load_bundled_oracle

    oracle = reacher_oracle if env == ENV else load_bundled_oracle(env)
    references = []
    for run in RUNS:
        model = build(cls, run, oracle, env)
        rewards, counts = learn_on_the_engines_draws(model, STEPS)
        # Every random choice of learn() came from the engine's draws: one acting draw a step, one replay
        # minibatch a gradient step, one feedback minibatch a feedback gradient step
        assert counts["acting"] == STEPS and counts["replay"] == model._n_updates > 0
        if cls is not BoltzmannDQN:
            assert counts["labels"] == model.policy.feedback_updates.item() > 0
        references.append((model, rewards))

    def teachers(runs):
        return None if cls is BoltzmannDQN else [teacher_of(cls, run, oracle) for run in runs]

    # One run alone, then the three in one batch, each run as learn() trained it
    single = build(cls, RUNS[0], env=env)
    result = train_in_lockstep([single], STEPS, teachers(RUNS[:1]))
    episodes = (result.episode_returns[0], result.episode_ends[0])
    assert_same_run(single, references[0][0], result.cumulative_rewards[0], references[0][1], 0, episodes)
    batch = [build(cls, run, env=env) for run in RUNS]
    result = train_in_lockstep(batch, STEPS, teachers(RUNS))
    for run, (model, (reference, rewards)) in enumerate(zip(batch, references)):
        episodes = (result.episode_returns[run], result.episode_ends[run])
        assert_same_run(model, reference, result.cumulative_rewards[run], rewards, run, episodes)
