"""The feedback networks' gradients written out (common.backprop) are autograd's, and their training is the same."""

import copy

import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_policy_shaping import PolicyShapingDQN, PolicyShapingQRDQN
from sb3_policy_shaping.common.backprop import ChainBackprop
from sb3_policy_shaping.common.shaping import consistency_log_likelihood, consistency_log_likelihood_grad
from sb3_policy_shaping.common.torch_layers import MultiHeadLinear, ObservationNormalizer

ENV = "DiscreteSparseReacher-v0"


def normalizer(n_features: int) -> ObservationNormalizer:
    layer = ObservationNormalizer(n_features)
    layer.set_statistics(np.random.default_rng(1).normal(2.0, 3.0, size=(50, n_features)))
    return layer


CHAINS = {
    "relu mlp with heads": lambda: [
        normalizer(6),
        nn.Linear(6, 16),
        nn.ReLU(),
        nn.Linear(16, 16),
        nn.ReLU(),
        nn.Linear(16, 12),
        nn.Unflatten(1, (3, 4)),
    ],
    "tanh, no bias": lambda: [nn.Flatten(), nn.Linear(6, 8, bias=False), nn.Tanh(), nn.Linear(8, 5)],
    "one linear layer": lambda: [nn.Linear(6, 4)],
}


@pytest.mark.parametrize("name", list(CHAINS))
def test_chain_gradients_are_autograds(name):
    th.manual_seed(0)
    layers = CHAINS[name]()
    chain = nn.Sequential(*layers)
    x = th.randn(33, 6) * 3.0
    output = chain(x)
    grad_output = th.randn_like(output)
    (output * grad_output).sum().backward()
    expected = [p.grad.clone() for p in chain.parameters()]
    chain.zero_grad(set_to_none=True)
    backprop = ChainBackprop(layers, (ObservationNormalizer,))
    th.testing.assert_close(backprop.forward(x), output.detach(), rtol=1e-6, atol=1e-6)
    backprop.backward(grad_output)
    for parameter, grad in zip(chain.parameters(), expected):
        th.testing.assert_close(parameter.grad, grad, rtol=1e-5, atol=1e-6)
    # Stale gradients are replaced, not added to
    backprop.forward(x)
    backprop.backward(grad_output)
    for parameter, grad in zip(chain.parameters(), expected):
        th.testing.assert_close(parameter.grad, grad, rtol=1e-5, atol=1e-6)


def test_chains_it_does_not_take():
    assert not ChainBackprop.supports([nn.ReLU()])  # no Linear
    assert not ChainBackprop.supports([nn.Linear(3, 4), nn.Sigmoid()])
    assert not ChainBackprop.supports([nn.Linear(3, 4), nn.ReLU(), MultiHeadLinear(2, 4, 5)])
    assert not ChainBackprop.supports([nn.LayerNorm(3), nn.Linear(3, 4)])  # parameters before the first Linear

    class ScaledLinear(nn.Linear):
        def forward(self, x):
            return 2.0 * super().forward(x)

    assert not ChainBackprop.supports([ScaledLinear(3, 4)])  # (a subclass may compute something else)
    assert not ChainBackprop.supports([normalizer(3), nn.Linear(3, 4)])  # unless named as an input layer
    assert ChainBackprop.supports([normalizer(3), nn.Linear(3, 4)], (ObservationNormalizer,))
    with pytest.raises(ValueError, match="layers"):
        ChainBackprop([nn.Linear(3, 4), nn.Sigmoid()])


@pytest.mark.parametrize("consistency", [1.0, 0.0, 0.5, 0.8, 0.3, "per label"])
def test_consistency_gradient_is_the_likelihoods_derivative(consistency):
    th.manual_seed(0)
    logits = th.randn(200, 5, dtype=th.float64) * 8.0
    logits[0, 0], logits[1, 1] = 70.0, -70.0
    labels = (th.rand(200, 1) < 0.5).double()
    if consistency == "per label":
        consistency = th.rand(200, 1, dtype=th.float64)
    leaf = logits.clone().requires_grad_()
    consistency_log_likelihood(leaf, labels, consistency).sum().backward()
    derivative = consistency_log_likelihood_grad(logits, labels, consistency)
    assert th.isfinite(derivative).all()
    th.testing.assert_close(derivative, leaf.grad, rtol=1e-7, atol=1e-7)
    # In float32, saturated logits keep their small gradients (relative to the exact value, in float64:
    # y (1 - y) (2 c_h - 1) / (c_h y + (1 - c_h)(1 - y)), written with e = exp(-|z|) so that nothing cancels)
    saturated = th.cat([th.linspace(-40.0, -12.0, 50), th.linspace(12.0, 40.0, 50)]).double().view(-1, 1)
    saturated = saturated.expand(-1, 2).reshape(-1, 1)
    labels = th.tensor([0.0, 1.0], dtype=th.float64).repeat(100).view(-1, 1)
    if isinstance(consistency, th.Tensor):
        consistency = consistency[:200]
    c = th.as_tensor(consistency, dtype=th.float64)
    c_h = th.where(labels > 0.5, c, 1.0 - c)
    e = th.exp(-saturated.abs())
    # (for z > 0: y = 1 / (1 + e), 1 - y = e / (1 + e); for z < 0 the other way round)
    denominator = th.where(saturated > 0, c_h + (1.0 - c_h) * e, c_h * e + (1.0 - c_h))
    exact = e * (2.0 * c_h - 1.0) / ((1.0 + e) * denominator)
    in_float32 = consistency_log_likelihood_grad(
        saturated.float(), labels.float(), consistency.float() if isinstance(consistency, th.Tensor) else consistency
    )
    th.testing.assert_close(in_float32.double(), exact, rtol=1e-3, atol=1e-30)  # (C near 0.5 cancels a little)


