"""
A person teaches the agent from a web browser (the optional extra ``pip install "sb3-policy-shaping[human]"``):
``HumanFeedbackCallback`` serves a page that shows the training live and turns key presses into labels;
``FeedbackLogWriter``/``FeedbackLog`` record the labels and read them back; the reaction-time densities credit a
press to the frames shown before it; ``describe_task`` is what the page says of a task.
"""

from sb3_policy_shaping.human.callback import HumanFeedbackCallback
from sb3_policy_shaping.human.credit import (
    CallableDensity,
    GammaDensity,
    PointDensity,
    ReactionTimeDensity,
    UniformDensity,
    make_density,
)
from sb3_policy_shaping.human.feedback_log import KINDS, FeedbackLog, FeedbackLogWriter, make_record
from sb3_policy_shaping.human.server import FeedbackServer, MessageError, parse_message
from sb3_policy_shaping.human.tasks import KNOWN_TASKS, TaskDescription, describe_task

__all__ = [
    "KINDS",
    "KNOWN_TASKS",
    "CallableDensity",
    "FeedbackLog",
    "FeedbackLogWriter",
    "FeedbackServer",
    "GammaDensity",
    "HumanFeedbackCallback",
    "MessageError",
    "PointDensity",
    "ReactionTimeDensity",
    "TaskDescription",
    "UniformDensity",
    "describe_task",
    "make_density",
    "make_record",
    "parse_message",
]
