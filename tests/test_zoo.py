"""The rl-zoo3 wrapper: YAML runs of every algorithm, enjoy, Optuna, and bad YAML."""

import pathlib

import pytest

from sb3_policy_shaping.zoo import ZOO_NAMES, OracleFeedbackCallback, zoo_algorithms
from sb3_policy_shaping.zoo.__main__ import main as zoo_main

FEEDBACK = "\n".join(
    [
        "  callback:",
        "    - sb3_policy_shaping.zoo.OracleFeedbackCallback:",
        "        oracle: {oracle}",
        "        correctness: {correctness}",
        "        seed: 0",
        "        feedback_stop: 150",
    ]
)


def write_config(path: pathlib.Path, algo: str, oracle: str = "reacher_oracle", correctness: float = 0.75) -> pathlib.Path:
    lines = [
        "DiscreteSparseReacher-v0:",
        "  n_timesteps: 300",
        "  policy: 'MlpPolicy'",
        "  learning_starts: 50",
        "  buffer_size: 1000",
    ]
    if algo == "ps_qrdqn":
        lines.append("  policy_kwargs: 'dict(n_quantiles=10)'")
    if algo not in ("boltzmann_dqn", "boltzmann_qrdqn"):
        lines.append(FEEDBACK.format(oracle=oracle, correctness=correctness))
    path.write_text("\n".join(lines) + "\n")
    return path