def autograd_only(model: PolicyShapingDQN) -> PolicyShapingDQN:
    """The model's copy that trains its feedback network with autograd (an instance's own loss is used as given)."""
    copy_ = copy.deepcopy(model)
    loss = copy_._feedback_loss
    copy_._feedback_loss = lambda samples, with_scalars=False: loss(samples, with_scalars)
    return copy_


@pytest.mark.parametrize(
    "settings",
    [
        dict(consistency=0.75),
        dict(consistency=1.0, feedback_bootstrap=0.5),
        dict(consistency="auto"),
        dict(consistency=0.9, feedback_net_arch=[32], feedback_normalize_observations=False),
        dict(consistency=0.8, feedback_net_arch=[], n_feedback_heads=1),
        dict(consistency=0.7, policy_kwargs=dict(activation_fn=nn.Tanh)),
        dict(cls=PolicyShapingQRDQN, consistency=0.75),
    ],
)
def test_policy_shaping_trains_its_ensemble_as_with_autograd(settings, monkeypatch):
    rng = np.random.default_rng(0)
    settings = dict(settings)
    model = settings.pop("cls", PolicyShapingDQN)("MlpPolicy", ENV, seed=0, **settings)
    n_labels = 3000
    observations = rng.normal(size=(n_labels, 10)).astype(np.float32) * rng.uniform(0.1, 3.0, size=10).astype(np.float32)
    model.feedback_buffer.add(observations, rng.integers(0, 5, n_labels), (rng.random(n_labels) < 0.4).astype(np.float32), 0)
    assert model.policy.feedback_net.manual_backprop() is not None
    reference = autograd_only(model)
    assert reference.policy.feedback_net is not model.policy.feedback_net
    manual_steps = []
    backward = ChainBackprop.backward

    def counting_backward(self, grad_output):
        manual_steps.append(self)
        return backward(self, grad_output)

    monkeypatch.setattr(ChainBackprop, "backward", counting_backward)
    logged = []
    for trained in (model, reference):
        calls = []
        step = trained._feedback_gradient_step

        def recording_step(samples, with_scalars, step=step, calls=calls):
            loss, scalars = step(samples, True)  # (the diagnostics too, at every step)
            calls.append((loss, scalars))
            return loss, scalars

        trained._feedback_gradient_step = recording_step
        np.random.seed(3)  # (the minibatches)
        trained.train_feedback(gradient_steps=5)
        logged.append(calls)
        # The model's steps are written out, the reference's are autograd's
        assert len(manual_steps) == 5
    assert len(logged[0]) == len(logged[1]) == 5
    # The same losses and diagnostics at every step, and the same weights and optimizer state afterwards
    for (loss, scalars), (reference_loss, reference_scalars) in zip(*logged):
        assert loss == pytest.approx(reference_loss, rel=1e-5)
        assert scalars.keys() == reference_scalars.keys()
        for key, value in scalars.items():
            assert value == pytest.approx(reference_scalars[key], rel=1e-4, abs=1e-6), key
    assert len(logged[0]) == 5 and set(logged[0][-1][1]) >= {"ensemble_std", "label_accuracy"}
    # The diagnostics the logs get, from the last minibatch with the trained network
    diagnostics = [model.feedback_diagnostics(), reference.feedback_diagnostics()]
    assert diagnostics[0].keys() == diagnostics[1].keys() >= {"ensemble_std", "label_accuracy"}
    for key, value in diagnostics[0].items():
        assert value == pytest.approx(diagnostics[1][key], rel=1e-4, abs=1e-6), key
    for parameter, expected in zip(model.policy.feedback_net.parameters(), reference.policy.feedback_net.parameters()):
        th.testing.assert_close(parameter, expected, rtol=1e-4, atol=1e-5)
        assert parameter.grad is None  # (dropped after the training, as with autograd)
    states = [model.policy.feedback_optimizer.state_dict(), reference.policy.feedback_optimizer.state_dict()]
    for key, state in states[0]["state"].items():
        th.testing.assert_close(state["exp_avg"], states[1]["state"][key]["exp_avg"], rtol=1e-3, atol=1e-7)
        th.testing.assert_close(state["exp_avg_sq"], states[1]["state"][key]["exp_avg_sq"], rtol=1e-3, atol=1e-9)
        assert state["step"] == states[1]["state"][key]["step"]


def test_autograd_where_the_hand_written_gradients_would_differ():
    def ensemble():
        return PolicyShapingDQN("MlpPolicy", ENV, seed=0).policy.feedback_net

    assert ensemble().manual_backprop() is not None
    hooked = ensemble()
    hooked.base[0].register_forward_hook(lambda module, inputs, output: output * 2.0)
    assert hooked.manual_backprop() is None
    frozen = ensemble()
    frozen.base[0].weight.requires_grad_(False)
    assert frozen.manual_backprop() is None
    hooked_parameter = ensemble()
    hooked_parameter.heads[0].bias.register_hook(lambda grad: grad * 0.0)
    assert hooked_parameter.manual_backprop() is None

    class ScaledEnsemble(type(ensemble())):
        def forward(self, obs):
            return 2.0 * super().forward(obs)

    scaled = ensemble()
    scaled.__class__ = ScaledEnsemble
    assert scaled.manual_backprop() is None


def test_autograd_where_the_ensemble_has_hidden_head_layers():
    model = PolicyShapingDQN("MlpPolicy", ENV, feedback_head_arch=[16], seed=0)
    assert model.policy.feedback_net.manual_backprop() is None
    model.feedback_buffer.add(np.zeros((10, 10), dtype=np.float32), np.zeros(10, dtype=np.int64), np.ones(10), 0)
    assert model.train_feedback(2) > 0.0
