"""
Train an oracle: a DQN (or QR-DQN) whose Q-values label actions optimal, for the sparse Reacher (the one that ships
with the package) or any Gymnasium env with discrete actions.

    sb3-policy-shaping train-oracle [--env DiscreteSparseReacher-v0] [--algorithm dqn] [--reward NAME] [--steps N]
        [--seed 0] [--output oracles] [--name NAME]

On the sparse Reacher the DQN learns from ``sparse reward - distance_weight * distance`` (``--reward reacher_dense``,
its default: the sparse reward alone is too rare for a DQN to learn from quickly; ``--distance-weight 0`` trains on
it all the same, for the ablation of the dense-reward oracle: ``benchmarks/ablation.py``). On another env it learns
from the env's own reward (``--reward env``), or from a reward wrapper named ``module:Class``. The settings are the
bundled tasks' (``TASK_SETTINGS``: the Reacher's own, rl-zoo3's tuned ones for the classic-control tasks), SB3's
defaults otherwise. Every ``--eval-freq`` steps its greedy policy is evaluated on ``--eval-episodes`` episodes (seeds
10000 and up) and the best checkpoint is kept. The kept model is then measured on 100 fresh episodes (seeds 0 to
99), beside a random policy on the same episodes; the model and its card (settings, figures, the command) are
written to ``--output`` (``oracles/`` by default; the package's ``teachers/data`` holds the bundled ones). An oracle
whose greedy return is not better than the random policy's (one-sided Welch p < 0.05) is written with
``"better_than_random": false`` and the command exits with status 1.
"""

import argparse
import copy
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

#: rl-zoo3's tuned DQN settings (hyperparams/dqn.yml, rl-zoo3 2.9) for the classic-control tasks, and their steps
_ZOO_ACROBOT = dict(
    learning_rate=6.3e-4,
    batch_size=128,
    buffer_size=50_000,
    learning_starts=0,
    gamma=0.99,
    target_update_interval=250,
    train_freq=4,
    gradient_steps=-1,
    exploration_fraction=0.12,
    exploration_final_eps=0.1,
    policy_kwargs=dict(net_arch=[256, 256]),
)
TASK_SETTINGS: dict[str, tuple[int, dict[str, Any]]] = {
    SPARSE_REACHER_ID: (200_000, ORACLE_DQN_SETTINGS),
    "CartPole-v1": (
        50_000,
        dict(
            learning_rate=2.3e-3,
            batch_size=64,
            buffer_size=100_000,
            learning_starts=1000,
            gamma=0.99,
            target_update_interval=10,
            train_freq=256,
            gradient_steps=128,
            exploration_fraction=0.16,
            exploration_final_eps=0.04,
            policy_kwargs=dict(net_arch=[256, 256]),
        ),
    ),
    "Acrobot-v1": (100_000, _ZOO_ACROBOT),
    "MountainCar-v0": (
        120_000,
        dict(
            learning_rate=4e-3,
            batch_size=128,
            buffer_size=10_000,
            learning_starts=1000,
            gamma=0.98,
            target_update_interval=600,
            train_freq=16,
            gradient_steps=8,
            exploration_fraction=0.2,
            exploration_final_eps=0.07,
            policy_kwargs=dict(net_arch=[256, 256]),
        ),
    ),
    "LunarLander-v3": (100_000, _ZOO_ACROBOT),
}

#: What ``--reward`` names besides ``module:Class``: the env's own reward, or the Reacher's dense one
REWARDS = ("env", "reacher_dense")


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


def evaluate_episodes(
    policy: Any, env_id: str, n_episodes: int = 100, first_seed: int = 0, env_kwargs: dict[str, Any] | None = None
) -> np.ndarray:
    """
    The return of each of ``n_episodes`` episodes (seeded ``first_seed``, ``first_seed + 1``, ...) of ``policy``
    (``policy(observation, rng) -> action``) on the env's own reward.
    """
    env = gym.make(env_id, **(env_kwargs or {}))
    rng = np.random.default_rng(first_seed)
    returns = []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=first_seed + episode)
        env.action_space.seed(first_seed + episode)
        episode_return, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs, rng))
            episode_return += float(reward)
            done = terminated or truncated
        returns.append(episode_return)
    env.close()
    return np.asarray(returns)


