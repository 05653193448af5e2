import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

from sb3_policy_shaping import SPARSE_REACHER_ID, DiscreteSparseReacherEnv
from sb3_policy_shaping.envs.sparse_reacher import ACTION_DIRECTIONS


def test_registered_and_passes_check_env():
    env = gym.make(SPARSE_REACHER_ID)
    assert env.spec.max_episode_steps == 50
    assert env.action_space == gym.spaces.Discrete(5)
    assert env.observation_space.shape == (10,)
    check_env(env.unwrapped)
    check_env(DiscreteSparseReacherEnv(torque=0.5))


def test_episode_lasts_50_steps_with_sparse_reward_and_distance():
    env = gym.make(SPARSE_REACHER_ID)
    env.reset(seed=3)
    rewards, truncated, steps = [], False, 0
    while not truncated:
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert not terminated
        steps += 1
        rewards.append(reward)
        fingertip = env.unwrapped.get_body_com("fingertip")[:2]
        target = env.unwrapped.get_body_com("target")[:2]
        assert info["distance"] == pytest.approx(np.linalg.norm(fingertip - target))
        assert reward == float(info["distance"] <= 0.015) == float(info["is_success"])
    assert steps == 50
    assert set(rewards) <= {0.0, 1.0}


@pytest.mark.parametrize("action", range(5))
def test_reward_is_one_at_the_goal_and_no_control_cost(action):
    """A step that ends at the goal pays exactly 1, whatever torque it applied: no control cost."""
    env = DiscreteSparseReacherEnv()
    env.reset(seed=0)
    qpos, qvel = env.data.qpos.copy(), np.zeros_like(env.data.qvel)
    # Where this action takes the fingertip from (qpos, qvel) ...
    env.set_state(qpos, qvel)
    env.step(action)
    qpos[-2:] = env.get_body_com("fingertip")[:2]
    # ... is where the target goes; the same step again (the target has no contacts: the arm moves the same)
    env.set_state(qpos, qvel)
    _, reward, _, _, info = env.step(action)
    assert info["distance"] < 1e-6 and info["is_success"]
    assert reward == 1.0  # less if a control cost (Reacher-v5's: weight * |torque|^2) were subtracted
    # Reacher-v5 itself, from the same state with the same torque, charges that cost
    reacher = gym.make("Reacher-v5").unwrapped
    reacher.reset(seed=0)
    reacher.set_state(qpos, qvel)
    torque = env.torque * ACTION_DIRECTIONS[action]
    _, dense_reward, _, _, dense_info = reacher.step(torque)
    assert dense_reward == pytest.approx(dense_info["reward_dist"] + dense_info["reward_ctrl"])
    assert (dense_info["reward_ctrl"] < 0) == (action != 0)


@pytest.mark.parametrize("action", range(5))
def test_actions_apply_the_torque_to_their_joint(action):
    env = DiscreteSparseReacherEnv(torque=0.5)
    env.reset(seed=1)
    env.set_state(env.data.qpos.copy(), np.zeros_like(env.data.qvel))
    env.step(action)
    joint_velocities = env.data.qvel[:2]
    expected_sign = ACTION_DIRECTIONS[action]
    assert np.all(np.sign(np.round(joint_velocities, 2)) == expected_sign)
    assert np.allclose(env.data.ctrl, 0.5 * expected_sign)


def test_bad_parameters():
    with pytest.raises(ValueError, match="torque"):
        DiscreteSparseReacherEnv(torque=0.0)
    with pytest.raises(ValueError, match="goal_radius"):
        DiscreteSparseReacherEnv(goal_radius=-1.0)
    env = DiscreteSparseReacherEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(5)
