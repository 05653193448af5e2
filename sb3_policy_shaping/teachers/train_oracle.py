"""
Train the oracle that ships with the package: a DQN on ``DiscreteSparseReacher-v0`` with a dense reward.

    python -m sb3_policy_shaping.teachers.train_oracle [--steps 200000] [--seed 0] [--output DIR]
        [--distance-weight 5] [--name reacher_oracle]

The DQN learns from ``sparse reward - distance_weight * distance`` (the sparse reward alone is too rare for a DQN
to learn from quickly; ``--distance-weight 0`` trains on it all the same, for the ablation of the dense-reward
oracle: ``benchmarks/ablation.py``). Every ``--eval-freq`` steps its greedy policy is evaluated on
``--eval-episodes`` episodes (seeds 10000 and up) and the best checkpoint is kept. The kept model is then measured
on 100 fresh episodes (seeds 0 to 99) on the sparse task, and the model and its card (seed, steps, settings and
figures) are written to ``--output`` (by default the package's ``teachers/data`` folder).
"""

import argparse
import json
import pathlib
import platform
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from sb3_policy_shaping.envs import SPARSE_REACHER_ID, register_envs
from sb3_policy_shaping.teachers.oracles import ORACLE_DIR

#: The DQN settings the bundled oracle was trained with
ORACLE_DQN_SETTINGS: dict[str, Any] = dict(
    learning_rate=5e-4,
    buffer_size=300_000,
    learning_starts=5000,
    batch_size=128,
    gamma=0.98,
    train_freq=2,
    gradient_steps=1,
    target_update_interval=1000,
    exploration_fraction=0.2,
    exploration_final_eps=0.02,
    policy_kwargs=dict(net_arch=[256, 256]),
)


class DenseReacherReward(gym.Wrapper):
    """
    Replaces the sparse reward by ``sparse_weight * sparse - distance_weight * distance`` for training.

    :param env: a ``DiscreteSparseReacher-v0`` environment
    :param distance_weight: weight of the fingertip-target distance
    :param sparse_weight: weight of the sparse goal reward
    """

    def __init__(self, env: gym.Env, distance_weight: float = 5.0, sparse_weight: float = 1.0) -> None:
        super().__init__(env)
        self.distance_weight = distance_weight
        self.sparse_weight = sparse_weight

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, self.sparse_weight * float(reward) - self.distance_weight * info["distance"], terminated, truncated, info


