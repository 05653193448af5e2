"""
K runs of the paper's protocol in lockstep in one process: ``train_in_lockstep`` takes K SB3 models of one
algorithm (``BoltzmannDQN``, ``PolicyShapingDQN`` or ``TamerDQN``, built as usual, which checks their settings and
gives each its initial weights) and trains them together on ``BatchedSparseReacher``, every network stacked over
runs, with the schedule of the SB3 classes (Boltzmann temperature, beta or alpha_h, Double-DQN updates every
``train_freq`` steps after ``learning_starts``, hard target updates, the feedback network trained every
``feedback_train_freq`` steps while feedback comes, then every ``feedback_train_freq_after_stop``). The trained
weights and the feedback are written back into the models. What it implements of the models' settings, algorithms,
environment and teachers is in one table, ``engine.support.ENGINE_SUPPORT``; anything else is refused before
anything trains.

What differs from running each model's ``learn``: the random streams (each run has its own generators,
``run_generator``, seeded from its seed, so a run is reproducible but not the same draw as its SB3 twin) and the
floating-point rounding of batched products. The equations are the same functions
(``sb3_policy_shaping.common.shaping``); on the same draws, in float64, a run trains as ``learn`` trains it
(``tests/test_engine_wiring.py``).
"""

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th

from sb3_policy_shaping.common.bootstrap import bootstrap_weights
from sb3_policy_shaping.common.callbacks import next_feedback_training
from sb3_policy_shaping.common.shaping import (
    attenuation_weight,
    boltzmann_logits_np,
    boltzmann_temperature,
    feedback_log_probs,
    shaped_logits_np,
    shaping_beta,
)
from sb3_policy_shaping.engine.stacked import StackedAdam, StackedEnsemble, StackedMLP, clip_grad_norm_per_run
from sb3_policy_shaping.engine.steps import double_dqn_losses, feedback_losses, human_reward_losses
from sb3_policy_shaping.engine.support import check_batchable, engine_env, labelled_steps, labelling_teacher
from sb3_policy_shaping.envs import SPARSE_REACHER_ID
from sb3_policy_shaping.envs.batched_gym import BatchedGymEnv
from sb3_policy_shaping.envs.batched_reacher import BatchedSparseReacher
from sb3_policy_shaping.subnormals import subnormals_flushed
from sb3_policy_shaping.teachers import NoisyTeacher, QValueOracle


@dataclasses.dataclass
class LockstepResult:
    """What the lockstep training of K runs gives: each run's cumulative reward at every step, the time, and each
    run's episode returns (of the episodes that ended, in order)."""

    cumulative_rewards: np.ndarray
    wall_time: float
    episode_returns: list[list[float]] = dataclasses.field(default_factory=list)
    #: The step (1-based) at which each of those episodes ended
    episode_ends: list[list[int]] = dataclasses.field(default_factory=list)


#: The uses of a run's random draws, one generator each (``run_generator``): its actions, its replay minibatches,
#: its feedback minibatches
ACTING_DRAWS, REPLAY_DRAWS, LABEL_DRAWS = 0, 1, 2


def run_generator(seed: int, use: int) -> np.random.Generator:
    """The generator of one use of a run's random draws (``ACTING_DRAWS``, ...), from the run's seed."""
    return np.random.default_rng([seed, 2026, use])


class _BlockUniforms:
    """
    Uniform draws in [0, 1) for K runs, each run's from its own generator, drawn ``block`` calls at a time (one call
    per generator per block instead of one per generator per step): ``next()`` gives the draws of one call, shape
    (K, *shape). A run's draws depend only on its generator, not on the other runs of its batch.
    """

    def __init__(self, generators: Sequence[np.random.Generator], shape: tuple[int, ...] = (), block: int = 1024) -> None:
        self.generators, self.shape, self.block = list(generators), shape, block
        self._draws = np.empty((len(self.generators), 0, *shape))
        self._next = 0

    def next(self) -> np.ndarray:
        if self._next == self._draws.shape[1]:
            self._draws = np.stack([generator.random((self.block, *self.shape)) for generator in self.generators])
            self._next = 0
        self._next += 1
        return self._draws[:, self._next - 1]

    def integers(self, high: int) -> np.ndarray:
        """Integers uniform in [0, high), from one call's draws."""
        return np.minimum((self.next() * high).astype(np.int64), high - 1)


