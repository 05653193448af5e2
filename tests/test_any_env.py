"""The command line on another task than the sparse Reacher: train --env, --env-kwargs, --oracle, --oracle-rule."""

import numpy as np
import pytest
from sb3_contrib import QRDQN
from stable_baselines3 import DQN

from sb3_policy_shaping import PolicyShapingDQN
from sb3_policy_shaping.cli import main
from sb3_policy_shaping.experiments.runs import RunSpec, load_oracle, load_q_model, make_model
from tests.conftest import cli_error


@pytest.fixture(scope="module")
def cartpole_oracles(tmp_path_factory):
    """Oracles of CartPole saved by SB3's DQN, sb3-contrib's QR-DQN and this package's DPS (a few steps each: their
    labels need not be good here, only readable)."""
    folder = tmp_path_factory.mktemp("oracles")
    paths = {}
    for name, cls in (("dqn", DQN), ("qrdqn", QRDQN), ("dps", PolicyShapingDQN)):
        model = cls("MlpPolicy", "CartPole-v1", learning_starts=10, buffer_size=500, seed=0)
        model.learn(50)
        paths[name] = folder / f"{name}.zip"
        model.save(paths[name])
    return paths


def test_train_on_another_env_with_its_oracle(cartpole_oracles, capsys):
    assert main(["train", "--env", "CartPole-v1", "--algorithm", "dqn", "--steps", "300"]) == 0
    assert "DQN (Boltzmann) on CartPole-v1" in capsys.readouterr().out
    for algorithm in ("dps", "tamer"):
        argv = ["train", "--env", "CartPole-v1", "--algorithm", algorithm, "--steps", "300", "--feedback-stop", "100"]
        assert main([*argv, "--oracle", str(cartpole_oracles["dqn"])]) == 0
        out = capsys.readouterr().out
        assert "on CartPole-v1" in out and "feedback: 100 labels" in out
    argv = ["train", "--env", "CartPole-v1", "--steps", "200", "--feedback-stop", "50", "--oracle-rule", "greedy"]
    assert main([*argv, "--oracle", str(cartpole_oracles["qrdqn"]), "--env-kwargs", "sutton_barto_reward=true"]) == 0


@pytest.mark.parametrize("name", ["dqn", "qrdqn", "dps"])
def test_an_oracle_is_any_saved_model_with_q_values(cartpole_oracles, name):
    oracle = load_oracle(RunSpec("dps", seed=0, env_id="CartPole-v1", teacher=(("oracle", str(cartpole_oracles[name])),)))
    observations = np.random.default_rng(0).normal(size=(20, 4)).astype(np.float32)
    optimal = oracle.optimal_actions(observations)
    assert optimal.shape == (20, 2) and optimal.any(axis=1).all()
    q_values = oracle.q_values(observations)
    greedy = load_oracle(
        RunSpec(
            "dps",
            seed=0,
            env_id="CartPole-v1",
            teacher=(("oracle", str(cartpole_oracles[name])), ("oracle_tolerance", 0.0)),
        )
    )
    # The greedy rule: only the best action (ties aside), the paper's rule: within 2.5% of it
    np.testing.assert_array_equal(greedy.optimal_actions(observations), q_values >= q_values.max(axis=1, keepdims=True))
    assert (optimal >= greedy.optimal_actions(observations)).all()


def test_a_run_on_another_env_keeps_its_env_kwargs():
    spec = RunSpec("dqn", seed=1, steps=100, env_id="CartPole-v1", env_kwargs=(("sutton_barto_reward", True),))
    assert RunSpec.from_dict(spec.to_dict()) == spec
    assert RunSpec.from_dict({k: v for k, v in spec.to_dict().items() if k != "env_kwargs"}).env_kwargs == ()  # (older files)
    model, _, _ = make_model(spec)
    assert model.env.envs[0].unwrapped._sutton_barto_reward is True


def test_load_q_model_names_what_it_cannot_read(tmp_path):
    with pytest.raises(ValueError, match="oracle: no saved model at"):
        load_q_model(tmp_path / "missing.zip")
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="is not a saved DQN, QR-DQN or model of this package"):
        load_q_model(tmp_path / "junk.zip")


@pytest.mark.parametrize(
    "argv, error",
    [
        (["--env", "NoSuchEnv-v0"], "--env: Environment `NoSuchEnv` doesn't exist"),
        (["--env", "Pendulum-v1"], "--env: 'Pendulum-v1' has Box"),
        (["--env", "CartPole-v1"], "--oracle: no oracle is bundled for 'CartPole-v1'"),
        (["--env", "CartPole-v1", "--oracle", "missing.zip"], "--oracle: no saved model at 'missing.zip'"),
        (["--env", "CartPole-v1", "--env-kwargs", "bogus=1"], "--env-kwargs: cannot make 'CartPole-v1'"),
        (["--env", "CartPole-v1", "--env-kwargs", "bogus"], "--env-kwargs: expected NAME=VALUE"),
        (["--oracle-rule", "best"], "--oracle-rule: invalid choice"),
    ],
)
def test_bad_env_and_oracle_options_are_one_line_errors(capsys, argv, error):
    assert error in cli_error(capsys, ["train", "--steps", "100", *argv])


def test_an_oracle_of_other_spaces_is_refused_naming_the_option(capsys):
    from sb3_policy_shaping.teachers.oracles import REACHER_ORACLE_PATH

    error = cli_error(capsys, ["train", "--env", "CartPole-v1", "--oracle", str(REACHER_ORACLE_PATH)])
    assert "--oracle: its spaces (observations (10,), 5 actions) do not match 'CartPole-v1'" in error


def test_the_batched_engine_refuses_a_run_on_another_env_or_with_env_kwargs():
    from sb3_policy_shaping.experiments.sweep import batch_refusal

    assert batch_refusal(RunSpec("dps", seed=0)) is None
    assert "env" in batch_refusal(RunSpec("dps", seed=0, env_id="CartPole-v1"))
    refusal = batch_refusal(RunSpec("dps", seed=0, env_kwargs=(("goal_radius", 0.05),)))
    assert refusal.startswith("env_kwargs: the batched engine runs its env as registered")
