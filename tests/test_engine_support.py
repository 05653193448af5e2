"""The batched engine refuses, before anything trains, every setting its table does not implement."""

import inspect

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.dqn.policies import DQNPolicy
from torch import nn

from sb3_policy_shaping import BoltzmannDQN, BoltzmannQRDQN, PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN
from sb3_policy_shaping.engine import ENGINE_SUPPORT, check_batchable, check_batchable_arguments, train_in_lockstep
from sb3_policy_shaping.engine.support import ALGORITHMS
from sb3_policy_shaping.experiments.runs import RunSpec
from sb3_policy_shaping.experiments.sweep import batch_refusal, batchable, make_batches
from sb3_policy_shaping.ps_dqn import MlpPolicy as PolicyShapingMlpPolicy
from sb3_policy_shaping.teachers import (
    BoltzmannRationalTeacher,
    DelayedTeacher,
    NoisyTeacher,
    PeriodicTeacher,
    SparseTeacher,
    TeacherPanel,
)

ENV = "DiscreteSparseReacher-v0"
SMALL = dict(buffer_size=100, learning_starts=10)
FEEDBACK = dict(feedback_stop=20)
KINDS = {BoltzmannDQN: "dqn", PolicyShapingDQN: "dps", TamerDQN: "tamer"}


class SubclassedFlatten(FlattenExtractor):
    pass


class SubclassedBuffer(ReplayBuffer):
    pass


class SubclassedPolicy(PolicyShapingMlpPolicy):
    pass


class SubclassedDPS(PolicyShapingDQN):
    pass


class LabelsEverything:
    """A teacher of the user's own class: the engine cannot know what its ``label`` does."""

    def label(self, observations, actions):
        return np.ones(len(actions), dtype=np.float32)


def build(cls, env=ENV, policy="MlpPolicy", **kwargs):
    feedback = {} if cls is BoltzmannDQN else FEEDBACK
    return cls(policy, env, seed=0, **{**SMALL, **feedback, **kwargs})


def teachers_of(cls, oracle, n=1):
    return None if cls is BoltzmannDQN else [NoisyTeacher(oracle, 0.8, seed=seed) for seed in range(n)]


def refused(name: str) -> str:
    return rf"^{name}: the batched engine implements "


#: (algorithm, keyword arguments, the setting named): the keyword arguments also make a RunSpec's hyper-parameters
ARGUMENTS = [
    (BoltzmannDQN, dict(double_q=False), "double_q"),
    (PolicyShapingDQN, dict(double_q=False), "double_q"),
    (BoltzmannDQN, dict(tau=0.5), "tau"),
    (TamerDQN, dict(learning_rate=lambda progress: 1e-4 * progress), "learning_rate"),
    (BoltzmannDQN, dict(policy_kwargs=dict(activation_fn=nn.Tanh)), "activation_fn"),
    (PolicyShapingDQN, dict(policy_kwargs=dict(activation_fn=nn.Tanh)), "activation_fn"),
    (BoltzmannDQN, dict(policy_kwargs=dict(features_extractor_class=SubclassedFlatten)), "features_extractor_class"),
    (BoltzmannDQN, dict(policy_kwargs=dict(optimizer_class=th.optim.SGD)), "optimizer_class"),
    (BoltzmannDQN, dict(policy_kwargs=dict(optimizer_kwargs=dict(eps=1e-5))), "optimizer_kwargs"),
    (BoltzmannDQN, dict(policy_kwargs=dict(optimizer_kwargs=dict(weight_decay=1e-3))), "optimizer_kwargs"),
    (BoltzmannDQN, dict(n_steps=3), "n_steps"),
    (BoltzmannDQN, dict(train_freq=(1, "episode")), "train_freq"),
    (BoltzmannDQN, dict(gradient_steps=-1), "gradient_steps"),
    (BoltzmannDQN, dict(replay_buffer_class=SubclassedBuffer), "replay_buffer_class"),
    (BoltzmannDQN, dict(replay_buffer_kwargs=dict(handle_timeout_termination=False)), "replay_buffer_kwargs"),
    (
        BoltzmannDQN,
        dict(optimize_memory_usage=True, replay_buffer_kwargs=dict(handle_timeout_termination=False)),
        "optimize_memory_usage",
    ),
    (BoltzmannDQN, dict(tensorboard_log="tensorboard-runs"), "tensorboard_log"),
    (PolicyShapingDQN, dict(feedback_query="random", feedback_budget=10), "feedback_query"),
    (TamerDQN, dict(feedback_query="every_step", feedback_budget=10), "feedback_budget"),
    (PolicyShapingDQN, dict(consistency="auto"), "consistency"),
    (PolicyShapingDQN, dict(feedback_head_arch=[16]), "feedback_head_arch"),
]


