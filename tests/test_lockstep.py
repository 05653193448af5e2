"""The lockstep engine trains K runs as the SB3 classes train one: same schedules, same equations."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_policy_shaping import BoltzmannDQN, PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.common.shaping import (
    attenuation_weight,
    boltzmann_temperature,
    ensemble_mean,
    head_probabilities,
    shaped_action_probs,
    shaping_beta,
)
from sb3_policy_shaping.engine.lockstep import action_logits, check_engine_device, train_in_lockstep
from sb3_policy_shaping.subnormals import flushing_subnormals
from sb3_policy_shaping.teachers import NoisyTeacher, PeriodicTeacher, SparseTeacher

ENV = "DiscreteSparseReacher-v0"
SCHEDULE = dict(learning_starts=100, target_update_interval=200, buffer_size=1000)
FEEDBACK = dict(feedback_stop=300, feedback_train_freq=10, feedback_train_freq_after_stop=50)


def build(cls, seed: int, **kwargs):
    return cls("MlpPolicy", ENV, seed=seed, **SCHEDULE, **({} if cls is BoltzmannDQN else FEEDBACK), **kwargs)


def softmax(logits: np.ndarray) -> np.ndarray:
    weights = np.exp(logits - logits.max(axis=1, keepdims=True))
    return weights / weights.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("cls", [BoltzmannDQN, PolicyShapingDQN, TamerDQN])
def test_the_schedules_are_those_of_learn(cls, reacher_oracle):
    steps = 700
    models = [build(cls, seed) for seed in range(3)]
    teachers = None if cls is BoltzmannDQN else [NoisyTeacher(reacher_oracle, 0.8, seed=seed) for seed in range(3)]
    initial = [p.detach().clone() for p in models[1].q_net.parameters()]
    result = train_in_lockstep(models, steps, teachers)
    reference = build(cls, 0, **({} if cls is BoltzmannDQN else {"teacher": NoisyTeacher(reacher_oracle, 0.8, seed=0)}))
    reference.learn(steps)
    assert result.cumulative_rewards.shape == (3, steps) and np.all(np.diff(result.cumulative_rewards, axis=1) >= 0)
    for model in models:
        # As many Q-network updates, feedback labels and feedback-network updates as learn() makes
        assert model._n_updates == reference._n_updates == (steps - 100) // 4
        assert model.num_timesteps == steps
        if cls is not BoltzmannDQN:
            assert len(model.feedback_buffer) == len(reference.feedback_buffer) == 300
            assert model.policy.feedback_updates.item() == reference.policy.feedback_updates.item() > 0
        # The trained weights are back in the model, which predicts with them
        model.predict(np.zeros(10, dtype=np.float32))
    assert any(not th.equal(a, b) for a, b in zip(initial, models[1].q_net.parameters()))
    # The target network is the online network as it was at the last copy (step 600), not as it is now
    assert any(not th.equal(a, b) for a, b in zip(models[1].q_net.parameters(), models[1].q_net_target.parameters()))


def test_a_label_every_period_steps_as_learn_asks_for_it(reacher_oracle):
    models = [build(PolicyShapingDQN, seed) for seed in range(2)]
    teachers = [PeriodicTeacher(NoisyTeacher(reacher_oracle, 0.8, seed=seed), 10) for seed in range(2)]
    train_in_lockstep(models, 400, teachers)
    reference = build(PolicyShapingDQN, 0, teacher=PeriodicTeacher(NoisyTeacher(reacher_oracle, 0.8, seed=0), 10))
    reference.learn(400)
    # Steps 0, 10, ..., 290 of the 300 of feedback: 30 labels, as many as learn() stores, and as many trainings
    assert len(models[0].feedback_buffer) == len(models[1].feedback_buffer) == len(reference.feedback_buffer) == 30
    assert models[0].policy.feedback_updates.item() == reference.policy.feedback_updates.item()
    # ... recorded with the steps they are about, after 300 steps asked about
    np.testing.assert_array_equal(models[0].feedback_buffer.timesteps[:30], reference.feedback_buffer.timesteps[:30])
    np.testing.assert_array_equal(models[0].feedback_buffer.timesteps[:30], np.arange(0, 300, 10))
    assert models[0].query_schedule.queries == reference.query_schedule.queries == 300
    with pytest.raises(ValueError, match="teachers: the batched engine implements a batch whose teachers label the same"):
        train_in_lockstep([build(PolicyShapingDQN, 0), build(PolicyShapingDQN, 1)], 10, [teachers[0], reacher_oracle])
    with pytest.raises(ValueError, match="teachers: the batched engine implements one teacher per model, labelling"):
        train_in_lockstep([build(PolicyShapingDQN, 0)], 50, [SparseTeacher(reacher_oracle, 0.2, seed=0)])
    with pytest.raises(ValueError, match=r"a teacher abstained \(NaN\)"):
        train_in_lockstep([build(PolicyShapingDQN, 0)], 50, [lambda observations, actions: np.full(len(actions), np.nan)])


def test_runs_are_reproducible_and_seeds_differ(reacher_oracle):
    def run(seeds):
        models = [build(PolicyShapingDQN, seed) for seed in seeds]
        teachers = [NoisyTeacher(reacher_oracle, 1.0, seed=seed) for seed in seeds]
        return train_in_lockstep(models, 400, teachers).cumulative_rewards

    first, again = run([0, 1]), run([0, 1])
    np.testing.assert_array_equal(first, again)
    # A run does not depend on the other runs of its batch
    np.testing.assert_array_equal(run([1, 0])[0], first[1])


def test_unseeded_models_or_a_wrong_number_of_seeds_are_refused():
    models = [build(BoltzmannDQN, 0), build(BoltzmannDQN, 1)]
    models[1].seed = None
    with pytest.raises(ValueError, match="seed: every model of a batch needs its own seed"):
        train_in_lockstep(models, 10)
    with pytest.raises(ValueError, match="seeds: one per model, got 1 for 2 models"):
        train_in_lockstep(models, 10, seeds=[3])
    assert models[0].num_timesteps == 0  # (refused before anything trains)
    train_in_lockstep(models, 10, seeds=[3, 4])


def test_the_action_distributions_are_the_papers_equations():
    rng = np.random.default_rng(0)
    q_values = rng.normal(size=(4, 5)) * 3
    outputs = rng.normal(size=(4, 5, 5)) * 2
    temperatures = [(100.0, 0.05, 25_000.0), (10.0, 0.1, 1000.0), (100.0, 0.05, 25_000.0), (1.0, 0.5, 10.0)]
    attenuations = [0.99999, 0.999, 0.9999, 0.99]
    for t in (0, 150, 5000):
        shaped = softmax(action_logits("dps", q_values, outputs, t, temperatures, attenuations))
        for run in range(4):
            pi_f = ensemble_mean(head_probabilities(outputs[run : run + 1]))
            expected = shaped_action_probs(
                q_values[run : run + 1], pi_f, boltzmann_temperature(t, *temperatures[run]), shaping_beta(t, attenuations[run])
            )
            np.testing.assert_allclose(shaped[run], expected[0], rtol=1e-9, atol=1e-12)
            # Before the ensemble's first training, and for the DQN: the Boltzmann distribution
            boltzmann = softmax(q_values[run : run + 1] / boltzmann_temperature(t, *temperatures[run]))[0]
            np.testing.assert_allclose(
                softmax(action_logits("dps", q_values, None, t, temperatures, attenuations))[run], boltzmann
            )
            np.testing.assert_allclose(softmax(action_logits("dqn", q_values, None, t, temperatures))[run], boltzmann)
            alpha_h = attenuation_weight(t, attenuations[run])
            combined = (1 - alpha_h) * q_values[run] + alpha_h * outputs[run, 0]
            tamer = softmax(action_logits("tamer", q_values, outputs[:, :1], t, temperatures, attenuations))[run]
            np.testing.assert_allclose(tamer, softmax(combined[None] / boltzmann_temperature(t, *temperatures[run]))[0])
    # The shaping is there: with beta = 0.5 (t = 0) pi_F moves the distribution away from the Boltzmann one
    assert not np.allclose(
        softmax(action_logits("dps", q_values, outputs, 0, temperatures, attenuations)),
        softmax(action_logits("dps", q_values, None, 0, temperatures, attenuations)),
    )


def test_what_the_engine_cannot_train_is_refused_before_training(reacher_oracle):
    teacher = [NoisyTeacher(reacher_oracle, 1.0)]
    with pytest.raises(ValueError, match="algorithm: the batched engine implements one algorithm per batch"):
        train_in_lockstep([build(PolicyShapingDQN, 0), build(TamerDQN, 1)], 10, teacher * 2)
    with pytest.raises(ValueError, match="env: the batched engine implements a registered env as registered"):
        train_in_lockstep([BoltzmannDQN("MlpPolicy", gym.make("CartPole-v1", max_episode_steps=100))], 10)
    with pytest.raises(ValueError, match="feedback_query: the batched engine implements 'every_step'"):
        train_in_lockstep([build(PolicyShapingDQN, 0, feedback_query="random", feedback_budget=10)], 10, teacher)
    with pytest.raises(ValueError, match="consistency: the batched engine implements a number in"):
        train_in_lockstep([build(PolicyShapingDQN, 0, consistency="auto")], 10, teacher)
    with pytest.raises(ValueError, match="learning_starts: the batched engine implements one value for every run"):
        train_in_lockstep([build(BoltzmannDQN, 0), BoltzmannDQN("MlpPolicy", ENV, **{**SCHEDULE, "learning_starts": 5})], 10)
    with pytest.raises(ValueError, match=r"teachers: give one teacher per model \(2\)"):
        train_in_lockstep([build(PolicyShapingDQN, 0), build(PolicyShapingDQN, 1)], 10, teacher)
    with pytest.raises(ValueError, match="algorithm: the batched engine implements BoltzmannDQN, PolicyShapingDQN"):
        from sb3_policy_shaping import PolicyShapingQRDQN

        train_in_lockstep([PolicyShapingQRDQN("MlpPolicy", ENV)], 10, teacher)


def test_the_device_is_checked_before_training():
    assert check_engine_device("cpu") == th.device("cpu")
    for bad in ("tpu", "gpu", 3, "meta"):
        with pytest.raises(ValueError, match="device must be 'cpu' or 'cuda'"):
            check_engine_device(bad)
    if th.cuda.is_available():
        assert check_engine_device("cuda").type == "cuda"
    else:
        with pytest.raises(ValueError, match="torch finds no CUDA device"):
            check_engine_device("cuda")
    with pytest.raises(ValueError, match=r"there are \d+ CUDA device|torch finds no CUDA device"):
        check_engine_device("cuda:99")
    model = build(BoltzmannDQN, 0)
    initial = [p.detach().clone() for p in model.q_net.parameters()]
    with pytest.raises(ValueError, match="device must be"):
        train_in_lockstep([model], 200, device="tpu")
    assert all(th.equal(a, b) for a, b in zip(initial, model.q_net.parameters())) and model.num_timesteps == 0
    # On the CPU named as such, as by default
    named, default = [build(BoltzmannDQN, 0)], [build(BoltzmannDQN, 0)]
    train_in_lockstep(named, 300, device="cpu")
    train_in_lockstep(default, 300)
    assert named[0]._n_updates > 0 and all(
        th.equal(a, b) for a, b in zip(named[0].q_net.parameters(), default[0].q_net.parameters())
    )


@pytest.mark.parametrize("before", [False, True])
def test_subnormals_are_flushed_while_a_batch_trains_and_the_setting_is_put_back(before):
    seen = []

    def probe_teacher(observations, actions):
        # (asked about every step of the feedback period, from inside the batch's training)
        seen.append(flushing_subnormals())
        return np.ones(len(actions), dtype=np.float32)

    th.set_flush_denormal(before)
    try:
        assert flushing_subnormals() is before
        train_in_lockstep([build(PolicyShapingDQN, 0)], 320, [probe_teacher])
        assert len(seen) == 300 and all(seen) and flushing_subnormals() is before
    finally:
        th.set_flush_denormal(False)


def test_the_target_network_is_copied_every_target_update_interval_steps():
    # Copied at step 600 (interval 200), before that step's training: the target network of a run of 650 steps is
    # the online network of the same run stopped after 599 steps (runs are reproducible, whatever their length)
    long_run, short_run = [build(BoltzmannDQN, 3)], [build(BoltzmannDQN, 3)]
    train_in_lockstep(long_run, 650)
    train_in_lockstep(short_run, 599)
    for target, online in zip(long_run[0].q_net_target.parameters(), short_run[0].q_net.parameters()):
        th.testing.assert_close(target, online, rtol=0, atol=0)
    assert any(not th.equal(a, b) for a, b in zip(long_run[0].q_net.parameters(), long_run[0].q_net_target.parameters()))