def take_rows(
    flat_rows: np.ndarray, offsets: np.ndarray, indices: np.ndarray, device: th.device, dtype: th.dtype = th.float32
) -> th.Tensor:
    """
    Rows of K runs' buffers kept one after the other in ``flat_rows`` (run k's from row ``offsets[k]`` on), in one
    gather: ``indices`` (K, batch) gives the rows of each run; the result has shape (K, batch, row size), of ``dtype``.
    """
    rows = np.take(flat_rows, (indices + offsets).reshape(-1), axis=0)
    return th.from_numpy(rows).to(device=device, dtype=dtype).view(*indices.shape, -1)


class _Replay:
    """
    K replay buffers filled in lockstep (the same size at every step), sampled run by run.

    One float32 row per transition holds its observation, next observation, action, reward and done side by side
    (the actions, small integers, are exact in float32), so that a minibatch of K runs is one gather of rows,
    each from one or two cache lines: the buffers of a batch are far larger than the caches, and five gathers from
    five arrays missed them five times as often.
    """

    def __init__(self, n_runs: int, capacity: int, observation_size: int) -> None:
        self.capacity, self.size, self.position = capacity, 0, 0
        self.observation_size = observation_size
        self.rows = np.zeros((n_runs, capacity, 2 * observation_size + 3), dtype=np.float32)
        self._flat_rows = self.rows.reshape(n_runs * capacity, -1)
        self._offsets = (np.arange(n_runs) * capacity)[:, None]

    def add(self, observations, next_observations, actions, rewards, dones) -> None:
        i, d = self.position, self.observation_size
        row = self.rows[:, i]
        row[:, :d], row[:, d : 2 * d] = observations, next_observations
        row[:, 2 * d], row[:, 2 * d + 1], row[:, 2 * d + 2] = actions, rewards, dones
        self.position = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(
        self, uniforms: _BlockUniforms, device: th.device, dtype: th.dtype = th.float32
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """
        A minibatch of each run's buffer (of the size of ``uniforms``' draws), uniformly with replacement:
        observations, actions (int64), rewards, next observations, dones, each (K, batch, ...).
        """
        rows = take_rows(self._flat_rows, self._offsets, uniforms.integers(self.size), device, dtype)
        d = self.observation_size
        return (
            rows[..., :d],
            rows[..., 2 * d : 2 * d + 1].long(),
            rows[..., 2 * d + 1 : 2 * d + 2],
            rows[..., d : 2 * d],
            rows[..., 2 * d + 2 :],
        )


def action_logits(
    kind: str,
    q_values: np.ndarray,
    feedback_outputs: np.ndarray | None,
    timestep: int,
    temperatures: Sequence[tuple[float, float, float]] | np.ndarray,
    attenuations: Sequence[float] | np.ndarray | None = None,
) -> np.ndarray:
    """
    Each run's unnormalised log-probabilities of its actions at ``timestep``, as its policy's ``action_logits``:
    Boltzmann over Q (``"dqn"``), shaped by pi_F with beta(t) (``"dps"``, eq. 5) or over ``alpha_q Q + alpha_h H``
    (``"tamer"``).

    :param q_values: (K, n_actions)
    :param feedback_outputs: the feedback networks' outputs (K, n_heads, n_actions), or ``None`` before their first
        training
    :param temperatures: each run's (T_0, T_min, decay)
    :param attenuations: each run's alpha (the feedback algorithms)
    """
    t0, t_min, decay = np.asarray(temperatures, dtype=np.float64).reshape(-1, 3, 1).transpose(1, 0, 2)
    temperature = boltzmann_temperature(timestep, t0, t_min, decay)
    if kind == "dps":
        assert attenuations is not None
        log_pi_f = None if feedback_outputs is None else feedback_log_probs(feedback_outputs)
        beta = shaping_beta(timestep, np.asarray(attenuations, dtype=np.float64).reshape(-1, 1))
        return shaped_logits_np(q_values, log_pi_f, temperature, beta)
    if kind == "tamer" and feedback_outputs is not None:
        assert attenuations is not None
        alpha_h = attenuation_weight(timestep, np.asarray(attenuations, dtype=np.float64).reshape(-1, 1))
        return boltzmann_logits_np((1.0 - alpha_h) * q_values + alpha_h * feedback_outputs[:, 0], temperature)
    return boltzmann_logits_np(q_values, temperature)


def _shared_oracle(teachers: Sequence[Any]) -> QValueOracle | None:
    """
    The oracle whose labels every teacher flips, when they are all ``NoisyTeacher``s of one DQN's ``QValueOracle``
    (its labels of a whole batch then come from one product), else ``None``.
    """
    oracle = teachers[0].teacher if type(teachers[0]) is NoisyTeacher else None
    if not isinstance(oracle, QValueOracle) or not hasattr(oracle.model.policy, "q_net"):
        return None
    return oracle if all(type(teacher) is NoisyTeacher and teacher.teacher is oracle for teacher in teachers) else None


def check_engine_device(device: str | th.device) -> th.device:
    """``device`` as a ``th.device`` if the batched networks can run there ("cpu", or "cuda[:N]" with CUDA present)."""
    if not isinstance(device, (str, th.device)):
        raise ValueError(f"device must be 'cpu' or 'cuda' (or 'cuda:N'), got {device!r}")
    try:
        device = th.device(device)
    except (RuntimeError, TypeError) as error:
        raise ValueError(f"device must be 'cpu' or 'cuda' (or 'cuda:N'), got {device!r}") from error
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda' (or 'cuda:N'), got {str(device)!r}")
    if device.type == "cuda":
        if not th.cuda.is_available():
            raise ValueError(f"device: {str(device)!r} asked for, but torch finds no CUDA device here (use 'cpu')")
        if device.index is not None and device.index >= th.cuda.device_count():
            raise ValueError(f"device: {str(device)!r} asked for, but there are {th.cuda.device_count()} CUDA device(s)")
    return device


def train_in_lockstep(
    models: Sequence[Any],
    steps: int,
    teachers: Sequence[Any] | None = None,
    seeds: Sequence[int] | None = None,
    device: str | th.device = "cpu",
) -> LockstepResult:
    """
    Train K models of one algorithm together for ``steps`` steps (see the module's documentation).

    :param models: the models, freshly built (their initial weights and settings are taken, their trained weights
        and feedback buffers written back)
    :param steps: training steps of every run
    :param teachers: one teacher per model (the feedback algorithms), labelling every step until ``feedback_stop``
        (or the steps of a ``PeriodicTeacher``, the same for every teacher, which it leaves at the count of steps it
        had); a teacher must not abstain on a step it is asked about. ``ENGINE_SUPPORT["teachers"]`` says which
    :param seeds: one seed per run, of its environment and its random choices (default: each model's ``seed``)
    :param device: where the stacked networks and their training run ("cpu", the default, or "cuda"); the
        environments, buffers and teachers stay on the CPU
    :return: each run's cumulative reward at every step and the wall time of the whole batch
    """
    kind = check_batchable(models, teachers, steps)
    device = check_engine_device(device)
    if seeds is None and any(model.seed is None for model in models):
        # (unseeded runs would all draw the same actions, minibatches and label noise)
        raise ValueError("seed: every model of a batch needs its own seed (give each model a seed, or give seeds)")
    if seeds is not None and len(seeds) != len(models):
        raise ValueError(f"seeds: one per model, got {len(seeds)} for {len(models)} models")
    # Subnormal floats (the tails of small weights and gradients) slow the batch's products down by half on a CPU:
    # flushed to zero while the batch trains (the calling thread's setting, as it was before afterwards; torch's
    # other threads, if it uses several, keep theirs)
    with subnormals_flushed():
        return _train_in_lockstep(kind, models, steps, teachers, seeds, device)


def _train_in_lockstep(
    kind: str,
    models: Sequence[Any],
    steps: int,
    teachers: Sequence[Any] | None,
    seeds: Sequence[int] | None,
    device: th.device,
) -> LockstepResult:
    n_runs = len(models)
    seeds = [int(model.seed) for model in models] if seeds is None else [int(seed) for seed in seeds]
    first = models[0]
    # (the networks train in the models' floating-point type: float64 models, as a test compares, in float64)
    dtype = next(first.q_net.parameters()).dtype

    def streams(stream: int, shape: tuple[int, ...] = ()) -> _BlockUniforms:
        # (one generator per run and per use: acting, the replay's minibatches, the labels' minibatches)
        return _BlockUniforms([run_generator(seed, stream) for seed in seeds], shape)

    acting_uniforms = streams(ACTING_DRAWS)
    replay_uniforms = streams(REPLAY_DRAWS, (first.batch_size,))
    env_id = engine_env(first)  # (checked by check_batchable: an id the engine runs)
    env: BatchedSparseReacher | BatchedGymEnv = (
        BatchedSparseReacher(n_runs) if env_id == SPARSE_REACHER_ID else BatchedGymEnv(env_id, n_runs)
    )
    observation_size = int(env.observation_space.shape[0])
    n_actions = int(env.action_space.n)

    def vector(name: str) -> th.Tensor:
        return th.tensor([float(getattr(model, name)) for model in models], dtype=dtype, device=device)

    q_sizes = [observation_size, *first.policy.net_arch, n_actions]
    q_net, q_net_target = (
        StackedMLP(n_runs, q_sizes).to(device, dtype),
        StackedMLP(n_runs, q_sizes).to(device, dtype),
    )
    for run, model in enumerate(models):
        q_net.load_run(run, model.q_net.q_net)
        q_net_target.load_run(run, model.q_net_target.q_net)
    q_optimizer = StackedAdam(
        list(q_net.parameters()),
        th.tensor([model.lr_schedule(1.0) for model in models], dtype=dtype, device=device),
    )
    gamma, max_grad_norm = vector("gamma"), vector("max_grad_norm")
    temperatures = np.array([(m.temperature_initial, m.temperature_final, m.temperature_decay) for m in models])
    replay = _Replay(n_runs, min(first.buffer_size, steps), observation_size)
    attenuations = None if kind == "dqn" else np.array([model.attenuation for model in models])

    ensemble = None
    if kind != "dqn":
        feedback_net = first.policy.feedback_net
        n_heads = feedback_net.n_heads
        ensemble = StackedEnsemble(
            n_runs,
            observation_size,
            feedback_net.net_arch,
            n_heads,
            n_actions,
            feedback_net.observation_normalizer is not None,
        ).to(device, dtype)
        for run, model in enumerate(models):
            ensemble.mlp.load_run(
                run,
                model.policy.feedback_net,
            )
        feedback_optimizer = StackedAdam(
            list(ensemble.parameters()),
            th.tensor([m.policy.feedback_learning_rate for m in models], dtype=dtype, device=device),
            th.tensor([2.0 * m.policy.feedback_l2 for m in models], dtype=dtype, device=device),
        )
        asked = min(steps, first.feedback_stop)
        assert teachers is not None  # (check_batchable has checked there is one per run)
        label_steps = labelled_steps(teachers[0], asked)  # (every teacher's: checked)
        is_labelled = np.zeros(asked, dtype=bool)
        is_labelled[label_steps] = True
        labelling_teachers = [labelling_teacher(teacher) for teacher in teachers]
        oracle = _shared_oracle(labelling_teachers)
        oracle_model: Any = None if oracle is None else oracle.model  # (a DQN: _shared_oracle has checked it)
        # (each teacher's flips of all its labels at once, from its own generator)
        flips = None if oracle is None else np.stack([teacher.flips(len(label_steps)) for teacher in labelling_teachers])
        label_uniforms = streams(LABEL_DRAWS, (first.feedback_batch_size,))
        # (one float32 row per label, its observation, action and label side by side: a minibatch is one gather)
        labelled_rows = np.zeros((n_runs, first.feedback_stop, observation_size + 2), dtype=np.float32)
        flat_labelled_rows = labelled_rows.reshape(n_runs * first.feedback_stop, -1)
        label_offsets = (np.arange(n_runs) * first.feedback_stop)[:, None]
        labelled_obs = labelled_rows[..., :observation_size]
        labelled_actions, labels = labelled_rows[..., observation_size], labelled_rows[..., observation_size + 1]
        n_labels = 0
        label_sums = np.zeros((n_runs, observation_size))
        label_square_sums = np.zeros((n_runs, observation_size))
        # (sums of the labelled observations less each run's first one, as RunningMoments keeps them: an offset far
        # larger than the spread would cancel the variance out)
        label_shift = np.zeros((n_runs, observation_size))
        if kind == "dps":
            consistency = th.tensor([float(m.consistency) for m in models], dtype=dtype, device=device).view(-1, 1, 1)
            bootstrap = [(m.feedback_bootstrap, m.bootstrap_seed) for m in models]
            # (where every head sees every label, its weights are ones: made once)
            every_label = None
            if n_heads == 1 or all(p >= 1.0 for p, _ in bootstrap):
                every_label = th.ones(n_runs, first.feedback_batch_size, n_heads, device=device)
        feedback_updates = 0
        next_training = 0
        statistics_size = -1

    def train_feedback(gradient_steps: int) -> None:
        nonlocal feedback_updates, statistics_size
        assert ensemble is not None
        if ensemble.normalize_observations and statistics_size != n_labels:
            # (ObservationNormalizer.set_statistics's mean and standard deviation, from running sums)
            offset = label_sums / n_labels
            mean = label_shift + offset
            variance = np.maximum(label_square_sums / n_labels - offset**2, 0.0)
            ensemble.mean.copy_(th.from_numpy(mean[:, None, :]).to(device))
            ensemble.std.copy_(th.from_numpy(np.sqrt(variance + 1e-8)[:, None, :]).to(device))
            statistics_size = n_labels
        for _ in range(gradient_steps):
            indices = label_uniforms.integers(n_labels)
            rows = take_rows(flat_labelled_rows, label_offsets, indices, device, dtype)
            obs = rows[..., :observation_size]
            acts, labs = rows[..., observation_size].long(), rows[..., observation_size + 1]
            if kind == "dps":
                weights = every_label
                if weights is None:
                    views = [bootstrap_weights(indices[run], n_heads, p, seed) for run, (p, seed) in enumerate(bootstrap)]
                    weights = th.from_numpy(np.stack(views)).to(device)
                losses = feedback_losses(ensemble, obs, acts, labs, consistency, weights)
            else:
                losses = human_reward_losses(ensemble, obs, acts, labs)
            feedback_optimizer.zero_grad()
            losses.sum().backward()
            feedback_optimizer.step()
        feedback_updates += gradient_steps

    start = time.perf_counter()
    observations = env.reset(seeds)
    cumulative = np.zeros((n_runs, steps), dtype=np.float64)
    total = np.zeros(n_runs)
    episode_return = np.zeros(n_runs)
    episode_returns: list[list[float]] = [[] for _ in range(n_runs)]
    episode_ends: list[list[int]] = [[] for _ in range(n_runs)]
    train_freq = first.train_freq.frequency
    n_updates = 0
    for t in range(steps):
        # Act (the models' action_logits, run by run; the same equations)
        with th.no_grad():
            acting_observations = th.from_numpy(observations)[:, None, :].to(device, dtype)
            q_values = q_net(acting_observations)[:, 0, :].double().cpu().numpy()
            outputs = None
            if ensemble is not None and feedback_updates > 0:
                outputs = ensemble(acting_observations)[:, 0].double().cpu().numpy()
        logits = action_logits(kind, q_values, outputs, t, temperatures, attenuations)
        cumulative_probs = np.cumsum(np.exp(logits), axis=1)
        uniforms = acting_uniforms.next()[:, None] * cumulative_probs[:, -1:]
        actions = (cumulative_probs > uniforms).argmax(axis=1)
        next_observations, rewards, terminated, _, info = env.step(actions)
        total += rewards
        cumulative[:, t] = total
        episode_return += rewards
        for ended in np.flatnonzero(info["dones"]).tolist():
            episode_returns[ended].append(float(episode_return[ended]))
            episode_ends[ended].append(t + 1)
            episode_return[ended] = 0.0
        # The teacher labels the step (then the feedback network trains, as the callbacks do after the step)
        if ensemble is not None:
            if t < asked and is_labelled[t]:
                if flips is not None:
                    # (the oracle's Q-values with torch: NumPy's BLAS spreads a product of a few rows over threads,
                    # which costs more than it gains on a busy machine)
                    with th.no_grad():
                        oracle_q = oracle_model.q_net(th.from_numpy(observations)).double().numpy()
                    assert oracle is not None
                    right = oracle.label_given(oracle_q, actions)
                    step_labels = np.where(flips[:, n_labels], 1.0 - right, right)
                else:
                    step_labels = np.array(
                        [
                            teacher.label(observations[r : r + 1], actions[r : r + 1])[0]
                            for r, teacher in enumerate(labelling_teachers)
                        ]
                    )
                    if np.isnan(step_labels).any():
                        raise ValueError(
                            "teachers: a teacher abstained (NaN) on a step the lockstep engine asked about; it takes a "
                            "label on every step it asks about (train such teachers' runs with learn(): --engine sb3)"
                        )
                labelled_obs[:, n_labels], labelled_actions[:, n_labels], labels[:, n_labels] = (
                    observations,
                    actions,
                    step_labels,
                )
                if n_labels == 0:
                    label_shift[:] = observations
                centred = observations - label_shift
                label_sums += centred
                label_square_sums += centred**2
                n_labels += 1
            # (FeedbackTrainingCallback: from step 0, once the step is counted)
            if t + 1 >= next_training:
                if n_labels:
                    gradient_steps = first.feedback_gradient_steps
                    if t + 1 > first.feedback_stop:
                        gradient_steps = first.feedback_gradient_steps_after_stop or gradient_steps
                    train_feedback(gradient_steps)
                next_training = next_feedback_training(
                    t + 1, first.feedback_train_freq, first.feedback_train_freq_after_stop, first.feedback_stop
                )
        # (SB3's replay buffer: a step that ended the episode by a time limit alone is not a terminal one)
        replay.add(observations, info["terminal_observations"], actions, rewards, terminated.astype(np.float32))
        observations = next_observations
        # SB3's DQN: the target network is copied every target_update_interval steps, the Q-network trained after
        # each rollout of train_freq steps once learning_starts steps are done
        if (t + 1) % max(first.target_update_interval, 1) == 0:
            with th.no_grad():
                for target, online in zip(q_net_target.parameters(), q_net.parameters()):
                    target.copy_(online)
        if (t + 1) % train_freq == 0 and t + 1 > first.learning_starts:
            for _ in range(first.gradient_steps):
                losses = double_dqn_losses(q_net, q_net_target, *replay.sample(replay_uniforms, device, dtype), gamma)
                q_optimizer.zero_grad()
                losses.sum().backward()
                clip_grad_norm_per_run(list(q_net.parameters()), max_grad_norm)
                q_optimizer.step()
                n_updates += 1
    wall_time = time.perf_counter() - start
    # The trained weights and the feedback go back into the models
    for run, model in enumerate(models):
        q_net.store_run(run, model.q_net.q_net)
        q_net_target.store_run(run, model.q_net_target.q_net)
        model.num_timesteps = steps
        model._n_updates = n_updates
        if ensemble is not None:
            layers = th.nn.Sequential(
                *[layer for layer in model.policy.feedback_net._layers if isinstance(layer, th.nn.Linear)]
            )
            ensemble.mlp.store_run(run, layers)
            if model.policy.feedback_net.observation_normalizer is not None:
                model.policy.feedback_net.observation_normalizer.mean.copy_(ensemble.mean[run, 0])
                model.policy.feedback_net.observation_normalizer.std.copy_(ensemble.std[run, 0])
            model.policy.feedback_updates.fill_(float(feedback_updates))
            # (asked about every step of the feedback period, as learn() asks a teacher, periodic or not)
            model.query_schedule.queries = asked
            model.feedback_buffer.add(
                labelled_obs[run, :n_labels],
                labelled_actions[run, :n_labels].astype(np.int64),
                labels[run, :n_labels],
                label_steps,
            )
    return LockstepResult(cumulative, wall_time, episode_returns, episode_ends)
