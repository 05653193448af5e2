"""
A person teaches the agent from a web browser (the optional extra ``pip install "sb3-policy-shaping[human]"``):
``HumanFeedbackCallback`` serves a page that shows the training live and turns key presses into labels;
``FeedbackLogWriter``/``FeedbackLog`` record the labels and read them back.
"""

from sb3_policy_shaping.human.callback import HumanFeedbackCallback
from sb3_policy_shaping.human.feedback_log import KINDS, FeedbackLog, FeedbackLogWriter, make_record
from sb3_policy_shaping.human.server import FeedbackServer, MessageError, parse_message

__all__ = [
    "KINDS",
    "FeedbackLog",
    "FeedbackLogWriter",
    "FeedbackServer",
    "HumanFeedbackCallback",
    "MessageError",
    "make_record",
    "parse_message",
]
