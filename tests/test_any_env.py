"""The command line on another task than the sparse Reacher: train --env, --env-kwargs, --oracle, --oracle-rule."""

import json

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
        (["--env", "CartPole-v0"], "--oracle: no oracle is bundled for 'CartPole-v0'"),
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


def test_the_batched_engine_takes_a_run_on_another_env_and_refuses_env_kwargs():
    from sb3_policy_shaping.experiments.sweep import batch_refusal

    assert batch_refusal(RunSpec("dps", seed=0)) is None
    assert batch_refusal(RunSpec("dps", seed=0, env_id="CartPole-v1")) is None  # (another env: in copies)
    assert batch_refusal(RunSpec("dqn", seed=0, env_id="Acrobot-v1")) is None
    refusal = batch_refusal(RunSpec("dps", seed=0, env_kwargs=(("goal_radius", 0.05),)))
    assert refusal.startswith("env_kwargs: the batched engine runs its env as registered")


def test_every_bundled_oracle_has_its_card_is_small_and_beats_random():
    import json

    import gymnasium as gym

    from sb3_policy_shaping.teachers.oracles import bundled_oracles, load_bundled_oracle

    oracles = bundled_oracles()
    assert {"DiscreteSparseReacher-v0", "CartPole-v1", "Acrobot-v1", "MountainCar-v0", "LunarLander-v3"} <= set(oracles)
    for env_id, path in oracles.items():
        card = json.loads(path.with_suffix(".json").read_text())
        assert card["env"] == env_id and card["command"].startswith(("sb3-policy-shaping train-oracle", "python -m"))
        assert path.stat().st_size <= 1.2e6, (env_id, path.stat().st_size)  # (no optimizer moments, no buffer)
        if env_id != "DiscreteSparseReacher-v0":  # (its card predates the comparison: its reach rate is 1.0)
            assert card["better_than_random"] and card["evaluation"]["p_better_than_random"] < 0.05
        oracle = load_bundled_oracle(env_id)
        env = gym.make(env_id)
        assert oracle.observation_space.shape == env.observation_space.shape
        assert oracle.model.action_space.n == env.action_space.n


def test_train_on_a_task_with_a_bundled_oracle(capsys):
    assert main(["train", "--env", "CartPole-v1", "--steps", "300", "--feedback-stop", "100"]) == 0
    assert "DPS on CartPole-v1" in capsys.readouterr().out


def test_train_oracle_writes_a_card_and_refuses_to_call_a_random_policy_an_oracle(tmp_path, capsys):
    from sb3_policy_shaping.teachers.train_oracle import main as train_oracle_main

    argv = ["--env", "CartPole-v1", "--eval-freq", "1000", "--eval-episodes", "3", "--output", str(tmp_path)]
    assert train_oracle_main([*argv, "--steps", "3000"]) == 0
    card = json.loads((tmp_path / "CartPole-v1_oracle.json").read_text())
    assert card["better_than_random"] and card["evaluation"]["episodes"] == 100
    assert card["command"].startswith("sb3-policy-shaping train-oracle --env CartPole-v1 --steps 3000")
    # 20 steps train nothing (learning starts at 1000): its greedy policy is no better than random
    assert train_oracle_main([*argv, "--steps", "20", "--name", "untrained"]) == 1
    assert "NOT an oracle" in capsys.readouterr().err
    assert json.loads((tmp_path / "untrained.json").read_text())["better_than_random"] is False
    with pytest.raises(SystemExit):
        train_oracle_main(["--env", "Pendulum-v1", "--output", str(tmp_path)])
    assert "--env: 'Pendulum-v1' has Box" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_oracle_main(["--env", "CartPole-v1", "--reward", "reacher_dense", "--output", str(tmp_path)])
    assert "--reward: reacher_dense is the sparse Reacher's dense reward" in capsys.readouterr().err


