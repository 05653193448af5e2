"""
Bad input gets a ValueError that names the parameter and its range, before any training; a parameter an algorithm
does not take, a TypeError that names it.
"""

import gymnasium as gym
import pytest
from stable_baselines3 import DQN

from sb3_policy_shaping import SPARSE_REACHER_ID, BoltzmannDQN, PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN
from sb3_policy_shaping.teachers import QValueOracle

from .conftest import first_action_teacher


@pytest.mark.parametrize(
    "kwargs,message",
    [
        (dict(consistency=1.5), r"consistency must be in \[0, 1\]"),
        (dict(consistency=-0.1), r"consistency must be in \[0, 1\]"),
        (dict(attenuation=1.0), r"attenuation must be in the open interval \(0, 1\)"),
        (dict(attenuation=0.0), r"attenuation must be in the open interval \(0, 1\)"),
        (dict(attenuation=-3.0), r"attenuation"),
        (dict(temperature_initial=0.0), "temperature_initial must be > 0"),
        (dict(temperature_final=-1.0), "temperature_final must be > 0"),
        (dict(temperature_decay=0.0), "temperature_decay must be > 0"),
        (dict(n_feedback_heads=0), "n_feedback_heads .* >= 1"),
        (dict(feedback_stop=-1), "feedback_stop must be an integer >= 0"),
        (dict(feedback_learning_rate=0.0), "feedback_learning_rate must be > 0"),
        (dict(feedback_l2=-1e-3), "feedback_l2 must be >= 0"),
        (dict(feedback_batch_size=0), "feedback_batch_size must be an integer >= 1"),
        (dict(feedback_train_freq=0), "feedback_train_freq must be an integer >= 1"),
        (dict(feedback_normalize_observations="yes"), "feedback_normalize_observations must be True or False"),
        (dict(policy_kwargs=dict(n_feedback_heads=3)), "n_feedback_heads: give it as an argument"),
    ],
)
@pytest.mark.parametrize("algo", [PolicyShapingDQN, PolicyShapingQRDQN, TamerDQN])
def test_feedback_algorithms_bad_parameters(algo, kwargs, message):
    given = set(kwargs) | set(kwargs.get("policy_kwargs", {}))
    error = ValueError
    not_tamer = {"consistency", "n_feedback_heads"} & given
    if algo is TamerDQN and not_tamer:
        # DQN-TAMER has no consistency and no ensemble: it refuses them as any unexpected keyword argument
        (name,) = not_tamer
        error, message = TypeError, rf"unexpected keyword argument '{name}'"
    with pytest.raises(error, match=message):
        algo("MlpPolicy", "CartPole-v1", **kwargs)


@pytest.mark.parametrize("algo", [BoltzmannDQN, PolicyShapingDQN, TamerDQN, PolicyShapingQRDQN])
def test_temperatures_and_action_space(algo):
    with pytest.raises(ValueError, match="temperature_initial must be > 0"):
        algo("MlpPolicy", "CartPole-v1", temperature_initial=-5)
    with pytest.raises(ValueError, match="action space must be Discrete"):
        algo("MlpPolicy", "Pendulum-v1")


@pytest.mark.parametrize("algo", [PolicyShapingDQN, TamerDQN, PolicyShapingQRDQN])
def test_teacher_with_other_observations(algo):
    cartpole_oracle = QValueOracle(DQN("MlpPolicy", "CartPole-v1"))
    with pytest.raises(ValueError, match=r"teacher: its observation shape \(4,\) differs from the environment's \(10,\)"):
        algo("MlpPolicy", SPARSE_REACHER_ID, teacher=cartpole_oracle)


def test_teacher_given_at_load_is_checked_before_training(tmp_path):
    model = PolicyShapingDQN("MlpPolicy", SPARSE_REACHER_ID, teacher=first_action_teacher, learning_starts=10)
    model.learn(20)
    model.save(tmp_path / "dps")
    cartpole_oracle = QValueOracle(DQN("MlpPolicy", "CartPole-v1"))
    with pytest.raises(ValueError, match="teacher: its observation shape"):
        PolicyShapingDQN.load(tmp_path / "dps", env=gym.make(SPARSE_REACHER_ID), teacher=cartpole_oracle)
    # A teacher set by hand is checked when learn starts
    loaded = PolicyShapingDQN.load(tmp_path / "dps", env=gym.make(SPARSE_REACHER_ID))
    loaded.teacher = cartpole_oracle
    with pytest.raises(ValueError, match="teacher: its observation shape"):
        loaded.learn(20, reset_num_timesteps=False)
    assert loaded.num_timesteps == 20  # nothing ran


def test_not_a_teacher():
    with pytest.raises(TypeError, match="teacher must have a label"):
        PolicyShapingDQN("MlpPolicy", "CartPole-v1", teacher="oracle")


@pytest.mark.parametrize("cls", [PolicyShapingDQN, TamerDQN])
@pytest.mark.parametrize("arguments", [dict(gradient_steps=0), dict(batch_size=0), dict(gradient_steps=1.5)])
def test_train_feedback_refuses_a_bad_number_of_steps_or_batch_size(cls, arguments):
    model = cls("MlpPolicy", "CartPole-v1", seed=0)
    name = next(iter(arguments))
    with pytest.raises(ValueError, match=f"{name} must be an integer >= 1"):
        model.train_feedback(**arguments)


def test_train_feedback_takes_whole_numbers_given_as_floats():
    model = PolicyShapingDQN("MlpPolicy", "CartPole-v1", teacher=first_action_teacher, seed=0)
    model.learn(40)
    assert model.train_feedback(gradient_steps=2.0, batch_size=8.0) > 0.0
