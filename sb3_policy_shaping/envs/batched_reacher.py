"""
``DiscreteSparseReacher-v0`` K times in one process: one MuJoCo model, K ``MjData``, stepped in one loop.

The environment of the batched engine (``sb3_policy_shaping.engine``). Copy ``i`` is the Gymnasium env seeded with
``seeds[i]`` and wrapped in its 50-step ``TimeLimit``, auto-reset as SB3's ``DummyVecEnv`` does, without the
per-step cost of the wrappers, the named-body look-ups and the info dicts.
"""

from collections.abc import Sequence

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import expand_model_path
from gymnasium.utils import seeding

from sb3_policy_shaping.checks import check_copy_actions, check_copy_seeds, check_positive, check_positive_int, check_rate
from sb3_policy_shaping.envs.sparse_reacher import ACTION_DIRECTIONS

#: The model Gymnasium's ``ReacherEnv`` loads (from Gymnasium's assets) and its default ``frame_skip``
#: (MuJoCo steps an env step)
REACHER_XML = "reacher.xml"
REACHER_FRAME_SKIP = 2
#: ``DiscreteSparseReacher-v0``'s ``max_episode_steps``
SPARSE_REACHER_EPISODE_STEPS = 50


def can_collide(model: mujoco.MjModel) -> bool:
    """
    Whether MuJoCo's collision detection could ever find a contact in ``model``: an explicit contact pair, or two
    geoms whose contype and conaffinity share a bit (MuJoCo's filter; a conservative test: it ignores the other
    filters, e.g. geoms of one body).
    """
    contypes = np.bitwise_or.reduce(model.geom_contype) if model.ngeom else 0
    conaffinities = np.bitwise_or.reduce(model.geom_conaffinity) if model.ngeom else 0
    return model.npair > 0 or bool(contypes & conaffinities)