@pytest.mark.parametrize("cls, kwargs, name", ARGUMENTS, ids=[f"{c.__name__}-{n}" for c, _, n in ARGUMENTS])
def test_an_unsupported_argument_is_refused_before_training(cls, kwargs, name, reacher_oracle):
    model = build(cls, **kwargs)
    initial = [p.detach().clone() for p in model.q_net.parameters()]
    with pytest.raises(ValueError, match=refused(name)):
        train_in_lockstep([model], 50, teachers_of(cls, reacher_oracle))
    assert model.num_timesteps == 0 and all(th.equal(a, b) for a, b in zip(initial, model.q_net.parameters()))
    # The same refusal from the arguments alone, and a sweep's run with them goes through the SB3 classes
    with pytest.raises(ValueError, match=refused(name)):
        check_batchable_arguments(cls, {"policy": "MlpPolicy", "env": ENV, **kwargs})
    spec = RunSpec(KINDS[cls], 0, 50, feedback_stop=20, hyperparameters=tuple(sorted(kwargs.items())))
    assert not batchable(spec) and batch_refusal(spec).startswith(f"{name}: ")


def test_the_issues_example_is_refused_naming_its_first_setting(reacher_oracle):
    # Double-DQN targets, ReLU layers and a constant learning rate are what the engine trains: none of these
    model = build(BoltzmannDQN, double_q=False, policy_kwargs=dict(activation_fn=nn.Tanh), learning_rate=lambda progress: 1e-4)
    with pytest.raises(ValueError, match=refused("learning_rate")):
        train_in_lockstep([model], 50)


def labelled(model):
    model.feedback_buffer.add(np.zeros((1, 10), dtype=np.float32), np.zeros(1, dtype=np.int64), np.ones(1), 0)
    return model


def in_half_precision(model):
    model.policy.to(th.float16)
    return model


#: (algorithm, how the model differs, the setting named): what only a built model can show
MODELS = [
    (BoltzmannDQN, lambda: build(BoltzmannDQN, env=gym.make(ENV, torque=0.5)), "env"),
    (BoltzmannDQN, lambda: build(BoltzmannDQN, env=gym.make(ENV, max_episode_steps=20)), "env"),
    (
        BoltzmannDQN,
        lambda: build(BoltzmannDQN, env=gym.wrappers.TransformReward(gym.make(ENV), lambda reward: 2 * reward)),
        "env",
    ),
    (BoltzmannDQN, lambda: build(BoltzmannDQN, env=gym.make("CartPole-v1", max_episode_steps=100)), "env"),
    (BoltzmannDQN, lambda: build(BoltzmannDQN, env=make_vec_env(ENV, n_envs=2)), "n_envs"),
    (PolicyShapingDQN, lambda: build(PolicyShapingDQN, env=VecNormalize(make_vec_env(ENV, n_envs=1))), "VecNormalize"),
    (PolicyShapingDQN, lambda: build(PolicyShapingDQN, policy=SubclassedPolicy), "policy"),
    (PolicyShapingDQN, lambda: build(SubclassedDPS), "algorithm"),
    (BoltzmannQRDQN, lambda: BoltzmannQRDQN("MlpPolicy", ENV, **SMALL), "algorithm"),
    (PolicyShapingQRDQN, lambda: PolicyShapingQRDQN("MlpPolicy", ENV, **SMALL, **FEEDBACK), "algorithm"),
    (BoltzmannDQN, lambda: build(BoltzmannDQN).learn(1), "num_timesteps"),
    (TamerDQN, lambda: labelled(build(TamerDQN)), "feedback_buffer"),
    (BoltzmannDQN, lambda: in_half_precision(build(BoltzmannDQN)), "dtype"),
]


