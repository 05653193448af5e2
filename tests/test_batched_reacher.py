import gymnasium as gym
import mujoco
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env

from sb3_policy_shaping import SPARSE_REACHER_ID
from sb3_policy_shaping.envs import BatchedSparseReacher

#: The arm's link lengths in reacher.xml: shoulder to elbow, elbow to fingertip
LINK_LENGTHS = (0.1, 0.11)


def reaching_actions(observations: np.ndarray, rng: np.random.Generator, random_rate: float = 0.3) -> np.ndarray:
    """
    Actions that often bring the fingertip to the target (so the compared rewards are not all 0): bang-bang
    on the larger joint torque of a Jacobian-transpose controller with a little damping, or a random action
    with probability ``random_rate`` (so every action is taken).
    """
    angles = np.arctan2(observations[:, 2:4], observations[:, 0:2])
    fingertip_to_target = observations[:, 8:10].astype(np.float64)
    shoulder, elbow = angles[:, 0], angles.sum(axis=1)
    elbow_column = LINK_LENGTHS[1] * np.stack([-np.sin(elbow), np.cos(elbow)], axis=1)
    shoulder_column = LINK_LENGTHS[0] * np.stack([-np.sin(shoulder), np.cos(shoulder)], axis=1) + elbow_column
    torques = -np.stack([(shoulder_column * fingertip_to_target).sum(1), (elbow_column * fingertip_to_target).sum(1)], axis=1)
    torques -= 0.001 * observations[:, 6:8]
    joints = np.abs(torques).argmax(axis=1)
    actions = 1 + 2 * joints + (torques[np.arange(len(joints)), joints] < 0)
    random = rng.random(len(actions)) < random_rate
    actions[random] = rng.integers(0, 5, random.sum())
    return actions


def compare_with_gymnasium(seeds: list[int], n_steps: int, **kwargs) -> tuple[float, int]:
    """
    Step ``BatchedSparseReacher`` and one ``gym.make`` env per seed with the same actions, asserting they agree.

    :return: the total reward and the number of episode ends
    """
    batched = BatchedSparseReacher(len(seeds), **kwargs)
    envs = [gym.make(SPARSE_REACHER_ID, **kwargs) for _ in seeds]
    observations = batched.reset(seeds)
    assert observations.dtype == np.float32 and observations.shape == (len(seeds), 10)
    np.testing.assert_allclose(observations, [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)], rtol=0, atol=1e-6)
    rng = np.random.default_rng(0)
    total_reward, n_episode_ends = 0.0, 0
    for _ in range(n_steps):
        actions = reaching_actions(observations, rng)
        observations, rewards, terminated, truncated, info = batched.step(actions)
        for index, env in enumerate(envs):
            observation, reward, env_terminated, env_truncated, env_info = env.step(actions[index])
            np.testing.assert_allclose(info["terminal_observations"][index], observation, rtol=0, atol=1e-6)
            assert rewards[index] == reward
            assert terminated[index] == env_terminated and truncated[index] == env_truncated
            assert info["dones"][index] == (env_terminated or env_truncated)
            assert info["distance"][index] == pytest.approx(env_info["distance"], abs=1e-9)
            assert info["is_success"][index] == env_info["is_success"]
            if env_terminated or env_truncated:
                observation, _ = env.reset()
                n_episode_ends += 1
            np.testing.assert_allclose(observations[index], observation, rtol=0, atol=1e-6)
        total_reward += float(rewards.sum())
    return total_reward, n_episode_ends


def test_same_model_and_frame_skip_as_the_gymnasium_env():
    env = gym.make(SPARSE_REACHER_ID).unwrapped
    batched = BatchedSparseReacher(2)
    assert batched.frame_skip == env.frame_skip
    assert batched.model.opt.timestep == env.model.opt.timestep
    assert batched.model.opt.integrator == env.model.opt.integrator
    assert (batched.model.nq, batched.model.nv, batched.model.nu) == (env.model.nq, env.model.nv, env.model.nu)
    assert batched.action_space == env.action_space and batched.observation_space == env.observation_space


def test_equals_separate_gymnasium_envs_over_several_episodes():
    seeds = [0, 1, 42, 2**40 + 7]
    total_reward, n_episode_ends = compare_with_gymnasium(seeds, n_steps=175)
    assert n_episode_ends == 3 * len(seeds)  # 3 whole episodes each, then the fourth's first 25 steps
    assert total_reward >= 5  # the reward 1 was compared too


def test_equals_gymnasium_with_other_settings():
    # A shorter episode, a weaker torque and a wider goal: each must reach the copies as it reaches the env
    total_reward, n_episode_ends = compare_with_gymnasium(
        [3, 4, 5], n_steps=40, torque=0.5, goal_radius=0.05, max_episode_steps=7
    )
    assert n_episode_ends == 5 * 3
    assert total_reward >= 1