class BatchedSparseReacher:
    """
    ``n_envs`` independent copies of ``DiscreteSparseReacher-v0``, stepped together.

    Copy ``i`` reset with ``seeds[i]`` gives, for the same actions, the same observations (float32, shape
    ``(n_envs, 10)``), rewards and truncations as ``gymnasium.make("DiscreteSparseReacher-v0")`` reset with
    ``seed=seeds[i]``: it has its own generator, built as Gymnasium's ``seeding.np_random`` builds it, and
    draws the initial arm state and goal from it as ``ReacherEnv.reset_model`` does. A copy whose episode ends
    (after ``max_episode_steps`` steps, the ``TimeLimit`` wrapper's truncation; the Reacher never terminates)
    is reset at once, without a seed, so its generator goes on as the Gymnasium env's would on ``reset()``;
    ``step`` then returns the first observation of the new episode and, apart, the terminal one
    (``DummyVecEnv``'s auto-reset, with ``info["terminal_observation"]``).

    :param n_envs: the number of copies
    :param torque: the control applied by a non-idle action, in the actuators' range (0, 1]
    :param goal_radius: the distance (in metres) under which the fingertip is at the goal (reward 1)
    :param max_episode_steps: the steps after which an episode is truncated
    """

    def __init__(
        self,
        n_envs: int,
        torque: float = 1.0,
        goal_radius: float = 0.015,
        max_episode_steps: int = SPARSE_REACHER_EPISODE_STEPS,
    ) -> None:
        self.n_envs = check_positive_int(n_envs, "n_envs")
        self.torque = check_rate(torque, "torque")  # the actuators' control range
        self.goal_radius = check_positive(goal_radius, "goal_radius")
        self.max_episode_steps = check_positive_int(max_episode_steps, "max_episode_steps")
        self.frame_skip = REACHER_FRAME_SKIP
        #: The one model every copy steps (timestep, integrator and options from Gymnasium's ``reacher.xml``)
        self.model = mujoco.MjModel.from_xml_path(expand_model_path(REACHER_XML))
        if not can_collide(self.model):
            # No two geoms of the Reacher can touch (every contype is 0): collision detection, which MuJoCo runs at
            # every step anyway, finds nothing, so skipping it leaves every state the same
            self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        self._datas = [mujoco.MjData(self.model) for _ in range(self.n_envs)]
        # ReacherEnv's init_qpos and init_qvel: the state of a fresh MjData
        self._init_qpos = self._datas[0].qpos.ravel().copy()
        self._init_qvel = self._datas[0].qvel.ravel().copy()
        self._fingertip_id = self.model.body("fingertip").id
        self._target_id = self.model.body("target").id
        # Views of each copy's buffers, made once (the binding builds a new array on every attribute access)
        self._ctrl_views = [data.ctrl for data in self._datas]
        self._qpos_views = [data.qpos for data in self._datas]
        self._qvel_views = [data.qvel for data in self._datas]
        self._xpos_views = [data.xpos for data in self._datas]
        self._controls = ACTION_DIRECTIONS * self.torque
        self._generators: list[np.random.Generator | None] = [None] * self.n_envs
        #: The steps taken in each copy's current episode
        self.episode_steps = np.zeros(self.n_envs, dtype=np.int64)
        self._needs_reset = True
        self.action_space = spaces.Discrete(len(ACTION_DIRECTIONS))
        self.observation_space = spaces.Box(low=-np.inf, high=np.inf, shape=(10,), dtype=np.float32)

    def reset(self, seeds: Sequence[int | None]) -> np.ndarray:
        """
        Start a new episode in every copy.

        :param seeds: one seed per copy (an integer >= 0 or None): copy ``i`` gets a new generator built from
            ``seeds[i]``, as ``env.reset(seed=seeds[i])`` does; ``None`` goes on with the copy's generator
            (a new one from fresh entropy if it has none yet), as ``env.reset()`` does
        :return: the first observations, shape ``(n_envs, 10)``
        """
        seeds = check_copy_seeds(seeds, self.n_envs)
        for index, seed in enumerate(seeds):
            if seed is not None or self._generators[index] is None:
                self._generators[index], _ = seeding.np_random(None if seed is None else int(seed))
            self._reset_copy(index)
        self.episode_steps[:] = 0
        self._needs_reset = False
        return self._observe()[0]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """
        One step of every copy, auto-resetting those whose episode ends.

        :param actions: one action per copy, integers in [0, 4] (idle, joint 0 +, joint 0 -, joint 1 +, joint 1 -)
        :return: ``(observations, rewards, terminated, truncated, info)``: the observations, shape ``(n_envs, 10)``
            (of the new episode for a copy that was reset); the rewards (float32, 1.0 where the step ended with
            the fingertip within ``goal_radius`` of the target); the ``terminated`` (always False) and
            ``truncated`` flags; ``info`` holds arrays: ``distance`` (fingertip-target, at the step's end),
            ``is_success``, ``dones`` (terminated or truncated: the copies that were reset) and
            ``terminal_observations``, the observations at the step's end before any reset (the terminal
            observation where ``dones``, else equal to ``observations``)
        """
        if self._needs_reset:
            raise RuntimeError("call reset(seeds) before step()")
        actions = check_copy_actions(actions, self.n_envs, len(self._controls))
        model, frame_skip, mj_step = self.model, self.frame_skip, mujoco.mj_step
        # ReacherEnv.do_simulation without its mj_rnePostConstraint (which only fills cacc and the contact
        # forces, recomputed by the next mj_step before any use: the states stay identical)
        for data, ctrl, control in zip(self._datas, self._ctrl_views, self._controls.take(actions, axis=0)):
            ctrl[:] = control
            mj_step(model, data, nstep=frame_skip)
        observations, distances = self._observe()
        rewards = (distances <= self.goal_radius).astype(np.float32)
        self.episode_steps += 1
        terminated = np.zeros(self.n_envs, dtype=bool)
        truncated = self.episode_steps >= self.max_episode_steps
        dones = terminated | truncated
        info = {
            "distance": distances,
            "is_success": rewards == 1.0,
            "dones": dones,
            "terminal_observations": observations.copy(),
        }
        if dones.any():
            done_indices = np.flatnonzero(dones)
            for index in done_indices:
                self._reset_copy(int(index))
            self.episode_steps[done_indices] = 0
            observations[done_indices] = self._observe(done_indices)[0]
        return observations, rewards, terminated, truncated, info

    def _reset_copy(self, index: int) -> None:
        """``MujocoEnv.reset`` after seeding: ``mj_resetData``, then ``ReacherEnv.reset_model`` with the copy's generator."""
        model, data, generator = self.model, self._datas[index], self._generators[index]
        assert generator is not None, "reset() seeds every copy first"
        mujoco.mj_resetData(model, data)
        qpos = generator.uniform(low=-0.1, high=0.1, size=model.nq) + self._init_qpos
        while True:
            goal = generator.uniform(low=-0.2, high=0.2, size=2)
            if np.linalg.norm(goal) < 0.2:
                break
        qpos[-2:] = goal
        qvel = self._init_qvel + generator.uniform(low=-0.005, high=0.005, size=model.nv)
        qvel[-2:] = 0
        data.qpos[:] = qpos
        data.qvel[:] = qvel
        mujoco.mj_forward(model, data)

    def _observe(self, indices: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """
        ``ReacherEnv._get_obs`` (as float32) and the fingertip-target distance of the copies ``indices`` (all if None).

        Like the env, it reads the bodies' positions MuJoCo left in ``xpos`` after the step.
        """
        if indices is None:
            qpos_views, qvel_views, xpos_views = self._qpos_views, self._qvel_views, self._xpos_views
        else:
            qpos_views = [self._qpos_views[index] for index in indices]
            qvel_views = [self._qvel_views[index] for index in indices]
            xpos_views = [self._xpos_views[index] for index in indices]
        qpos, qvel, xpos = np.array(qpos_views), np.array(qvel_views), np.array(xpos_views)
        fingertip_to_target = xpos[:, self._fingertip_id, :2] - xpos[:, self._target_id, :2]
        # Gymnasium concatenates in float64 and casts: assigning into float32 rounds each element the same way
        observations = np.empty((len(qpos), 10), dtype=np.float32)
        observations[:, 0:2] = np.cos(qpos[:, :2])
        observations[:, 2:4] = np.sin(qpos[:, :2])
        observations[:, 4:6] = qpos[:, 2:]
        observations[:, 6:8] = qvel[:, :2]
        observations[:, 8:10] = fingertip_to_target
        # The square root of a dot product per row, as np.linalg.norm of one vector computes it (the sum of the
        # squares can differ in the last bit, which could flip the reward at the goal's edge)
        distances = np.sqrt((fingertip_to_target[:, None, :] @ fingertip_to_target[:, :, None])[:, 0, 0])
        return observations, distances
