"""What the teaching page tells a person about a task: its goal, the names of its actions and of its observation's
entries, and whether its actions are directions (then the arrow keys' meaning, right/wrong, must be said)."""

import dataclasses
from collections.abc import Sequence
from typing import Any


@dataclasses.dataclass(frozen=True)
class TaskDescription:
    """
    A task as the page states it.

    :param task: its goal, one sentence a person can act on
    :param action_names: the name of each action (``None``: the env's ``action_names``, else ``action k``)
    :param observation_names: the name of each entry of the (flat) observation, if known
    :param directional: whether actions are directions (left/right): the page says that the arrow keys mean
        right/wrong, not left/right
    """

    task: str
    action_names: tuple[str, ...] | None = None
    observation_names: tuple[str, ...] | None = None
    directional: bool = False


#: The tasks the page knows: the sparse Reacher and Gymnasium's classic-control and Box2D tasks with discrete actions
KNOWN_TASKS: dict[str, TaskDescription] = {
    "DiscreteSparseReacher-v0": TaskDescription(
        "Bring the fingertip (the green tip of the arm) to the red target and keep it there.",
        (
            "idle",
            "shoulder ↺ (counter-clockwise)",
            "shoulder ↻ (clockwise)",
            "elbow ↺ (counter-clockwise)",
            "elbow ↻ (clockwise)",
        ),
        (
            "cos shoulder",
            "cos elbow",
            "sin shoulder",
            "sin elbow",
            "target x",
            "target y",
            "shoulder velocity",
            "elbow velocity",
            "fingertip - target x",
            "fingertip - target y",
        ),
    ),
    "CartPole-v1": TaskDescription(
        "Keep the pole upright by pushing the cart left or right, and keep the cart on the track.",
        ("push left", "push right"),
        ("cart position", "cart velocity", "pole angle", "pole angular velocity"),
        directional=True,
    ),
    "CartPole-v0": TaskDescription(
        "Keep the pole upright by pushing the cart left or right, and keep the cart on the track.",
        ("push left", "push right"),
        ("cart position", "cart velocity", "pole angle", "pole angular velocity"),
        directional=True,
    ),
    "MountainCar-v0": TaskDescription(
        "Drive the car up the right hill to the flag: it is too weak to climb directly, so rock back and forth.",
        ("accelerate left", "don't accelerate", "accelerate right"),
        ("position", "velocity"),
        directional=True,
    ),
    "Acrobot-v1": TaskDescription(
        "Swing the free end of the two-link arm up above the line, by torques on the joint between the links.",
        ("torque -1", "no torque", "torque +1"),
        ("cos θ1", "sin θ1", "cos θ2", "sin θ2", "θ1 velocity", "θ2 velocity"),
    ),
    "LunarLander-v3": TaskDescription(
        "Land the lander gently on the pad between the two flags, using as little fuel as it can.",
        ("do nothing", "fire left engine", "fire main engine", "fire right engine"),
        ("x", "y", "x velocity", "y velocity", "angle", "angular velocity", "left leg touches", "right leg touches"),
        directional=True,
    ),
}


def _names(names: Sequence[Any] | None, count: int, what: str) -> tuple[str, ...] | None:
    if names is None:
        return None
    listed = tuple(str(name) for name in names)
    if len(listed) != count:
        raise ValueError(f"{what}: expected {count} names, got {len(listed)}")
    return listed


def describe_task(
    env_id: str | None,
    n_actions: int,
    observation_size: int | None,
    task: str | None = None,
    action_names: Sequence[Any] | None = None,
    observation_names: Sequence[Any] | None = None,
    env_action_names: Sequence[Any] | None = None,
) -> TaskDescription:
    """
    What the page says of a task: the names given, else the known task's (``KNOWN_TASKS``), else the env's own
    ``action_names``, else ``action k`` and the env id.

    :param env_id: the env's id (``env.spec.id``), if it has one
    :param n_actions: the number of actions
    :param observation_size: the number of entries of the flat observation (``None``: not a flat ``Box``)
    :param task: the goal, as a sentence (``None``: the known task's, else "Task: <env id>")
    :param action_names: a name per action
    :param observation_names: a name per entry of the observation
    :param env_action_names: the env's ``action_names`` attribute, if any
    """
    known = KNOWN_TASKS.get(env_id or "")
    given_actions = _names(action_names, n_actions, "action_names")
    if observation_names is not None and observation_size is None:
        raise ValueError("observation_names: the observation is not a flat Box, its entries cannot be named")
    given_observations = _names(observation_names, observation_size or 0, "observation_names")
    known_actions = known.action_names if known is not None and known.action_names is not None else None
    if known_actions is not None and len(known_actions) != n_actions:
        known_actions = None  # (the env was made with other settings)
    known_observations = known.observation_names if known is not None else None
    if known_observations is not None and len(known_observations) != observation_size:
        known_observations = None
    env_names = None
    if env_action_names is not None:
        try:
            env_names = _names(env_action_names, n_actions, "action_names")
        except (TypeError, ValueError):
            env_names = None
    goal = task if task is not None else (known.task if known is not None else f"Task: {env_id or 'an unnamed env'}.")
    return TaskDescription(
        task=str(goal),
        action_names=given_actions or known_actions or env_names or tuple(f"action {k}" for k in range(n_actions)),
        observation_names=given_observations or known_observations,
        directional=known.directional if known is not None else False,
    )
