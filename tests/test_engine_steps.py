"""The batched engine's gradient steps are those of the SB3 classes, run by run."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common import policies as sb3_policies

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
    f64 = dict(dtype=th.float64)  # (see assert_same_updates)
    stacked = [th.nn.Parameter(th.randn(3, 4, 5, **f64)), th.nn.Parameter(th.randn(3, 1, 5, **f64))]
    singles = [[th.nn.Parameter(p[run].clone()) for p in stacked] for run in range(3)]
    lr = th.tensor([1e-2, 1e-3, 5e-2], **f64)
    weight_decay, max_norm = th.tensor([0.0, 2e-4, 1e-2], **f64), th.tensor([0.5, 100.0, 1.0], **f64)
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
            th.testing.assert_close(p[run].detach(), single.detach(), rtol=0, atol=1e-6 * float(lr[run]))


def own_parameters(module: th.nn.Module) -> list[th.Tensor]:
    """The weights and biases of a network's linear layers."""
    layers = StackedMLP.linear_layers(module)
    return [*(layer.weight.detach() for layer in layers), *(layer.bias.detach() for layer in layers)]


def stacked_parameters(mlp: StackedMLP, run: int) -> list[th.Tensor]:
    """Run ``run``'s weights and biases in a stacked network, shaped as its own network's (``own_parameters``)."""
    return [*(weight[run].detach().T for weight in mlp.weights), *(bias[run].detach().reshape(-1) for bias in mlp.biases)]


def assert_same_updates(mlp: StackedMLP, networks: list[th.nn.Module], initial: list[list[th.Tensor]], lrs) -> None:
    """
    Every weight and bias of each run moved from ``initial`` (its own network's, before training) by the same
    amount in the stacked network as in its own, to a millionth of its learning rate: Adam moves a parameter by up
    to about the learning rate a step, float64's rounding by some 1e-12 of it, and a real difference (another
    learning rate, sample or label) by far more. (In float32 the rounding of a gradient near Adam's epsilon changes
    that parameter's first step by a fraction of the learning rate that depends on the CPU's kernels.)
    """
    for run, (network, lr) in enumerate(zip(networks, lrs)):
        for stacked, own, before in zip(stacked_parameters(mlp, run), own_parameters(network), initial[run]):
            th.testing.assert_close(stacked - before, own - before, rtol=0, atol=1e-6 * lr)


def filled_dqn(seed: int, max_grad_norm: float) -> BoltzmannDQN:
    model = BoltzmannDQN(
        "MlpPolicy", ENV, seed=seed, learning_starts=10**6, max_grad_norm=max_grad_norm, gamma=0.9 + 0.03 * seed
    )
    model.learn(300)  # transitions in the replay buffer, no training yet
    return model


def test_one_double_dqn_step_equals_boltzmann_dqn_train(monkeypatch):
    # (SB3 casts a Box observation to float32 before its Q-network: here it keeps the batch's float64)
    monkeypatch.setattr(sb3_policies, "preprocess_obs", lambda obs, *args, **kwargs: obs)
    models = [filled_dqn(seed, max_grad_norm) for seed, max_grad_norm in enumerate([10.0, 0.05, 1.0])]
    q_net = StackedMLP(3, [10, 64, 64, 5]).double()  # (float64 on both sides: see assert_same_updates)
    q_net_target = StackedMLP(3, [10, 64, 64, 5]).double()
    for run, model in enumerate(models):
        model.policy.double()  # (in place: the model's optimizer keeps its parameters)
        q_net.load_run(run, model.q_net.q_net)
        # A target network that differs from the online one (as it does between target updates)
        with th.no_grad():
            for parameter in model.q_net_target.parameters():
                parameter.add_(0.05 * th.randn_like(parameter))
        q_net_target.load_run(run, model.q_net_target.q_net)
    lrs = [model.learning_rate for model in models]
    optimizer = StackedAdam(list(q_net.parameters()), th.tensor(lrs, dtype=th.float64))
    gamma = th.tensor([model.gamma for model in models], dtype=th.float64)
    max_norm = th.tensor([model.max_grad_norm for model in models], dtype=th.float64)
    initial = [[p.clone() for p in own_parameters(model.q_net.q_net)] for model in models]
    for _ in range(3):  # three steps: Adam's running averages too
        batches = []
        for model in models:
            sampled = model.replay_buffer.sample(32)
            batch = sampled._replace(
                **{name: getattr(sampled, name).double() for name in ("observations", "next_observations", "rewards", "dones")}
            )
            batches.append(batch)
            model.replay_buffer.sample = lambda *args, batch=batch, **kwargs: batch
            model.train(gradient_steps=1, batch_size=32)

        def stack(name: str) -> th.Tensor:
            return th.stack([getattr(batch, name).double() for batch in batches])  # noqa: B023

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
        assert_same_updates(q_net, [model.q_net.q_net for model in models], initial, lrs)
    # The small max_grad_norm of run 1 did clip (so the test sees the clipping)
    assert norms[1] > 0.05


