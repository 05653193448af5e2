"""The contract between the algorithms, their policies and their settings."""

import dataclasses
import inspect

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure
from stable_baselines3.dqn.policies import DQNPolicy
from torch.nn import functional as F

from sb3_policy_shaping import BoltzmannDQN, BoltzmannQRDQN, PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN
from sb3_policy_shaping.boltzmann_dqn import BoltzmannDQNPolicy
from sb3_policy_shaping.boltzmann_dqn.boltzmann_dqn import DoubleQTarget
from sb3_policy_shaping.common import FeedbackLearner, FeedbackSettings, ShapingSettings
from sb3_policy_shaping.common.boltzmann import UnsupportedActionSpaceError, fused_adam_supported
from sb3_policy_shaping.ps_dqn import PolicyShapingDQNPolicy

FEEDBACK_ALGORITHMS = [PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN]
SHAPING_ALGORITHMS = [PolicyShapingDQN, PolicyShapingQRDQN]


def settings_of(algo) -> list[dataclasses.Field]:
    classes = (ShapingSettings, FeedbackSettings) if algo in SHAPING_ALGORITHMS else (FeedbackSettings,)
    return [field for settings in classes for field in dataclasses.fields(settings)]


@pytest.mark.parametrize("algo", FEEDBACK_ALGORITHMS)
def test_constructors_write_out_the_settings_as_the_settings_classes_define_them(algo):
    """Each algorithm repeats the shared settings in its own constructor: they must agree with the settings classes."""
    parameters = inspect.signature(algo).parameters
    for field in settings_of(algo):
        parameter = parameters[field.name]
        assert parameter.kind is inspect.Parameter.KEYWORD_ONLY, field.name
        assert parameter.default == field.default, field.name
        assert parameter.annotation == field.type, field.name
        assert algo.__doc__.count(f":param {field.name}:") == 1, field.name
    # Only the policy-shaping algorithms have a consistency and an ensemble
    assert ("consistency" in parameters) == (algo in SHAPING_ALGORITHMS)
    with pytest.raises(TypeError, match="positional"):
        algo("MlpPolicy", "CartPole-v1", None, 0.5)


@pytest.mark.parametrize("algo", [*FEEDBACK_ALGORITHMS, BoltzmannDQN, BoltzmannQRDQN])
def test_every_parameter_is_typed_and_documented(algo):
    parameters = inspect.signature(algo).parameters
    assert not any(p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL) for p in parameters.values())
    for name, parameter in parameters.items():
        assert parameter.annotation is not inspect.Parameter.empty, name
        assert algo.__doc__.count(f":param {name}:") == 1, name


@pytest.mark.parametrize("algo", FEEDBACK_ALGORITHMS)
def test_the_parent_parameters_have_the_parents_defaults(algo):
    parent = BoltzmannQRDQN if issubclass(algo, BoltzmannQRDQN) else BoltzmannDQN
    ours = inspect.signature(algo).parameters
    for name, parameter in inspect.signature(parent).parameters.items():
        assert ours[name].default == parameter.default, name


@pytest.mark.parametrize("algo", FEEDBACK_ALGORITHMS)
def test_settings_reach_the_algorithm_and_the_policy(algo):
    values = dict(
        attenuation=0.9995,
        feedback_stop=123,
        feedback_learning_rate=0.02,
        feedback_l2=0.003,
        feedback_normalize_observations=False,
        feedback_net_arch=[7],
        feedback_batch_size=9,
        feedback_gradient_steps=2,
        feedback_gradient_steps_after_stop=1,
        feedback_train_freq=3,
        feedback_train_freq_after_stop=11,
        feedback_query="random",
        feedback_budget=50,
        feedback_representation="q_features",
    )
    if algo in SHAPING_ALGORITHMS:
        values.update(
            consistency=0.8,
            consistency_prior=0.7,
            n_feedback_heads=3,
            feedback_head_arch=[4],
            feedback_bootstrap=0.6,
            feedback_pseudo_labels=0.95,
            feedback_pseudo_label_weight=0.3,
            feedback_positive_others_weight=0.4,
        )
    assert set(values) == {field.name for field in settings_of(algo)}, "a new setting: add it to this test"
    model = algo("MlpPolicy", "CartPole-v1", **values)
    settings_classes = (ShapingSettings, FeedbackSettings) if algo in SHAPING_ALGORITHMS else (FeedbackSettings,)
    policy_fields = {name for settings in settings_classes for name in settings.policy_fields}
    for name, value in values.items():
        holder = model.policy if name in policy_fields else model
        assert getattr(holder, name) == value, name
    assert model.policy.feedback_optimizer.param_groups[0]["lr"] == pytest.approx(0.02)
    assert model.policy.feedback_net.observation_normalizer is None
    assert isinstance(model, FeedbackLearner)
    assert (model.query_schedule.strategy, model.query_schedule.budget, model.query_schedule.period) == ("random", 50, 123)


