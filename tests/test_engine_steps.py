"""The batched engine's gradient steps are those of the SB3 classes, run by run."""

import numpy as np
import pytest
import torch as th

from sb3_policy_shaping import BoltzmannDQN, PolicyShapingDQN, TamerDQN
from sb3_policy_shaping.common.bootstrap import bootstrap_weights
from sb3_policy_shaping.common.feedback_buffer import FeedbackSamples
from sb3_policy_shaping.engine import (
    StackedAdam,
    StackedEnsemble,
    StackedMLP,
    clip_grad_norm_per_run,
    double_dqn_losses,
    feedback_losses,
    human_reward_losses,
)

ENV = "DiscreteSparseReacher-v0"


def q_network() -> th.nn.Sequential:
    return th.nn.Sequential(th.nn.Linear(10, 64), th.nn.ReLU(), th.nn.Linear(64, 64), th.nn.ReLU(), th.nn.Linear(64, 5))


def test_stacked_mlp_runs_each_run_through_its_own_weights():
    mlp = StackedMLP(3, [10, 64, 64, 5], generator=th.Generator().manual_seed(0))
    modules = [
        th.nn.Sequential(th.nn.Linear(10, 64), th.nn.ReLU(), th.nn.Linear(64, 64), th.nn.ReLU(), th.nn.Linear(64, 5))
        for _ in range(3)
    ]
    for run, module in enumerate(modules):
        mlp.load_run(run, module)
    x = th.randn(3, 7, 10)
    expected = th.stack([module(x[run]) for run, module in enumerate(modules)])
    th.testing.assert_close(mlp(x), expected, rtol=1e-6, atol=1e-6)
    # Initialised as nn.Linear: weights within +- 1 / sqrt(fan_in), different for each run
    assert mlp.weights[0].abs().max() <= 1 / np.sqrt(10) and not th.equal(mlp.weights[0][0], mlp.weights[0][1])
    target = q_network()
    mlp.store_run(2, target)
    th.testing.assert_close(target(x[2]), expected[2], rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="module: expected linear layers of sizes"):
        mlp.load_run(0, th.nn.Linear(10, 5))


def test_per_run_clipping_and_adam_are_those_of_torch():
    th.manual_seed(0)
    stacked = [th.nn.Parameter(th.randn(3, 4, 5)), th.nn.Parameter(th.randn(3, 1, 5))]
    singles = [[th.nn.Parameter(p[run].clone()) for p in stacked] for run in range(3)]
    lr, weight_decay, max_norm = th.tensor([1e-2, 1e-3, 5e-2]), th.tensor([0.0, 2e-4, 1e-2]), th.tensor([0.5, 100.0, 1.0])
    optimizer = StackedAdam(stacked, lr, weight_decay)
    optimizers = [th.optim.Adam(singles[run], lr=float(lr[run]), weight_decay=float(weight_decay[run])) for run in range(3)]
    for _ in range(4):
        grads = [th.randn_like(p) for p in stacked]
        for p, g in zip(stacked, grads):
            p.grad = g.clone()
        clip_grad_norm_per_run(stacked, max_norm)
        optimizer.step()
        for run in range(3):
            for p, g in zip(singles[run], grads):
                p.grad = g[run].clone()
            th.nn.utils.clip_grad_norm_(singles[run], float(max_norm[run]))
            optimizers[run].step()
    for run in range(3):
        for p, single in zip(stacked, singles[run]):
            th.testing.assert_close(p[run].detach(), single.detach(), rtol=1e-6, atol=1e-7)


def filled_dqn(seed: int, max_grad_norm: float) -> BoltzmannDQN:
    model = BoltzmannDQN(
        "MlpPolicy", ENV, seed=seed, learning_starts=10**6, max_grad_norm=max_grad_norm, gamma=0.9 + 0.03 * seed
    )
    model.learn(300)  # transitions in the replay buffer, no training yet
    return model


def test_one_double_dqn_step_equals_boltzmann_dqn_train():
    models = [filled_dqn(seed, max_grad_norm) for seed, max_grad_norm in enumerate([10.0, 0.05, 1.0])]
    q_net = StackedMLP(3, [10, 64, 64, 5])
    q_net_target = StackedMLP(3, [10, 64, 64, 5])
    for run, model in enumerate(models):
        q_net.load_run(run, model.q_net.q_net)
        # A target network that differs from the online one (as it does between target updates)
        with th.no_grad():
            for parameter in model.q_net_target.parameters():
                parameter.add_(0.05 * th.randn_like(parameter))
        q_net_target.load_run(run, model.q_net_target.q_net)
    optimizer = StackedAdam(list(q_net.parameters()), th.full((3,), 1e-4))
    gamma = th.tensor([model.gamma for model in models], dtype=th.float32)
    max_norm = th.tensor([model.max_grad_norm for model in models], dtype=th.float32)
    for _ in range(3):  # three steps: Adam's running averages too
        batches = [model.replay_buffer.sample(32) for model in models]
        for model, batch in zip(models, batches):
            model.replay_buffer.sample = lambda *args, batch=batch, **kwargs: batch
            model.train(gradient_steps=1, batch_size=32)

        def stack(name: str) -> th.Tensor:
            return th.stack([getattr(batch, name).float() for batch in batches])  # noqa: B023

        losses = double_dqn_losses(
            q_net,
            q_net_target,
            stack("observations"),
            stack("actions"),
            stack("rewards"),
            stack("next_observations"),
            stack("dones"),
            gamma,
        )
        optimizer.zero_grad()
        losses.sum().backward()
        norms = clip_grad_norm_per_run(list(q_net.parameters()), max_norm)
        optimizer.step()
        for run, model in enumerate(models):
            for stacked, layer in zip(q_net.weights, StackedMLP.linear_layers(model.q_net.q_net)):
                th.testing.assert_close(stacked[run].detach(), layer.weight.detach().T, rtol=1e-5, atol=1e-6)
    # The small max_grad_norm of run 1 did clip (so the test sees the clipping)
    assert norms[1] > 0.05


