"""Learning from what is not labelled: the feedback network's representations, pseudo-labels, the budget's defaults."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_policy_shaping import PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN
from sb3_policy_shaping.common.queries import budget_choice
from sb3_policy_shaping.engine import check_batchable_arguments

from .conftest import first_action_teacher


def trained(algorithm=PolicyShapingDQN, steps: int = 600, **kwargs):
    model = algorithm(
        "MlpPolicy", "CartPole-v1", teacher=first_action_teacher, feedback_stop=300, learning_starts=50, seed=0, **kwargs
    )
    return model.learn(steps)


@pytest.mark.parametrize("algorithm", [PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN])
def test_q_features_read_the_q_network_without_training_it(algorithm):
    model = trained(algorithm, feedback_representation="q_features")
    policy = model.policy
    q_parameters = {id(p) for p in policy.parameters()} - {id(p) for p in policy.feedback_net.parameters()}
    assert not {id(p) for p in policy.feedback_net.parameters()} & {
        id(p) for group in policy.optimizer.param_groups for p in group["params"]
    }
    optimized = {id(p) for group in policy.feedback_optimizer.param_groups for p in group["params"]}
    assert not optimized & q_parameters  # the feedback network's optimizer never moves the Q-network
    before = [p.detach().clone() for p in policy.parameters() if id(p) in q_parameters]
    model.train_feedback(gradient_steps=5)
    after = [p.detach() for p in policy.parameters() if id(p) in q_parameters]
    assert all(th.equal(a, b) for a, b in zip(before, after))
    # Its NumPy twin (acting) and its torch forward (training) agree, and both read the Q-network as it is now
    obs = np.random.default_rng(0).normal(size=(7, 4)).astype(np.float32)
    with th.no_grad():
        torch_outputs = policy.feedback_net(th.as_tensor(obs)).numpy()
    assert np.allclose(policy.feedback_net.numpy_twin(obs), torch_outputs, atol=1e-5)
    q_layer = next(p for p in policy.parameters() if id(p) in q_parameters and p.dim() == 2)
    with th.no_grad():
        q_layer.mul_(2.0)
    assert not np.allclose(policy.feedback_net.numpy_twin(obs), torch_outputs, atol=1e-4)


def test_dynamics_trains_the_base_on_transitions():
    model = trained(feedback_representation="dynamics", steps=2000)
    feedback_net = model.policy.feedback_net
    assert feedback_net.dynamics is not None
    optimized = {id(p) for group in model.policy.feedback_optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in feedback_net.dynamics.parameters()} <= optimized
    model.train_feedback(gradient_steps=2)
    assert model.logger.name_to_value["feedback/representation_loss"] > 0
    transitions = model.replay_buffer.sample(512)
    with th.no_grad():
        embedding = feedback_net.encode(transitions.observations)
        next_embedding = feedback_net.encode(transitions.next_observations)
        logits = feedback_net.dynamics.inverse_head(th.cat([embedding, next_embedding], dim=1))
    # CartPole's action decides the sign of the change of the cart's velocity: the embedding has learnt to tell it
    accuracy = (logits.argmax(dim=1) == transitions.actions.view(-1)).float().mean().item()
    assert accuracy > 0.8
    loss_before = feedback_net.representation_loss(
        transitions.observations, transitions.next_observations, transitions.actions
    ).item()
    for _ in range(30):
        model.train_feedback(gradient_steps=10)
    loss_after = feedback_net.representation_loss(
        transitions.observations, transitions.next_observations, transitions.actions
    ).item()
    assert loss_after < loss_before
    # The raw representation has no dynamics model and no such loss
    raw = trained(steps=400)
    assert raw.policy.feedback_net.dynamics is None
    with pytest.raises(ValueError, match="representation_loss: the representation is 'raw'"):
        raw.policy.feedback_net.representation_loss(
            transitions.observations, transitions.next_observations, transitions.actions
        )


def test_dynamics_encoder_and_its_optimizer_are_saved(tmp_path):
    model = trained(feedback_representation="dynamics")
    model.save(tmp_path / "model")
    loaded = PolicyShapingDQN.load(tmp_path / "model", env=gym.make("CartPole-v1"))
    assert loaded.policy.feedback_representation == "dynamics"
    for name, tensor in model.policy.feedback_net.state_dict().items():
        assert th.equal(tensor, loaded.policy.feedback_net.state_dict()[name]), name
    assert any(name.startswith("dynamics.") for name in loaded.policy.feedback_net.state_dict())
    saved_state = model.policy.feedback_optimizer.state_dict()["state"]
    loaded_state = loaded.policy.feedback_optimizer.state_dict()["state"]
    assert saved_state.keys() == loaded_state.keys() and len(saved_state) == len(list(model.policy.feedback_net.parameters()))
    for key in saved_state:
        assert th.equal(saved_state[key]["exp_avg"], loaded_state[key]["exp_avg"])


def test_pseudo_labels_are_the_pairs_every_head_is_sure_of():
    model = trained(feedback_pseudo_labels=0.9, steps=400)
    heads = model.policy.feedback_net.heads[0]
    # Every head: action 0 optimal with probability sigmoid(5) = 0.993, action 1 with sigmoid(0) = 0.5
    with th.no_grad():
        heads.weight.zero_()
        heads.bias.copy_(th.tensor([5.0, 0.0] * model.policy.n_feedback_heads))
    transitions = model.replay_buffer.sample(256)
    loss, scalars = model._unlabelled_loss(transitions)
    share_of_action_0 = (transitions.actions.view(-1) == 0).float().mean().item()
    assert scalars["pseudo_label_rate"] == pytest.approx(share_of_action_0)
    # The loss is the weighted cross-entropy of label 1 on those pairs, averaged over the batch
    expected = model.feedback_pseudo_label_weight * share_of_action_0 * -np.log(1 / (1 + np.exp(-5.0)))
    assert loss.item() == pytest.approx(expected, rel=1e-4)
    # Off by default: no replay batch is read
    assert trained(steps=200)._unlabelled_batch(32) is None


def test_a_budget_alone_takes_the_measured_choice():
    for budget in (10, 250):
        model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", feedback_budget=budget)
        choice = budget_choice(budget)
        assert model.feedback_query == choice["feedback_query"]
        assert model.policy.feedback_representation == choice.get("feedback_representation", "raw")
        assert model.query_schedule.budget == budget
    assert PolicyShapingDQN("MlpPolicy", "CartPole-v1", feedback_budget=10).feedback_query == "uncertainty"
    assert TamerDQN("MlpPolicy", "CartPole-v1", feedback_budget=10).feedback_query == "random"  # (no ensemble)
    paper = PolicyShapingDQN("MlpPolicy", "CartPole-v1")
    assert (paper.feedback_query, paper.feedback_budget, paper.policy.feedback_representation) == ("every_step", None, "raw")
    # A setting the user gives is kept
    mine = PolicyShapingDQN("MlpPolicy", "CartPole-v1", feedback_budget=50, feedback_query="uncertainty")
    assert mine.feedback_query == "uncertainty"
    # The engine trains the defaults, and refuses what it does not implement
    assert check_batchable_arguments(PolicyShapingDQN, {"policy": "MlpPolicy", "env": "CartPole-v1"}) == "dps"
    for setting in ({"feedback_representation": "dynamics"}, {"feedback_pseudo_labels": 0.99}):
        name = next(iter(setting))
        with pytest.raises(ValueError, match=f"^{name}: the batched engine implements"):
            check_batchable_arguments(PolicyShapingDQN, {"policy": "MlpPolicy", "env": "CartPole-v1", **setting})


def test_a_positive_label_also_labels_the_other_actions_not_optimal():
    from sb3_policy_shaping.common.feedback_buffer import FeedbackSamples
    from sb3_policy_shaping.common.shaping import consistency_log_likelihood

    plain = trained(steps=200, consistency=0.8)
    weighted = trained(steps=200, consistency=0.8, feedback_positive_others_weight=0.3)
    weighted.policy.feedback_net.load_state_dict(plain.policy.feedback_net.state_dict())
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(6, 4)), dtype=th.float32)
    actions = th.tensor([0, 1, 0, 1, 1, 0])
    labels = th.tensor([1.0, 1.0, 0.0, 0.0, 1.0, 0.0])
    samples = FeedbackSamples(obs, actions, labels, indices=np.arange(6), trainers=np.zeros(6, dtype=np.int64))
    base, _ = plain._feedback_loss(samples)
    loss, _ = weighted._feedback_loss(samples)
    with th.no_grad():
        logits = plain.policy.feedback_net(obs)
    # CartPole has two actions: a label 1 about action a adds the label 0 of action 1 - a, at weight 0.3
    others = logits[th.arange(6), :, 1 - actions]  # (batch, heads)
    extra = -(consistency_log_likelihood(others, th.zeros(()), 0.8) * (labels.view(-1, 1) > 0.5)).mean()
    assert loss.item() == pytest.approx(base.item() + 0.3 * extra.item(), rel=1e-5)
    assert loss.item() > base.item()


def test_dynamics_needs_a_flat_observation():
    from stable_baselines3.common.envs import SimpleMultiObsEnv

    with pytest.raises(ValueError, match=r"^feedback_representation: 'dynamics' predicts the change of a flat observation"):
        PolicyShapingDQN("MultiInputPolicy", SimpleMultiObsEnv(), feedback_representation="dynamics", buffer_size=100)
    # The other representations read any observation
    model = PolicyShapingDQN("MultiInputPolicy", SimpleMultiObsEnv(), feedback_representation="q_features", buffer_size=100)
    assert model.policy.feedback_net.dynamics is None