@pytest.mark.parametrize(
    "name,value,message",
    [
        ("feedback_stop", -1, "feedback_stop must be an integer >= 0"),
        ("feedback_batch_size", 2.5, "feedback_batch_size must be an integer >= 1"),
        ("feedback_learning_rate", 0.0, "feedback_learning_rate must be > 0"),
        ("feedback_l2", -1e-3, "feedback_l2 must be >= 0"),
        ("feedback_net_arch", [8, 0], "feedback_net_arch must be a list of layer sizes >= 1"),
        ("feedback_normalize_observations", "yes", "feedback_normalize_observations must be True or False"),
        ("attenuation", 1.0, "attenuation must be in the open interval"),
        ("consistency", 1.5, r"consistency must be in \[0, 1\]"),
        ("n_feedback_heads", 0, "n_feedback_heads"),
        ("feedback_query", "smart", "feedback_query must be one of 'every_step', 'random', 'uncertainty'"),
        ("feedback_budget", 0, "feedback_budget must be an integer >= 1"),
        ("feedback_representation", "pixels", "feedback_representation must be one of 'raw', 'dynamics', 'q_features'"),
        ("feedback_budget", 10_001, r"feedback_budget must be at most the feedback period \(feedback_stop = 10000"),
        ("feedback_query", "random", "feedback_budget: feedback_query='random' needs a budget"),
        ("feedback_bootstrap", 0.0, r"feedback_bootstrap must be in \(0, 1\]"),
        ("feedback_bootstrap", 1.5, r"feedback_bootstrap must be in \(0, 1\]"),
        ("consistency", "guess", r"consistency must be in \[0, 1\]"),
        ("consistency_prior", 0.4, r"consistency_prior must be in \[0.5, 1\)"),
        ("feedback_pseudo_labels", 0.5, r"feedback_pseudo_labels \(the confidence threshold tau\) must be in the open"),
        ("feedback_pseudo_labels", 1.0, r"feedback_pseudo_labels .* must be in the open interval \(0.5, 1\)"),
        ("feedback_pseudo_labels", "high", r"feedback_pseudo_labels .* must be in the open interval \(0.5, 1\)"),
        ("feedback_pseudo_label_weight", 0.0, "feedback_pseudo_label_weight must be > 0"),
        ("feedback_positive_others_weight", 1.5, r"feedback_positive_others_weight must be in \[0, 1\]"),
    ],
)
def test_bad_settings_are_refused_before_anything_is_built(name, value, message, monkeypatch):
    built = []
    monkeypatch.setattr(BoltzmannDQN, "_setup_model", lambda self: built.append(self))
    with pytest.raises(ValueError, match=message):
        PolicyShapingDQN("MlpPolicy", "CartPole-v1", **{name: value})
    assert built == []


def test_uncertainty_queries_need_an_ensemble():
    with pytest.raises(ValueError, match="feedback_query: TamerDQN has no feedback ensemble"):
        TamerDQN("MlpPolicy", "CartPole-v1", feedback_query="uncertainty", feedback_budget=10)


@pytest.mark.parametrize(
    "algo,policy,needed",
    [
        (BoltzmannDQN, DQNPolicy, "BoltzmannDQNPolicy"),
        (PolicyShapingDQN, BoltzmannDQNPolicy, "PolicyShapingPolicyMixin"),
        (TamerDQN, PolicyShapingDQNPolicy, "TamerDQNPolicy"),
    ],
)
def test_an_algorithm_needs_its_policy_partner(algo, policy, needed):
    with pytest.raises(ValueError, match=f"policy: {algo.__name__} needs a policy derived from {needed}"):
        algo(policy, "CartPole-v1")


@pytest.mark.parametrize(
    "algo,policy",
    [(BoltzmannQRDQN, BoltzmannDQNPolicy), (PolicyShapingQRDQN, PolicyShapingDQNPolicy), (PolicyShapingDQN, None)],
)
def test_dqn_and_qrdqn_policies_are_not_mixed_up(algo, policy):
    from sb3_policy_shaping.ps_qrdqn import PolicyShapingQRDQNPolicy

    policy = PolicyShapingQRDQNPolicy if policy is None else policy
    with pytest.raises(ValueError, match=f"policy: {algo.__name__} needs a policy derived from"):
        algo(policy, "CartPole-v1")