def evaluate_greedy(model: BaseAlgorithm, n_episodes: int = 100, first_seed: int = 0) -> dict[str, float]:
    """
    The greedy policy's figures on the sparse task: the fraction of episodes that reach the goal at least once
    and the mean sparse return (steps at the goal per 50-step episode).

    :param model: the model (anything with ``predict``)
    :param n_episodes: number of episodes, seeded ``first_seed``, ``first_seed + 1``, ...
    :param first_seed: seed of the first episode
    """
    env = gym.make(SPARSE_REACHER_ID)
    returns, reached, final_distances = [], [], []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=first_seed + episode)
        episode_return, at_goal, done = 0.0, False, False
        info: dict[str, Any] = {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            episode_return += float(reward)
            at_goal = at_goal or bool(info["is_success"])
            done = terminated or truncated
        returns.append(episode_return)
        reached.append(at_goal)
        final_distances.append(info["distance"])
    env.close()
    return {
        "reach_rate": float(np.mean(reached)),
        "mean_sparse_return": float(np.mean(returns)),
        "std_sparse_return": float(np.std(returns)),
        "mean_final_distance": float(np.mean(final_distances)),
        "episodes": n_episodes,
        "first_seed": first_seed,
    }


class KeepBestCallback(BaseCallback):
    """Evaluates the greedy policy every ``eval_freq`` steps and keeps a copy of the best parameters."""

    def __init__(self, eval_freq: int, n_episodes: int, verbose: int = 1) -> None:
        super().__init__(verbose)
        self.eval_freq, self.n_episodes = eval_freq, n_episodes
        self.best_return, self.best_step = -np.inf, 0
        self.best_parameters: dict[str, Any] | None = None
        self.start = time.time()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0:
            figures = evaluate_greedy(self.model, self.n_episodes, first_seed=10_000)
            if self.verbose:
                print(
                    f"step {self.num_timesteps}: reach {figures['reach_rate']:.2f}, "
                    f"sparse return {figures['mean_sparse_return']:.2f} ({time.time() - self.start:.0f} s)",
                    flush=True,
                )
            if figures["mean_sparse_return"] > self.best_return:
                self.best_return, self.best_step = figures["mean_sparse_return"], self.num_timesteps
                self.best_parameters = self.model.get_parameters()
        return True


def train_oracle(
    steps: int = 200_000,
    seed: int = 0,
    eval_freq: int = 25_000,
    eval_episodes: int = 50,
    output: pathlib.Path = ORACLE_DIR,
    verbose: int = 1,
    distance_weight: float = 5.0,
    name: str = "reacher_oracle",
) -> dict[str, Any]:
    """
    Train the oracle and write ``<name>.zip`` and ``<name>.json`` (its card) into ``output``.

    :param steps: training steps
    :param seed: random seed
    :param eval_freq: steps between evaluations of the greedy policy (the best checkpoint is kept)
    :param eval_episodes: episodes per evaluation
    :param output: the folder to write into
    :param verbose: 1: print the evaluations
    :param distance_weight: weight (>= 0) of the fingertip-target distance in the training reward (0: the sparse
        reward alone)
    :param name: the file name of the model and its card, without extension
    :return: the card written beside the model
    """
    if not distance_weight >= 0:
        raise ValueError(f"distance_weight must be >= 0, got {distance_weight}")
    if pathlib.Path(output) == ORACLE_DIR and name == "reacher_oracle" and distance_weight != 5.0:
        raise ValueError(
            f"distance_weight: {distance_weight} would overwrite the bundled oracle (trained with 5); give another "
            "name or output folder"
        )
    register_envs()
    th.set_num_threads(1)
    env = DenseReacherReward(gym.make(SPARSE_REACHER_ID), distance_weight=distance_weight)
    model = DQN("MlpPolicy", env, seed=seed, verbose=0, **ORACLE_DQN_SETTINGS)
    keep_best = KeepBestCallback(eval_freq, eval_episodes, verbose)
    model.learn(steps, callback=keep_best)
    if keep_best.best_parameters is not None:
        model.set_parameters(keep_best.best_parameters)
    figures = evaluate_greedy(model, 100, first_seed=0)
    card = {
        "algorithm": "stable_baselines3.DQN",
        "env": SPARSE_REACHER_ID,
        "seed": seed,
        "steps": steps,
        "kept_checkpoint_step": keep_best.best_step,
        "training_reward": f"sparse - {distance_weight:g} * distance" if distance_weight else "sparse",
        "dqn_settings": ORACLE_DQN_SETTINGS,
        "evaluation": figures,
        "versions": {
            "python": platform.python_version(),
            "stable_baselines3": stable_baselines3.__version__,
            "torch": th.__version__,
            "gymnasium": gym.__version__,
        },
        "command": f"python -m sb3_policy_shaping.teachers.train_oracle --steps {steps} --seed {seed}"
        + ("" if distance_weight == 5.0 else f" --distance-weight {distance_weight:g}")
        + ("" if name == "reacher_oracle" else f" --name {name}")
        + f" --eval-freq {eval_freq} --eval-episodes {eval_episodes}"
        + ("" if pathlib.Path(output) == ORACLE_DIR else f" --output {output}"),
    }
    output.mkdir(parents=True, exist_ok=True)
    model.save(output / f"{name}.zip")
    (output / f"{name}.json").write_text(json.dumps(card, indent=2) + "\n")
    if verbose:
        print(json.dumps(card["evaluation"], indent=2))
    return card


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="sb3-policy-shaping train-oracle", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=200_000, help="training steps (default: 200000, as the bundled oracle)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--eval-freq", type=int, default=25_000, help="steps between evaluations (default: 25000)")
    parser.add_argument("--eval-episodes", type=int, default=50, help="episodes per evaluation (default: 50)")
    parser.add_argument("--output", type=pathlib.Path, default=ORACLE_DIR, help=f"output folder (default: {ORACLE_DIR})")
    parser.add_argument(
        "--distance-weight", type=float, default=5.0, help="weight of the distance in the reward (0: sparse; default 5)"
    )
    parser.add_argument("--name", default="reacher_oracle", help="name of the files (default: reacher_oracle)")
    args = parser.parse_args(argv)
    for name in ("steps", "eval_freq", "eval_episodes"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    if not args.distance_weight >= 0:
        parser.error(f"--distance-weight must be >= 0, got {args.distance_weight}")
    settings = dict(distance_weight=args.distance_weight, name=args.name)
    train_oracle(args.steps, args.seed, args.eval_freq, args.eval_episodes, args.output, **settings)
    return 0


if __name__ == "__main__":
    sys.exit(main())
