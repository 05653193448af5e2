"""The paper's task: MuJoCo's Reacher with five discrete torque actions and a sparse goal reward."""

from typing import Any

import numpy as np
from gymnasium import spaces, utils
from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv

#: The five actions, as the signs of the torque on (joint 0, joint 1).
ACTION_DIRECTIONS = np.array(
    [
        [0.0, 0.0],  # 0: idle
        [1.0, 0.0],  # 1: joint 0 +torque
        [-1.0, 0.0],  # 2: joint 0 -torque
        [0.0, 1.0],  # 3: joint 1 +torque
        [0.0, -1.0],  # 4: joint 1 -torque
    ],
    dtype=np.float64,
)
ACTION_NAMES = ("idle", "joint0+", "joint0-", "joint1+", "joint1-")
#: The camera of the frames (a person teaching sees them): straight down on the arm, close, the whole reach in view
#: (positive torque turns a joint counter-clockwise on screen); rendering only, the physics is Reacher-v5's
TOP_DOWN_CAMERA = {"distance": 0.62, "elevation": -90.0, "azimuth": 90.0, "lookat": np.zeros(3)}


class DiscreteSparseReacherEnv(ReacherEnv):
    """
    Gymnasium's Reacher-v5 with ``Discrete(5)`` actions and a sparse reward, as in section 3.4 of the paper.

    The actions are idle, joint 0 +torque, joint 0 -torque, joint 1 +torque and joint 1 -torque. There is no
    control cost. The reward is 1.0 on a step at whose end the fingertip is within ``goal_radius`` of the target,
    else 0.0. ``info`` holds the fingertip-target ``distance``, whether the step ended at the goal
    (``is_success``) and the dense ``reward_dist`` (minus the distance) for reward shaping.
    Registered as ``DiscreteSparseReacher-v0`` with 50 steps an episode.

    :param torque: the control applied by a non-idle action, in the actuators' range (0, 1]
        (the actuators have a gear of 200)
    :param goal_radius: the distance (in metres) under which the fingertip is at the goal
    :param kwargs: passed to ``ReacherEnv`` (``frame_skip``, ``render_mode``, ``width``, ...; the camera is
        ``TOP_DOWN_CAMERA`` unless ``default_camera_config`` is given)
    """

    def __init__(self, torque: float = 1.0, goal_radius: float = 0.015, **kwargs: Any) -> None:
        if not 0.0 < torque <= 1.0:
            raise ValueError(f"torque must be in (0, 1] (the actuators' control range), got {torque}")
        if not goal_radius > 0.0:
            raise ValueError(f"goal_radius must be > 0, got {goal_radius}")
        kwargs.setdefault("reward_control_weight", 0.0)
        kwargs.setdefault("default_camera_config", TOP_DOWN_CAMERA)
        super().__init__(**kwargs)
        utils.EzPickle.__init__(self, torque, goal_radius, **kwargs)
        self.torque = float(torque)
        self.goal_radius = float(goal_radius)
        self._controls = ACTION_DIRECTIONS * self.torque
        self.action_space = spaces.Discrete(len(ACTION_DIRECTIONS))
        #: The name of each action (shown to a person who teaches the agent)
        self.action_names = ACTION_NAMES
        self.observation_space = spaces.Box(low=-np.inf, high=np.inf, shape=(10,), dtype=np.float32)

    def _fingertip_distance(self) -> float:
        return float(np.linalg.norm(self.get_body_com("fingertip")[:2] - self.get_body_com("target")[:2]))

    def step(  # type: ignore[override]  # (Gymnasium's MujocoEnv annotates float64 arrays; the reward here is a float)
        self, action: int | np.integer | np.ndarray
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = int(action)
        if not 0 <= action < len(self._controls):
            raise ValueError(f"action must be in [0, {len(self._controls) - 1}], got {action}")
        self.do_simulation(self._controls[action], self.frame_skip)
        distance = self._fingertip_distance()
        at_goal = distance <= self.goal_radius
        info = {"distance": distance, "is_success": at_goal, "reward_dist": -distance}
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), float(at_goal), False, False, info

    def _get_obs(self) -> np.ndarray:
        return super()._get_obs().astype(np.float32)