def test_a_subclass_of_an_algorithm_keeps_its_settings():
    class MyDPS(PolicyShapingDQN):
        """My DPS."""

    assert inspect.signature(MyDPS).parameters["feedback_stop"].default == 10_000
    assert MyDPS("MlpPolicy", "CartPole-v1", consistency=0.7).consistency == 0.7


def test_unknown_keywords_name_the_algorithm():
    with pytest.raises(TypeError, match=r"PolicyShapingDQN.__init__\(\) got an unexpected keyword argument 'feedback_stpo'"):
        PolicyShapingDQN("MlpPolicy", "CartPole-v1", feedback_stpo=5)
    with pytest.raises(TypeError, match="positional"):
        PolicyShapingDQN("MlpPolicy", "CartPole-v1", None, 0.5)


def test_the_feedback_callbacks_need_a_feedback_algorithm():
    from sb3_policy_shaping.common import FeedbackTrainingCallback, TeacherFeedbackCallback

    for callback in (TeacherFeedbackCallback(lambda obs, actions: np.ones(len(actions))), FeedbackTrainingCallback()):
        with pytest.raises(TypeError, match="needs an algorithm that learns from feedback"):
            BoltzmannDQN("MlpPolicy", "CartPole-v1").learn(10, callback=callback)


def test_policy_shaping_needs_a_shaping_policy():
    from sb3_policy_shaping.tamer_dqn import TamerDQNPolicy

    with pytest.raises(ValueError, match="needs a policy derived from PolicyShapingPolicyMixin"):
        PolicyShapingDQN(TamerDQNPolicy, "CartPole-v1")


def test_unsupported_action_space_is_what_dqn_raises_and_a_value_error():
    for algo in (BoltzmannDQN, BoltzmannQRDQN, PolicyShapingDQN, TamerDQN):
        with pytest.raises(UnsupportedActionSpaceError, match="env: the action space must be Discrete") as error:
            algo("MlpPolicy", "Pendulum-v1")
        assert isinstance(error.value, AssertionError) and isinstance(error.value, ValueError)


def test_boltzmann_qrdqn_is_the_baseline_of_policy_shaping_qrdqn():
    assert issubclass(PolicyShapingQRDQN, BoltzmannQRDQN)
    model = BoltzmannQRDQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(n_quantiles=5), learning_starts=10, seed=0)
    assert not hasattr(model.policy, "feedback_net")
    assert model.learning_rate == pytest.approx(1e-4) and model.target_update_interval == 2500
    model.learn(60)
    assert model.policy.temperature.item() == pytest.approx(model.temperature)
    from sb3_policy_shaping.experiments import algorithm_registry

    assert algorithm_registry()["qrdqn"][1] is BoltzmannQRDQN


def test_exploration_rate_is_not_logged_the_temperature_is(tmp_path):
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", learning_starts=10, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv", "json"]))
    model.learn(300, log_interval=1)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert "shaping/temperature" in header and "shaping/beta" in header
    assert "rollout/exploration_rate" not in header
    assert "rollout/exploration_rate" not in (tmp_path / "progress.json").read_text()


def fused_supported() -> bool:
    return fused_adam_supported(th.device("cpu"))


@pytest.mark.parametrize("algo", [BoltzmannDQN, BoltzmannQRDQN, PolicyShapingDQN])
def test_the_optimizer_stays_in_the_users_hands(algo):
    extra = dict(n_quantiles=5) if issubclass(algo, BoltzmannQRDQN) else {}
    default = algo("MlpPolicy", "CartPole-v1", policy_kwargs=dict(extra) or None)
    assert bool(default.policy.optimizer.defaults["fused"]) == fused_supported()
    assert default.policy_kwargs["optimizer_kwargs"].get("fused") == (True if fused_supported() else None)
    if issubclass(algo, BoltzmannQRDQN):  # QR-DQN's own Adam (its eps) is kept, and fused
        assert default.policy.optimizer.defaults["eps"] == pytest.approx(0.01 / default.batch_size)
    plain = algo("MlpPolicy", "CartPole-v1", policy_kwargs=dict(optimizer_kwargs={}, **extra)).policy.optimizer
    assert not plain.defaults["fused"]
    # (QR-DQN puts its own optimizer_kwargs in place of the user's unless optimizer_class is given too: sb3-contrib's rule)
    adam = dict(optimizer_class=th.optim.Adam) if extra else {}
    eps = algo(
        "MlpPolicy", "CartPole-v1", policy_kwargs=dict(optimizer_kwargs=dict(eps=1e-3), **adam, **extra)
    ).policy.optimizer
    assert not eps.defaults["fused"] and eps.defaults["eps"] == 1e-3
    sgd = algo("MlpPolicy", "CartPole-v1", policy_kwargs=dict(optimizer_class=th.optim.SGD, **extra)).policy.optimizer
    assert isinstance(sgd, th.optim.SGD)
    given = dict(extra)
    algo("MlpPolicy", "CartPole-v1", policy_kwargs=given)
    assert given == extra, "the user's policy_kwargs are not changed"