def test_equals_sb3_dummy_vec_env():
    n_envs, seed = 3, 10
    vec_env = make_vec_env(SPARSE_REACHER_ID, n_envs=n_envs, seed=seed)  # env i is seeded with seed + i
    batched = BatchedSparseReacher(n_envs)
    observations = batched.reset([seed + index for index in range(n_envs)])
    np.testing.assert_allclose(observations, vec_env.reset(), rtol=0, atol=1e-6)
    rng = np.random.default_rng(1)
    total_reward, n_dones = 0.0, 0
    for _ in range(110):
        actions = reaching_actions(observations, rng)
        observations, rewards, _, truncated, info = batched.step(actions)
        vec_observations, vec_rewards, vec_dones, vec_infos = vec_env.step(actions)
        np.testing.assert_allclose(observations, vec_observations, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(rewards, vec_rewards)
        np.testing.assert_array_equal(info["dones"], vec_dones)
        for index in np.flatnonzero(vec_dones):
            np.testing.assert_allclose(
                info["terminal_observations"][index], vec_infos[index]["terminal_observation"], rtol=0, atol=1e-6
            )
            assert truncated[index] == vec_infos[index]["TimeLimit.truncated"]
        total_reward += float(rewards.sum())
        n_dones += int(vec_dones.sum())
    assert n_dones == 2 * n_envs
    assert total_reward >= 1


def test_reset_reseeds_or_goes_on_with_each_copys_generator():
    batched = BatchedSparseReacher(2)
    env = gym.make(SPARSE_REACHER_ID)
    first = batched.reset([5, 6])
    np.testing.assert_allclose(first[0], env.reset(seed=5)[0], rtol=0, atol=1e-6)
    # None goes on with the copy's generator, as env.reset() does; a seed starts it again
    second = batched.reset([None, 6])
    np.testing.assert_allclose(second[0], env.reset()[0], rtol=0, atol=1e-6)
    assert not np.allclose(second[0], first[0])
    np.testing.assert_array_equal(second[1], first[1])
    np.testing.assert_array_equal(batched.reset([5, 6]), first)
    np.testing.assert_array_equal(batched.episode_steps, [0, 0])


def test_at_the_goal_the_reward_is_one():
    # With a goal radius wider than the arm's reach plus the target's range, every step ends at the goal
    batched = BatchedSparseReacher(3, goal_radius=0.5)
    batched.reset([0, 1, 2])
    _, rewards, _, _, info = batched.step(np.array([0, 1, 4]))
    np.testing.assert_array_equal(rewards, [1.0, 1.0, 1.0])
    assert info["is_success"].all() and (info["distance"] > 0).all()


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"n_envs": 0}, "n_envs"),
        ({"n_envs": 2.5}, "n_envs"),
        ({"n_envs": True}, "n_envs"),
        ({"n_envs": 2, "torque": 0.0}, "torque"),
        ({"n_envs": 2, "torque": 1.5}, "torque"),
        ({"n_envs": 2, "goal_radius": 0.0}, "goal_radius"),
        ({"n_envs": 2, "goal_radius": -0.1}, "goal_radius"),
        ({"n_envs": 2, "max_episode_steps": 0}, "max_episode_steps"),
        ({"n_envs": 2, "max_episode_steps": 10.5}, "max_episode_steps"),
    ],
)
def test_bad_arguments_raise_value_errors_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name):
        BatchedSparseReacher(**kwargs)


@pytest.mark.parametrize("seeds", [[1], [1, 2, 3], [1, -2], [1, 2.0], [1, "2"], [True, 2]])
def test_bad_seeds_raise(seeds):
    with pytest.raises(ValueError, match="seeds"):
        BatchedSparseReacher(2).reset(seeds)


@pytest.mark.parametrize(
    "actions, accepted",
    [
        (np.array([0, 5]), r"\[0, 4\]"),
        (np.array([-1, 0]), r"\[0, 4\]"),
        (np.array([0, 1, 2]), "one per copy"),
        (np.array([[0, 1]]), "one per copy"),
        (np.array([0.0, 1.0]), "integers"),
    ],
)
def test_bad_actions_raise(actions, accepted):
    batched = BatchedSparseReacher(2)
    with pytest.raises(RuntimeError, match="reset"):
        batched.step(np.array([0, 0]))
    batched.reset([0, 1])
    with pytest.raises(ValueError, match=rf"actions.*{accepted}"):
        batched.step(actions)


def test_collision_detection_is_skipped_only_where_nothing_can_collide():
    from sb3_policy_shaping.envs.batched_reacher import can_collide

    reacher = BatchedSparseReacher(1).model
    assert not can_collide(reacher) and reacher.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    ball = (
        '<mujoco><worldbody><geom type="plane" size="1 1 1"/>'
        '<body pos="0 0 1"><freejoint/><geom size=".1"/></body></worldbody></mujoco>'
    )
    assert can_collide(mujoco.MjModel.from_xml_string(ball))
    no_bits = ball.replace('<geom type="plane"', '<geom contype="0" conaffinity="0" type="plane"').replace(
        '<geom size=".1"/>', '<geom name="ball" contype="0" conaffinity="0" size=".1"/>'
    )
    assert not can_collide(mujoco.MjModel.from_xml_string(no_bits))
    paired = no_bits.replace(
        '<geom contype="0" conaffinity="0" type="plane"', '<geom name="floor" contype="0" conaffinity="0" type="plane"'
    )
    paired = paired.replace("</worldbody>", '</worldbody><contact><pair geom1="floor" geom2="ball"/></contact>')
    assert can_collide(mujoco.MjModel.from_xml_string(paired))