@pytest.mark.parametrize("cls, make, name", MODELS, ids=[f"{c.__name__}-{n}-{i}" for i, (c, _, n) in enumerate(MODELS)])
def test_an_unsupported_model_is_refused_before_training(cls, make, name, reacher_oracle):
    model = make()
    teachers = None if cls in (BoltzmannDQN, BoltzmannQRDQN) else teachers_of(PolicyShapingDQN, reacher_oracle)
    with pytest.raises(ValueError, match=refused(name)):
        train_in_lockstep([model], 50, teachers)


@pytest.mark.parametrize(
    "name, kwargs, other",
    [
        ("buffer_size", {}, dict(buffer_size=200)),
        ("net_arch", {}, dict(policy_kwargs=dict(net_arch=[32]))),
        ("feedback_net_arch", {}, dict(feedback_net_arch=[32])),
        ("n_feedback_heads", {}, dict(n_feedback_heads=3)),
        ("feedback_normalize_observations", {}, dict(feedback_normalize_observations=False)),
        ("target_update_interval", {}, dict(target_update_interval=7)),
    ],
)
def test_a_shared_setting_must_be_the_same_in_every_run_of_a_batch(name, kwargs, other, reacher_oracle):
    models = [build(PolicyShapingDQN, **kwargs), build(PolicyShapingDQN, **other)]
    with pytest.raises(ValueError, match=rf"^{name}: the batched engine implements one value for every run of a batch"):
        train_in_lockstep(models, 50, teachers_of(PolicyShapingDQN, reacher_oracle, 2))
    # ... and a sweep puts such runs in batches of their own
    specs = [RunSpec("dps", 0, 50, hyperparameters=tuple(kw.items())) for kw in (kwargs, other)]
    assert len(make_batches(specs, batch_size=8)) == 2


@pytest.mark.parametrize(
    "make_teacher",
    [
        lambda oracle: SparseTeacher(oracle, 0.5, seed=0),
        lambda oracle: DelayedTeacher(NoisyTeacher(oracle, 0.8, seed=0), 2, 1, seed=0),
        lambda oracle: TeacherPanel([NoisyTeacher(oracle, 0.9, seed=0), NoisyTeacher(oracle, 0.6, seed=1)]),
        lambda oracle: BoltzmannRationalTeacher(oracle, 2.0, seed=0),
        lambda oracle: NoisyTeacher(NoisyTeacher(oracle, 0.9, seed=0), 0.9, seed=1),
        lambda oracle: PeriodicTeacher(SparseTeacher(oracle, 0.5, seed=0), 10),
        lambda oracle: LabelsEverything(),
        lambda oracle: "not a teacher",
    ],
    ids=["sparse", "delayed", "panel", "boltzmann-rational", "noisy-noisy", "periodic-sparse", "own-class", "no-teacher"],
)
def test_an_unsupported_teacher_is_refused_before_training(make_teacher, reacher_oracle):
    teacher = make_teacher(reacher_oracle)
    for cls in (PolicyShapingDQN, TamerDQN):
        with pytest.raises(ValueError, match=refused("teachers")):
            train_in_lockstep([build(cls)], 50, [teacher])
    with pytest.raises(ValueError, match=r"^teachers: the Boltzmann DQN learns from no teacher"):
        train_in_lockstep([build(BoltzmannDQN)], 50, [NoisyTeacher(reacher_oracle, 0.8)])


def test_the_teachers_of_a_batch_label_the_same_steps(reacher_oracle):
    models = [build(PolicyShapingDQN), build(PolicyShapingDQN)]
    asked_once = PeriodicTeacher(NoisyTeacher(reacher_oracle, 0.8, seed=1), 5)
    asked_once.label(np.zeros((1, 10), dtype=np.float32), np.zeros(1, dtype=np.int64))
    fresh = PeriodicTeacher(NoisyTeacher(reacher_oracle, 0.8, seed=0), 5)
    for teachers in ([fresh, PeriodicTeacher(NoisyTeacher(reacher_oracle, 0.8, seed=1), 4)], [fresh, asked_once]):
        with pytest.raises(ValueError, match=r"^teachers: the batched engine implements a batch whose teachers label"):
            check_batchable(models, teachers, 50)
    assert check_batchable(models, [fresh, PeriodicTeacher(NoisyTeacher(reacher_oracle, 0.8, seed=1), 5)], 50) == "dps"