def oracle_figures(model: BaseAlgorithm, env_id: str, n_episodes: int = 100) -> dict[str, Any]:
    """
    An oracle's greedy return over ``n_episodes`` fresh episodes (seeds 0, 1, ...), beside a random policy's on the
    same episodes, and whether it is better (one-sided Welch p < 0.05); on the sparse Reacher, also
    ``evaluate_greedy``'s figures.
    """
    from scipy import stats

    greedy = evaluate_episodes(lambda obs, rng: model.predict(obs, deterministic=True)[0], env_id, n_episodes)
    n_actions = int(model.action_space.n)  # type: ignore[attr-defined]
    random = evaluate_episodes(lambda obs, rng: int(rng.integers(n_actions)), env_id, n_episodes)
    if np.allclose(greedy, random):
        p_value = 1.0
    else:
        p_value = float(stats.ttest_ind(greedy, random, equal_var=False, alternative="greater").pvalue)
    figures: dict[str, Any] = {
        "mean_return": float(greedy.mean()),
        "std_return": float(greedy.std()),
        "random_mean_return": float(random.mean()),
        "random_std_return": float(random.std()),
        "p_better_than_random": p_value,
        "better_than_random": bool(p_value < 0.05 and greedy.mean() > random.mean()),
        "episodes": n_episodes,
        "first_seed": 0,
    }
    if env_id == SPARSE_REACHER_ID:
        figures.update(evaluate_greedy(model, n_episodes, first_seed=0))
    return figures


def reward_wrapper(reward: str, env_id: str, distance_weight: float) -> Any:
    """The wrapper ``--reward`` names (``None``: the env's own reward), checked against the env."""
    if reward == "env":
        return None
    if reward == "reacher_dense":
        if env_id != SPARSE_REACHER_ID:
            raise ValueError(f"reward: reacher_dense is the sparse Reacher's dense reward, not {env_id!r}'s")
        return lambda env: DenseReacherReward(env, distance_weight=distance_weight)
    module_name, separator, class_name = reward.partition(":")
    if not separator:
        raise ValueError(f"reward must be one of {REWARDS} or module:Class (a gymnasium.Wrapper), got {reward!r}")
    import importlib

    try:
        wrapper = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as error:
        raise ValueError(f"reward: cannot import {reward!r} ({error})") from None
    if not (isinstance(wrapper, type) and issubclass(wrapper, gym.Wrapper)):
        raise ValueError(f"reward: {reward!r} is not a gymnasium.Wrapper class")
    return wrapper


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
    """Evaluates the greedy policy every ``eval_freq`` steps and keeps a copy of the best parameters (the sparse
    Reacher: by its sparse return; another env: by its own return)."""

    def __init__(self, eval_freq: int, n_episodes: int, verbose: int = 1, env_id: str = SPARSE_REACHER_ID) -> None:
        super().__init__(verbose)
        self.eval_freq, self.n_episodes, self.env_id = eval_freq, n_episodes, env_id
        self.best_return, self.best_step = -np.inf, 0
        self.best_parameters: dict[str, Any] | None = None
        self.start = time.time()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0:
            if self.env_id == SPARSE_REACHER_ID:
                figures = evaluate_greedy(self.model, self.n_episodes, first_seed=10_000)
                score = figures["mean_sparse_return"]
                said = f"reach {figures['reach_rate']:.2f}, sparse return {score:.2f}"
            else:
                model = self.model
                returns = evaluate_episodes(
                    lambda obs, rng: model.predict(obs, deterministic=True)[0], self.env_id, self.n_episodes, 10_000
                )
                score = float(returns.mean())
                said = f"return {score:.2f}"
            if self.verbose:
                print(f"step {self.num_timesteps}: {said} ({time.time() - self.start:.0f} s)", flush=True)
            if score > self.best_return:
                self.best_return, self.best_step = score, self.num_timesteps
                # (a copy: get_parameters' tensors are the live ones, which training goes on changing)
                self.best_parameters = copy.deepcopy(self.model.get_parameters())
        return True