def test_fused_adam_is_said_once(capsys):
    BoltzmannDQN("MlpPolicy", "CartPole-v1", verbose=1)
    assert capsys.readouterr().out.count("fused=True") == (1 if fused_supported() else 0)
    BoltzmannDQN("MlpPolicy", "CartPole-v1", verbose=1, policy_kwargs=dict(optimizer_kwargs={}))
    assert "fused=True" not in capsys.readouterr().out


def test_a_model_saved_with_fused_adam_loads_where_there_is_none(tmp_path, monkeypatch):
    from sb3_policy_shaping.common import boltzmann

    model = BoltzmannDQN("MlpPolicy", "CartPole-v1")
    model.policy_kwargs["optimizer_kwargs"] = {"fused": True}  # as saved where torch had a fused Adam
    model.save(tmp_path / "model")
    monkeypatch.setattr(boltzmann, "fused_adam_supported", lambda device: False)
    with pytest.warns(UserWarning, match="no fused Adam"):
        loaded = BoltzmannDQN.load(tmp_path / "model", env=gym.make("CartPole-v1"))
    assert not loaded.policy.optimizer.defaults["fused"]
    loaded.learn(50)


def double_dqn_loss(model, batch) -> float:
    with th.no_grad():
        next_actions = model.q_net(batch.next_observations).argmax(dim=1, keepdim=True)
        next_q = model.q_net_target(batch.next_observations).gather(1, next_actions)
        target = batch.rewards + (1 - batch.dones) * model.gamma * next_q
        current = model.q_net(batch.observations).gather(1, batch.actions.long())
    return F.smooth_l1_loss(current, target).item()


def test_train_uses_double_dqn_targets_and_restores_the_target_network(monkeypatch):
    model = BoltzmannDQN("MlpPolicy", "CartPole-v1", learning_starts=10_000, seed=0)
    model.learn(300)  # fills the replay buffer, no training yet
    with th.no_grad():  # a target network that disagrees with the online one
        for parameter in model.q_net_target.parameters():
            parameter.add_(th.randn_like(parameter))
    th.manual_seed(0)
    batch = model.replay_buffer.sample(64)
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch)
    expected = double_dqn_loss(model, batch)
    with th.no_grad():
        max_target = batch.rewards + (1 - batch.dones) * model.gamma * model.q_net_target(batch.next_observations).max(1)[
            0
        ].view(-1, 1)
        plain_loss = F.smooth_l1_loss(model.q_net(batch.observations).gather(1, batch.actions.long()), max_target).item()
    assert plain_loss != pytest.approx(expected), "the test needs a batch where Double-DQN and DQN targets differ"
    target_network = model.q_net_target
    before = [parameter.clone() for parameter in model.q_net.parameters()]
    model.train(gradient_steps=1, batch_size=64)
    assert model.logger.name_to_value["train/loss"] == pytest.approx(expected, rel=1e-6)
    assert model.q_net_target is target_network and not isinstance(model.q_net_target, DoubleQTarget)
    assert any(not th.equal(a, b) for a, b in zip(before, model.q_net.parameters()))
    # double_q=False is SB3's DQN target
    model.double_q = False
    with th.no_grad():
        next_q = model.q_net_target(batch.next_observations).max(dim=1)[0].view(-1, 1)
        target = batch.rewards + (1 - batch.dones) * model.gamma * next_q
        expected = F.smooth_l1_loss(model.q_net(batch.observations).gather(1, batch.actions.long()), target).item()
    model.train(gradient_steps=1, batch_size=64)
    assert model.logger.name_to_value["train/loss"] == pytest.approx(expected, rel=1e-6)


def test_a_failing_train_step_restores_the_target_network(monkeypatch):
    model = BoltzmannDQN("MlpPolicy", "CartPole-v1", learning_starts=10_000, seed=0)
    model.learn(100)
    target_network = model.q_net_target

    def broken(*args, **kwargs):
        raise RuntimeError("sampling failed")

    monkeypatch.setattr(model.replay_buffer, "sample", broken)
    with pytest.raises(RuntimeError, match="sampling failed"):
        model.train(gradient_steps=1, batch_size=8)
    assert model.q_net_target is target_network


def test_callbacks_need_the_feedback_protocol():
    assert not isinstance(BoltzmannDQN("MlpPolicy", gym.make("CartPole-v1")), FeedbackLearner)