def stacked_feedback_networks(models: list, n_heads: int, seed: int) -> tuple[StackedEnsemble, StackedAdam]:
    """Random labels in each model's feedback buffer, and the models' feedback networks stacked, with their Adam."""
    rng = np.random.default_rng(seed)
    ensemble = StackedEnsemble(len(models), 10, [64, 64], n_heads, 5)
    n_labels = 600
    for run, model in enumerate(models):
        observations = rng.normal(size=(n_labels, 10)).astype(np.float32) * rng.uniform(0.1, 3.0, size=10).astype(np.float32)
        actions = rng.integers(0, 5, n_labels)
        labels = (rng.random(n_labels) < 0.4).astype(np.float32)
        model.feedback_buffer.add(observations, actions, labels, np.arange(n_labels))
        ensemble.mlp.load_run(run, th.nn.Sequential(*model.policy.feedback_net._layers[1:-1]))
        ensemble.set_statistics(run, observations)
    optimizer = StackedAdam(
        list(ensemble.parameters()),
        th.tensor([m.policy.feedback_learning_rate for m in models]),
        th.tensor([2.0 * m.policy.feedback_l2 for m in models]),
    )
    return ensemble, optimizer


def train_each_on_a_new_batch(models: list) -> list[FeedbackSamples]:
    """One gradient step of each model's train_feedback on a minibatch of its buffer; the minibatches."""
    batches: list[FeedbackSamples] = []
    for model in models:
        batch = model.feedback_buffer.sample(256)
        batches.append(batch)
        model.feedback_buffer.sample = lambda *args, batch=batch, **kwargs: batch
        model.train_feedback(gradient_steps=1)
    return batches


def assert_same_feedback_weights(ensemble: StackedEnsemble, models: list) -> None:
    for run, model in enumerate(models):
        layers = StackedMLP.linear_layers(th.nn.Sequential(*model.policy.feedback_net._layers))
        for stacked, layer in zip(ensemble.mlp.weights, layers):
            th.testing.assert_close(stacked[run].detach(), layer.weight.detach().T, rtol=1e-5, atol=1e-6)


def test_feedback_ensemble_steps_equal_policy_shaping_train_feedback():
    settings = [dict(consistency=0.75, feedback_bootstrap=0.5), dict(consistency=1.0, feedback_bootstrap=1.0)]
    models = [PolicyShapingDQN("MlpPolicy", ENV, seed=seed, **kwargs) for seed, kwargs in enumerate(settings)]
    ensemble, optimizer = stacked_feedback_networks(models, n_heads=5, seed=0)
    for _ in range(3):
        batches = train_each_on_a_new_batch(models)
        weights = th.stack(
            [
                th.as_tensor(bootstrap_weights(batch.indices, 5, model.feedback_bootstrap, model.bootstrap_seed))
                for model, batch in zip(models, batches)
            ]
        )
        losses = feedback_losses(
            ensemble,
            th.stack([batch.observations for batch in batches]),
            th.stack([batch.actions for batch in batches]),
            th.stack([batch.labels for batch in batches]),
            th.tensor([model.consistency for model in models]).view(-1, 1, 1),
            weights,
        )
        optimizer.zero_grad()
        losses.sum().backward()
        optimizer.step()
        assert_same_feedback_weights(ensemble, models)
    # The two runs' heads did train on different views: run 0's weights are not those of the same steps without
    # the views (so the test sees the weights of the bootstrap)
    assert (weights[0] == 0).any() and (weights[1] == 1).all()


def test_human_reward_steps_equal_tamer_dqn_train_feedback():
    models = [TamerDQN("MlpPolicy", ENV, seed=seed, feedback_learning_rate=lr) for seed, lr in enumerate((1e-3, 3e-4))]
    ensemble, optimizer = stacked_feedback_networks(models, n_heads=1, seed=1)
    initial = ensemble.mlp.weights[0].detach().clone()
    for _ in range(3):
        batches = train_each_on_a_new_batch(models)
        losses = human_reward_losses(
            ensemble,
            th.stack([batch.observations for batch in batches]),
            th.stack([batch.actions for batch in batches]),
            th.stack([batch.labels for batch in batches]),
        )
        optimizer.zero_grad()
        losses.sum().backward()
        optimizer.step()
        assert_same_feedback_weights(ensemble, models)
    # The weights did move: the comparison is not of untouched weights
    assert not th.allclose(ensemble.mlp.weights[0].detach(), initial)