def stacked_feedback_networks(models: list, n_heads: int, seed: int) -> tuple[StackedEnsemble, StackedAdam]:
    """Random labels in each model's feedback buffer, and the models' feedback networks stacked, with their Adam (all
    in float64: see ``assert_same_updates``)."""
    rng = np.random.default_rng(seed)
    ensemble = StackedEnsemble(len(models), 10, [64, 64], n_heads, 5).double()
    n_labels = 600
    for run, model in enumerate(models):
        model.policy.feedback_net.double()  # (in place: the model's optimizer keeps its parameters)
        observations = rng.normal(size=(n_labels, 10)).astype(np.float32) * rng.uniform(0.1, 3.0, size=10).astype(np.float32)
        actions = rng.integers(0, 5, n_labels)
        labels = (rng.random(n_labels) < 0.4).astype(np.float32)
        model.feedback_buffer.add(observations, actions, labels, np.arange(n_labels))
        ensemble.mlp.load_run(run, th.nn.Sequential(*model.policy.feedback_net._layers[1:-1]))
        ensemble.set_statistics(run, observations)
    optimizer = StackedAdam(
        list(ensemble.parameters()),
        th.tensor([m.policy.feedback_learning_rate for m in models], dtype=th.float64),
        th.tensor([2.0 * m.policy.feedback_l2 for m in models], dtype=th.float64),
    )
    return ensemble, optimizer


def train_each_on_a_new_batch(models: list) -> list[FeedbackSamples]:
    """One gradient step of each model's train_feedback on a minibatch of its buffer (in float64); the minibatches."""
    batches: list[FeedbackSamples] = []
    for model in models:
        sampled = model.feedback_buffer.sample(256)
        batch = sampled._replace(observations=sampled.observations.double(), labels=sampled.labels.double())
        batches.append(batch)
        model.feedback_buffer.sample = lambda *args, batch=batch, **kwargs: batch
        model.train_feedback(gradient_steps=1)
    return batches


def assert_same_feedback_updates(ensemble: StackedEnsemble, models: list, initial: list[list[th.Tensor]]) -> None:
    networks = [th.nn.Sequential(*model.policy.feedback_net._layers) for model in models]
    assert_same_updates(ensemble.mlp, networks, initial, [model.policy.feedback_learning_rate for model in models])


def feedback_parameters(models: list) -> list[list[th.Tensor]]:
    return [[p.clone() for p in own_parameters(th.nn.Sequential(*model.policy.feedback_net._layers))] for model in models]


def test_feedback_ensemble_steps_equal_policy_shaping_train_feedback():
    settings = [dict(consistency=0.75, feedback_bootstrap=0.5), dict(consistency=1.0, feedback_bootstrap=1.0)]
    models = [PolicyShapingDQN("MlpPolicy", ENV, seed=seed, **kwargs) for seed, kwargs in enumerate(settings)]
    ensemble, optimizer = stacked_feedback_networks(models, n_heads=5, seed=0)
    initial = feedback_parameters(models)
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
        assert_same_feedback_updates(ensemble, models, initial)
    # The two runs' heads did train on different views: run 0's weights are not those of the same steps without
    # the views (so the test sees the weights of the bootstrap)
    assert (weights[0] == 0).any() and (weights[1] == 1).all()


def test_human_reward_steps_equal_tamer_dqn_train_feedback():
    models = [TamerDQN("MlpPolicy", ENV, seed=seed, feedback_learning_rate=lr) for seed, lr in enumerate((1e-3, 3e-4))]
    ensemble, optimizer = stacked_feedback_networks(models, n_heads=1, seed=1)
    initial = feedback_parameters(models)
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
        assert_same_feedback_updates(ensemble, models, initial)
    # The weights did move: the comparison is not of untouched weights
    assert not th.allclose(ensemble.mlp.weights[0][0].detach().T, initial[0][0])