def train_oracle(
    steps: int | None = None,
    seed: int = 0,
    eval_freq: int | None = None,
    eval_episodes: int = 50,
    output: pathlib.Path = pathlib.Path("oracles"),
    verbose: int = 1,
    distance_weight: float = 5.0,
    name: str | None = None,
    env_id: str = SPARSE_REACHER_ID,
    algorithm: str = "dqn",
    reward: str | None = None,
) -> dict[str, Any]:
    """
    Train an oracle and write ``<name>.zip`` and ``<name>.json`` (its card) into ``output``.

    :param steps: training steps (``None``: the task's, ``TASK_SETTINGS``, else 100,000)
    :param seed: random seed
    :param eval_freq: steps between evaluations of the greedy policy (the best checkpoint is kept; ``None``: a tenth
        of the steps, at most 25,000)
    :param eval_episodes: episodes per evaluation
    :param output: the folder to write into
    :param verbose: 1: print the evaluations
    :param distance_weight: weight (>= 0) of the fingertip-target distance in the Reacher's dense reward (0: the
        sparse reward alone)
    :param name: the file name of the model and its card, without extension (``None``: ``<env id>_oracle``, and
        ``reacher_oracle`` for the sparse Reacher)
    :param env_id: the task: any registered Gymnasium env with ``Discrete`` actions
    :param algorithm: ``"dqn"`` (SB3's DQN) or ``"qrdqn"`` (sb3-contrib's QR-DQN)
    :param reward: what it learns from: ``"env"`` (the env's own reward), ``"reacher_dense"`` (the sparse
        Reacher's default) or ``module:Class`` (a ``gymnasium.Wrapper``)
    :return: the card written beside the model
    """
    from sb3_contrib import QRDQN

    if not distance_weight >= 0:
        raise ValueError(f"distance_weight must be >= 0, got {distance_weight}")
    if algorithm not in ("dqn", "qrdqn"):
        raise ValueError(f"algorithm must be 'dqn' or 'qrdqn', got {algorithm!r}")
    register_envs()
    try:
        probe = gym.make(env_id)
    except gym.error.Error as error:
        raise ValueError(f"env: {error}") from None
    if not isinstance(probe.action_space, gym.spaces.Discrete):
        raise ValueError(f"env: {env_id!r} has {probe.action_space} actions; an oracle needs Discrete actions")
    probe.close()
    reward = reward if reward is not None else ("reacher_dense" if env_id == SPARSE_REACHER_ID else "env")
    wrap = reward_wrapper(reward, env_id, distance_weight)
    name = name if name is not None else ("reacher_oracle" if env_id == SPARSE_REACHER_ID else f"{env_id}_oracle")
    if pathlib.Path(output).resolve() == ORACLE_DIR.resolve() and name == "reacher_oracle" and distance_weight != 5.0:
        raise ValueError(
            f"distance_weight: {distance_weight} would overwrite the bundled oracle (trained with 5); give another "
            "name or output folder"
        )
    task_steps, settings = TASK_SETTINGS.get(env_id, (100_000, {}))
    if algorithm == "qrdqn":
        settings = {key: value for key, value in settings.items() if key != "policy_kwargs"}
    steps = task_steps if steps is None else steps
    eval_freq = min(25_000, max(1, steps // 10)) if eval_freq is None else eval_freq
    th.set_num_threads(1)
    env = gym.make(env_id)
    if wrap is not None:
        env = wrap(env)
    model = (DQN if algorithm == "dqn" else QRDQN)("MlpPolicy", env, seed=seed, verbose=0, **settings)
    keep_best = KeepBestCallback(eval_freq, eval_episodes, verbose, env_id)
    model.learn(steps, callback=keep_best)
    if keep_best.best_parameters is not None:
        model.set_parameters(keep_best.best_parameters)
    figures = oracle_figures(model, env_id, 100)
    command = f"sb3-policy-shaping train-oracle --env {env_id} --steps {steps} --seed {seed}"
    if algorithm != "dqn":
        command += f" --algorithm {algorithm}"
    if reward != ("reacher_dense" if env_id == SPARSE_REACHER_ID else "env"):
        command += f" --reward {reward}"
    if env_id == SPARSE_REACHER_ID and distance_weight != 5.0:
        command += f" --distance-weight {distance_weight:g}"
    command += f" --eval-freq {eval_freq} --eval-episodes {eval_episodes} --output {output} --name {name}"
    card = {
        "algorithm": "stable_baselines3.DQN" if algorithm == "dqn" else "sb3_contrib.QRDQN",
        "env": env_id,
        "seed": seed,
        "steps": steps,
        "kept_checkpoint_step": keep_best.best_step,
        "training_reward": (f"sparse - {distance_weight:g} * distance" if distance_weight else "sparse")
        if reward == "reacher_dense"
        else reward,
        "dqn_settings": settings,
        "evaluation": figures,
        "better_than_random": figures["better_than_random"],
        "versions": {
            "python": platform.python_version(),
            "stable_baselines3": stable_baselines3.__version__,
            "torch": th.__version__,
            "gymnasium": gym.__version__,
        },
        "command": command,
    }
    output = pathlib.Path(output)
    output.mkdir(parents=True, exist_ok=True)
    # What labelling needs, not the optimizer's moments (twice the network) or the replay buffer: the file stays small
    model.policy.optimizer.state.clear()
    model.save(output / f"{name}.zip")
    (output / f"{name}.json").write_text(json.dumps(card, indent=2) + "\n")
    if verbose:
        print(json.dumps(card["evaluation"], indent=2))
    return card


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="sb3-policy-shaping train-oracle", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default=SPARSE_REACHER_ID, help=f"the task (default: {SPARSE_REACHER_ID})")
    parser.add_argument("--algorithm", choices=("dqn", "qrdqn"), default="dqn", help="SB3's DQN or sb3-contrib's QR-DQN")
    parser.add_argument(
        "--reward",
        default=None,
        help="env (its own reward), reacher_dense (the sparse Reacher's default) or module:Class (a gymnasium.Wrapper)",
    )
    parser.add_argument("--steps", type=int, default=None, help="training steps (default: the task's, else 100000)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument(
        "--eval-freq", type=int, default=None, help="steps between evaluations (default: a tenth of the steps, at most 25000)"
    )
    parser.add_argument("--eval-episodes", type=int, default=50, help="episodes per evaluation (default: 50)")
    parser.add_argument(
        "--output", type=pathlib.Path, default=pathlib.Path("oracles"), help="output folder (default: oracles)"
    )
    parser.add_argument(
        "--distance-weight", type=float, default=5.0, help="the Reacher's dense reward: weight of the distance (default 5)"
    )
    parser.add_argument("--name", default=None, help="name of the files (default: <env>_oracle; reacher_oracle)")
    args = parser.parse_args(argv)
    for name in ("steps", "eval_freq", "eval_episodes"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if not args.distance_weight >= 0:
        parser.error(f"--distance-weight must be >= 0, got {args.distance_weight}")
    try:
        card = train_oracle(
            args.steps,
            args.seed,
            args.eval_freq,
            args.eval_episodes,
            args.output,
            distance_weight=args.distance_weight,
            name=args.name,
            env_id=args.env,
            algorithm=args.algorithm,
            reward=args.reward,
        )
    except ValueError as error:
        message = str(error)
        option = message.split(":", 1)[0].replace("_", "-")
        parser.error(f"--{option}:{message.split(':', 1)[1]}" if ":" in message else message)
    where = args.output / f"{args.name or card['command'].split('--name ')[-1]}.zip"
    if not card["better_than_random"]:
        print(
            f"{where}: NOT an oracle: its greedy return {card['evaluation']['mean_return']:.2f} is not better than a "
            f"random policy's {card['evaluation']['random_mean_return']:.2f} (p = "
            f"{card['evaluation']['p_better_than_random']:.2g}); train it longer or with other settings",
            file=sys.stderr,
        )
        return 1
    print(f"oracle written to {where}, its card beside it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