def test_sweep_and_report_on_another_env(tmp_path, capsys):
    output = tmp_path / "sweep"
    argv = ["sweep", "--scale", "smoke", "--steps", "200", "--feedback-stop", "50", "--correctness", "1.0", "--quiet"]
    assert main([*argv, "--env", "CartPole-v1", "--output", str(output)]) == 0
    protocol = json.loads((output / "protocol.json").read_text())
    assert protocol["env_id"] == "CartPole-v1" and protocol["env_kwargs"] == {} and protocol["teacher"] == {}
    runs = [json.loads(path.read_text()) for path in sorted((output / "runs").glob("*.json"))]
    assert runs and {run["spec"]["env_id"] for run in runs} == {"CartPole-v1"} and all(r["status"] == "ok" for r in runs)
    assert main(["report", "--output", str(output)]) == 0
    summary = (output / "report" / "summary_best.md").read_text()
    assert "mean episode return" in summary and "nan" not in summary.split("mean episode return")[1]
    capsys.readouterr()
    with pytest.raises(SystemExit, match=r"--env: the sweep in .* is on 'CartPole-v1', not 'Acrobot-v1'"):
        main(["report", "--output", str(output), "--env", "Acrobot-v1"])
    # The same sweep again resumes it; on another env it is refused
    assert main([*argv, "--env", "CartPole-v1", "--output", str(output)]) == 0
    with pytest.raises(SystemExit, match="holds a sweep with another protocol"):
        main([*argv, "--env", "CartPole-v1", "--env-kwargs", "sutton_barto_reward=true", "--output", str(output)])
    assert "--oracle: no oracle is bundled for 'CartPole-v0'" in cli_error(capsys, [*argv, "--env", "CartPole-v0"])


def test_a_sweep_written_before_the_env_was_in_its_protocol_resumes(tmp_path):
    from sb3_policy_shaping.experiments.protocol import SCALES, Protocol

    protocol = Protocol(**SCALES["smoke"])
    old = protocol.as_dict()
    for name in ("env_id", "env_kwargs", "teacher"):
        del old[name]
    assert Protocol.from_dict(old) == protocol


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
def test_batched_copies_step_as_sb3s_dummy_vec_env(env_id):
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_policy_shaping.envs.batched_gym import BatchedGymEnv

    n_envs, seed = 3, 10
    vec_env = make_vec_env(env_id, n_envs=n_envs, seed=seed)  # env i is seeded with seed + i
    batched = BatchedGymEnv(env_id, n_envs)
    observations = batched.reset([seed + index for index in range(n_envs)])
    np.testing.assert_array_equal(observations, vec_env.reset())
    rng = np.random.default_rng(1)
    n_dones = 0
    for _ in range(600):
        actions = rng.integers(0, batched.action_space.n, n_envs)
        observations, rewards, terminated, truncated, info = batched.step(actions)
        vec_observations, vec_rewards, vec_dones, vec_infos = vec_env.step(actions)
        np.testing.assert_array_equal(observations, vec_observations)
        np.testing.assert_array_equal(rewards, vec_rewards)
        np.testing.assert_array_equal(info["dones"], vec_dones)
        for index in np.flatnonzero(vec_dones):
            np.testing.assert_array_equal(info["terminal_observations"][index], vec_infos[index]["terminal_observation"])
            assert truncated[index] == vec_infos[index]["TimeLimit.truncated"] or terminated[index]
        n_dones += int(vec_dones.sum())
    assert n_dones >= n_envs  # (episodes ended, and the copies went on in new ones)


def test_the_batched_engine_runs_a_registered_env_and_refuses_what_it_cannot():
    import gymnasium as gym

    from sb3_policy_shaping import BoltzmannDQN
    from sb3_policy_shaping.engine import check_batchable_arguments
    from sb3_policy_shaping.envs.batched_gym import BatchedGymEnv

    assert check_batchable_arguments(BoltzmannDQN, {"policy": "MlpPolicy", "env": "CartPole-v1"}) == "dqn"
    with pytest.raises(ValueError, match="env"):
        check_batchable_arguments(BoltzmannDQN, {"policy": "MlpPolicy", "env": "Pendulum-v1"})
    with pytest.raises(ValueError, match="env"):
        check_batchable_arguments(BoltzmannDQN, {"policy": "MlpPolicy", "env": "NoSuchEnv-v0"})
    with pytest.raises(ValueError, match="env_id: 'Pendulum-v1' has Box"):
        BatchedGymEnv("Pendulum-v1", 2)
    with pytest.raises(ValueError, match="n_envs must be an integer >= 1"):
        BatchedGymEnv("CartPole-v1", 0)
    batched = BatchedGymEnv("CartPole-v1", 2)
    with pytest.raises(RuntimeError, match="reset"):
        batched.step(np.array([0, 1]))
    batched.reset([0, None])
    with pytest.raises(ValueError, match=r"actions must be in \[0, 1\]"):
        batched.step(np.array([0, 2]))
    with pytest.raises(ValueError, match="seeds must hold one seed per copy"):
        batched.reset([0])
    assert gym.spec("CartPole-v1").max_episode_steps == 500