@pytest.mark.parametrize(
    "spec",
    [
        RunSpec("dps", 0, 50, env_id="CartPole-v1", env_kwargs=(("sutton_barto_reward", True),)),
        RunSpec("qrdqn", 0, 50),
        RunSpec("ps_qrdqn", 0, 50),
        RunSpec("dqn", 0, 50, tensorboard_log="tensorboard-runs"),
        RunSpec("dps", 0, 50, teacher=(("sparse_rate", 0.5),)),
        RunSpec("dps", 0, 50, teacher=(("panel", [0.9, 0.6]),)),
        RunSpec("tamer", 0, 50, teacher=(("rationality", 2.0),)),
        RunSpec("dps", 0, 50, teacher=(("delay_steps", 2),)),
        RunSpec("dps", 0, 50, teacher=(("credit_delay", 2),)),
        RunSpec("dps", 0, 50, hyperparameters=(("exploration_fraction", 0.5),)),
        RunSpec("dqn", 0, 50, hyperparameters=(("policy_kwargs", {"share_features_extractor": True}),)),
        RunSpec("dqn", 0, 50, hyperparameters=(("consistency", 0.8),)),
    ],
    ids=lambda spec: (
        spec.run_id
        + "-"
        + repr(spec.teacher or spec.hyperparameters or spec.env_kwargs or spec.env_id or spec.tensorboard_log)
    ),
)
def test_a_run_the_engine_does_not_implement_goes_through_the_sb3_classes(spec):
    assert not batchable(spec) and batch_refusal(spec)


@pytest.mark.parametrize("cls", [BoltzmannDQN, PolicyShapingDQN, TamerDQN])
def test_the_defaults_are_what_the_engine_implements(cls, reacher_oracle):
    kind = KINDS[cls]
    assert check_batchable([build(cls)], teachers_of(cls, reacher_oracle), 50) == kind
    assert check_batchable_arguments(cls, {"policy": "MlpPolicy", "env": ENV}) == kind
    assert batchable(RunSpec(kind, 0, 50)) and batchable(RunSpec(kind, 0, 50, teacher=(("label_every", 10),)))
    # Every argument of the algorithm is in the table, and its default is a value the engine implements
    for name, parameter in inspect.signature(cls).parameters.items():
        if name in ("policy", "env", "teacher", "policy_kwargs", "_init_setup_model"):
            continue
        support = ENGINE_SUPPORT[name]
        assert support.source == "argument" and kind in support.algorithms, name
        assert support.accepts is None or support.accepts(parameter.default), name
    # ... and so is every key of the Q-network policy's keyword arguments
    for name, parameter in inspect.signature(DQNPolicy).parameters.items():
        if name in ("self", "observation_space", "action_space", "lr_schedule"):
            continue
        support = ENGINE_SUPPORT[name]
        assert support.source == "policy_kwargs", name
        assert support.accepts is None or support.accepts(parameter.default), name
    # The values each run has of its own (per-run) may differ in a batch
    per_run = dict(learning_rate=3e-4, gamma=0.9, max_grad_norm=1.0, temperature_initial=10.0, seed=3)
    if kind != "dqn":
        per_run.update(attenuation=0.999, feedback_learning_rate=1e-3, feedback_l2=0.0)
    if kind == "dps":
        per_run.update(consistency=0.7, feedback_bootstrap=0.5)
    assert all(ENGINE_SUPPORT[name].scope == "per-run" for name in per_run)
    models = [build(cls), build(cls, **{k: v for k, v in per_run.items() if k != "seed"})]
    assert check_batchable(models, teachers_of(cls, reacher_oracle, 2), 50) == kind


def test_the_table_covers_every_algorithm_of_the_engine():
    assert set(ALGORITHMS) == {BoltzmannDQN, PolicyShapingDQN, TamerDQN}
    assert {support.scope for support in ENGINE_SUPPORT.values()} == {"per-run", "shared", "ignored"}
    assert {support.source for support in ENGINE_SUPPORT.values()} == {"argument", "policy_kwargs", "model"}