def scalar_tags(folder: pathlib.Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags: set[str] = set()
    for events_file in folder.rglob("events.out.tfevents.*"):
        accumulator = EventAccumulator(str(events_file))
        accumulator.Reload()
        tags |= set(accumulator.Tags()["scalars"])
    return tags


def test_algorithms_are_registered():
    algorithms = zoo_algorithms()
    assert set(ZOO_NAMES) <= set(algorithms) and "dqn" in algorithms
    for name in ZOO_NAMES:
        assert (pathlib.Path(__file__).parents[1] / "zoo_configs" / f"{name}.yml").exists()


@pytest.mark.parametrize("algo", ZOO_NAMES)
def test_yaml_train_and_enjoy(tmp_path, algo):
    config = write_config(tmp_path / "config.yml", algo)
    logs, tensorboard = tmp_path / "logs", tmp_path / "tb"
    common = ["--algo", algo, "--env", "DiscreteSparseReacher-v0", "-f", str(logs)]
    zoo_main(["train", *common, "-conf", str(config), "-tb", str(tensorboard), "--seed", "0", "--eval-freq", "-1"])
    model_path = logs / algo / "DiscreteSparseReacher-v0_1" / "DiscreteSparseReacher-v0.zip"
    assert model_path.exists()
    model = zoo_algorithms()[algo].load(model_path)
    assert model.num_timesteps == 300
    tags = scalar_tags(tensorboard)
    assert "shaping/temperature" in tags and "rollout/ep_rew_mean" in tags
    if algo not in ("boltzmann_dqn", "boltzmann_qrdqn"):
        assert {"feedback/labels", "feedback/loss", "feedback/positive_rate"} <= tags
        assert len(model.feedback_buffer) == 0  # not saved in the model; 150 labels were given
    if algo in ("ps_dqn", "ps_qrdqn"):
        assert "shaping/beta" in tags
    if algo == "tamer_dqn":
        assert "tamer/alpha_h" in tags
    zoo_main(["enjoy", *common, "-n", "60", "--no-render", "--exp-id", "1"])


def test_optimize_two_trials(tmp_path, capsys):
    config = write_config(tmp_path / "config.yml", "ps_dqn")
    zoo_main(
        ["train", "--algo", "ps_dqn", "--env", "DiscreteSparseReacher-v0", "-conf", str(config), "-f", str(tmp_path)]
        + ["-n", "200", "-optimize", "--n-trials", "2", "--n-jobs", "1", "--eval-episodes", "1", "--n-evaluations", "1"]
        + ["--sampler", "random", "--pruner", "none", "--seed", "0"]
    )
    output = capsys.readouterr().out
    assert "Number of finished trials:  2" in output
    assert "feedback_learning_rate" in output and "attenuation" in output


def test_bad_yaml(tmp_path):
    with pytest.raises(ValueError, match="oracle: 'no_such_oracle' is neither a known oracle"):
        zoo_main(
            ["train", "--algo", "ps_dqn", "--env", "DiscreteSparseReacher-v0", "-f", str(tmp_path)]
            + ["-conf", str(write_config(tmp_path / "a.yml", "ps_dqn", oracle="no_such_oracle"))]
        )
    with pytest.raises(ValueError, match=r"correctness must be in \[0, 1\]"):
        zoo_main(
            ["train", "--algo", "ps_dqn", "--env", "DiscreteSparseReacher-v0", "-f", str(tmp_path)]
            + ["-conf", str(write_config(tmp_path / "b.yml", "ps_dqn", correctness=1.5))]
        )
    with pytest.raises(ValueError, match="unknown arguments"):
        OracleFeedbackCallback(oracle="reacher_oracle", correctnes=0.7)


@pytest.mark.parametrize("algo", ZOO_NAMES)
def test_shipped_configs(tmp_path, algo):
    """zoo_configs/<algo>.yml holds the sparse Reacher (the paper's settings) and CartPole, and runs as it is."""
    import yaml

    config = pathlib.Path(__file__).parents[1] / "zoo_configs" / f"{algo}.yml"
    hyperparams = yaml.load(config.read_text(), Loader=yaml.UnsafeLoader)  # as rl-zoo3 reads it
    assert set(hyperparams) == {"DiscreteSparseReacher-v0", "CartPole-v1"}
    reacher = hyperparams["DiscreteSparseReacher-v0"]
    assert reacher["learning_rate"] == 1e-4 and reacher["target_update_interval"] == 2500
    if algo not in ("boltzmann_dqn", "boltzmann_qrdqn"):
        (teacher,) = reacher["callback"]
        assert teacher["sb3_policy_shaping.zoo.OracleFeedbackCallback"]["oracle"] == "reacher_oracle"
    # The default configuration file is found without -conf
    zoo_main(["train", "--algo", algo, "--env", "CartPole-v1", "-n", "100", "-f", str(tmp_path), "--eval-freq", "-1"])
    assert (tmp_path / algo / "CartPole-v1_1" / "CartPole-v1.zip").exists()


def test_the_teaching_page_named_in_yaml(tmp_path, capsys):
    """HumanFeedbackCallback under ``callback:`` in an rl-zoo3 YAML file, as TeacherFeedbackCallback would be."""
    config = tmp_path / "config.yml"
    config.write_text(
        "\n".join(
            [
                "DiscreteSparseReacher-v0:",
                "  n_timesteps: 200",
                "  policy: 'MlpPolicy'",
                "  learning_starts: 50",
                "  buffer_size: 1000",
                "  callback:",
                "    - sb3_policy_shaping.human.HumanFeedbackCallback:",
                "        wait_for_viewer: false",
                "        feedback_stop: 100",
                "        trainer: 'zoo'",
            ]
        )
        + "\n"
    )
    logs = tmp_path / "logs"
    zoo_main(
        ["train", "--algo", "ps_dqn", "--env", "DiscreteSparseReacher-v0", "-f", str(logs), "-conf", str(config)]
        + ["--seed", "0", "--eval-freq", "-1", "--env-kwargs", "render_mode:'rgb_array'"]
    )
    assert "Open http://127.0.0.1:" in capsys.readouterr().out  # the page was served (nobody came)
    model = zoo_algorithms()["ps_dqn"].load(logs / "ps_dqn" / "DiscreteSparseReacher-v0_1" / "DiscreteSparseReacher-v0.zip")
    assert model.num_timesteps == 200
