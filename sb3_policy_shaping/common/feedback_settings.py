"""
The settings of learning from feedback, checked in one place: those that ``PolicyShapingDQN``,
``PolicyShapingQRDQN`` and ``TamerDQN`` share (``FeedbackSettings``) and those of the feedback ensemble of the
policy-shaping algorithms (``ShapingSettings``). Each algorithm writes them out in its own constructor (as
QR-DQN repeats DQN's parameters); ``tests/test_algorithm_contract.py`` checks that they agree with these classes.
"""

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar, TypeVar

from sb3_policy_shaping import paper
from sb3_policy_shaping.checks import (
    check_above_half,
    check_attenuation,
    check_bool,
    check_choice,
    check_consistency,
    check_consistency_prior,
    check_layer_sizes,
    check_non_negative,
    check_non_negative_int,
    check_positive,
    check_positive_int,
    check_probability,
    check_rate,
)
from sb3_policy_shaping.common.queries import AUTO, budget_choice, check_query_settings

#: What the feedback network can read (``FeedbackSettings.feedback_representation``)
REPRESENTATIONS = ("raw", "dynamics", "q_features")

SettingsT = TypeVar("SettingsT", bound="Settings")


class Settings:
    """A group of keyword arguments of an algorithm: a frozen dataclass whose docstring documents every field."""

    #: The fields that the policy receives (through ``policy_kwargs``); the others stay with the algorithm
    policy_fields: ClassVar[tuple[str, ...]] = ()
    __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]  # (each subclass is a dataclass)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The names of the settings (the dataclass's fields)."""
        return tuple(field.name for field in dataclasses.fields(cls))

    @classmethod
    def from_arguments(cls: type[SettingsT], arguments: Mapping[str, Any]) -> SettingsT:
        """
        The settings among an algorithm's constructor arguments, checked (``from_arguments(locals())``: the
        constructor writes each setting out once, in its signature).

        :param arguments: the constructor's arguments by name; every setting must be among them
        """
        return cls(**{name: arguments[name] for name in cls.names()})

    def algorithm_values(self) -> dict[str, Any]:
        """The values the algorithm keeps as attributes of the same names."""
        return {name: getattr(self, name) for name in self.names() if name not in self.policy_fields}

    def policy_values(self) -> dict[str, Any]:
        """The values the policy receives as keyword arguments."""
        return {name: getattr(self, name) for name in self.policy_fields}


@dataclasses.dataclass(frozen=True)
class FeedbackSettings(Settings):
    """
    How an algorithm learns from feedback (the paper's schedule by default: labels for the first 10,000 steps,
    the feedback network trained every 10 steps, then every 50).

    :param attenuation: alpha in (0, 1): the feedback's influence decays as ``alpha^t`` (DPS clamps pi_F to
        ``0.5 +- 0.5 alpha^t``, DQN-TAMER weighs its human reward by ``alpha^t``)
    :param feedback_stop: number of steps during which the teacher gives feedback (>= 0)
    :param feedback_learning_rate: learning rate of the feedback network (Adam, fused where torch can)
    :param feedback_l2: L2 regularisation of the feedback network's weights (>= 0): the loss gets ``l2 * ||w||^2``
    :param feedback_normalize_observations: whether the feedback network standardises flat (``Box``) observations
        feature by feature, with the mean and standard deviation of the labelled observations (the paper does not)
    :param feedback_net_arch: layer sizes of the feedback network's base (default [64, 64])
    :param feedback_batch_size: minibatch size of the feedback network's training (>= 1)
    :param feedback_gradient_steps: gradient steps each time the feedback network is trained (>= 1)
    :param feedback_gradient_steps_after_stop: gradient steps per training after ``feedback_stop`` (>= 1; default 1:
        the labels no longer change, and more buy nothing measurable, see the ablation in the docs; ``None``: as many as
        ``feedback_gradient_steps``)
    :param feedback_train_freq: train the feedback network every this many steps while feedback comes (>= 1)
    :param feedback_train_freq_after_stop: train it every this many steps after ``feedback_stop`` (>= 1)
    :param feedback_query: which steps of the feedback period the teacher is asked about: ``"every_step"`` (the
        paper), ``"random"`` (``feedback_budget`` steps drawn at random), ``"uncertainty"`` (the steps where the
        feedback ensemble's heads disagree most on the action taken, spread over the period; Deep Policy Shaping only)
        or ``"auto"`` (every step without a budget, else the measured best way to spend it: ``budget_choice``); kept
        as the strategy it stands for
    :param feedback_budget: the number of labels to ask for in the feedback period (1 to ``feedback_stop``;
        ``None``: no limit, only with ``"every_step"`` or ``"auto"``)
    :param feedback_representation: what the feedback network reads: ``"raw"`` (the observation, the paper),
        ``"dynamics"`` (the observation, through a base also trained without labels on the replay buffer's
        transitions, to predict the change of observation an action makes and the action between two observations;
        flat ``Box`` observations only) or ``"q_features"`` (the Q-network's last hidden layer, detached)
    """

    attenuation: float = 0.99999
    feedback_stop: int = paper.FEEDBACK_STOP
    feedback_learning_rate: float = 5e-3
    feedback_l2: float = 1e-4
    feedback_normalize_observations: bool = True
    feedback_net_arch: list[int] | None = None
    feedback_batch_size: int = 256
    feedback_gradient_steps: int = 4
    feedback_gradient_steps_after_stop: int | None = 1
    feedback_train_freq: int = paper.FEEDBACK_TRAIN_FREQ
    feedback_train_freq_after_stop: int = paper.FEEDBACK_TRAIN_FREQ_AFTER_STOP
    feedback_query: str = "auto"
    feedback_budget: int | None = None
    feedback_representation: str = "raw"

    policy_fields: ClassVar[tuple[str, ...]] = (
        "feedback_learning_rate",
        "feedback_l2",
        "feedback_normalize_observations",
        "feedback_net_arch",
        "feedback_representation",
    )

    def __post_init__(self) -> None:
        checked: dict[str, Any] = {
            "attenuation": check_attenuation(self.attenuation),
            "feedback_stop": check_non_negative_int(self.feedback_stop, "feedback_stop"),
            "feedback_learning_rate": check_positive(self.feedback_learning_rate, "feedback_learning_rate"),
            "feedback_l2": check_non_negative(self.feedback_l2, "feedback_l2"),
            "feedback_normalize_observations": check_bool(
                self.feedback_normalize_observations, "feedback_normalize_observations"
            ),
            "feedback_net_arch": check_layer_sizes(self.feedback_net_arch, "feedback_net_arch"),
            "feedback_batch_size": check_positive_int(self.feedback_batch_size, "feedback_batch_size"),
            "feedback_gradient_steps": check_positive_int(self.feedback_gradient_steps, "feedback_gradient_steps"),
            "feedback_gradient_steps_after_stop": None
            if self.feedback_gradient_steps_after_stop is None
            else check_positive_int(self.feedback_gradient_steps_after_stop, "feedback_gradient_steps_after_stop"),
            "feedback_train_freq": check_positive_int(self.feedback_train_freq, "feedback_train_freq"),
            "feedback_train_freq_after_stop": check_positive_int(
                self.feedback_train_freq_after_stop, "feedback_train_freq_after_stop"
            ),
        }
        checked["feedback_query"], checked["feedback_budget"] = check_query_settings(
            self.feedback_query, self.feedback_budget, checked["feedback_stop"], allow_auto=True
        )
        checked["feedback_representation"] = check_choice(
            self.feedback_representation, "feedback_representation", REPRESENTATIONS
        )
        _set_checked(self, checked)


@dataclasses.dataclass(frozen=True)
class ShapingSettings(Settings):
    """
    The noise model and the ensemble of Deep Policy Shaping.

    :param consistency: C in [0, 1], the assumed probability that a label is right (the paper sets C = P), or
        ``"auto"``: estimated online from the labels, for each trainer (see ``ConsistencyEstimator``)
    :param consistency_prior: with ``consistency="auto"``, the consistency assumed before any label, in [0.5, 1)
    :param n_feedback_heads: size of the feedback ensemble (>= 1)
    :param feedback_head_arch: hidden layer sizes of each head (default none: linear heads)
    :param feedback_bootstrap: the probability, in (0, 1], that a label is in a head's view of the labels: each head
        trains on its own view (an online bootstrap), so that the heads' spread measures what the agent has not
        been told. 1: every head trains on every label (the paper, whose heads differ only by their initialisation).
        Default (``None``): 0.5 with ``feedback_query="uncertainty"``, which uses the spread, else 1 (the views cost
        learning speed when every step is labelled: see the docs' queries page)
    :param feedback_pseudo_labels: the threshold tau in (0.5, 1) above which the ensemble labels unlabelled pairs
        itself: at each gradient step, a minibatch of the replay buffer's (observation, action taken) on which every
        head's probability that the action is optimal is above tau (label 1) or below 1 - tau (label 0) is learnt from
        with those labels, at ``feedback_pseudo_label_weight`` (SURF, Park et al. 2022). ``None``: off (the paper)
    :param feedback_pseudo_label_weight: the weight of the pseudo-labels' loss beside the labels' (> 0)
    :param feedback_positive_others_weight: in [0, 1]: each label "optimal" also labels every other action of its
        observation "not optimal" at this weight (as advice does, see ``AdviceTeacher``); 0: not (the paper)
    """

    consistency: float | str = 1.0
    consistency_prior: float = 0.8
    n_feedback_heads: int = 5
    feedback_head_arch: list[int] | None = None
    feedback_bootstrap: float | None = None
    feedback_pseudo_labels: float | None = None
    feedback_pseudo_label_weight: float = 0.5
    feedback_positive_others_weight: float = 0.0

    policy_fields: ClassVar[tuple[str, ...]] = ("n_feedback_heads", "feedback_head_arch")

    def __post_init__(self) -> None:
        _set_checked(
            self,
            {
                "consistency": "auto" if self.consistency == "auto" else check_consistency(self.consistency),
                "consistency_prior": check_consistency_prior(self.consistency_prior),
                "n_feedback_heads": check_positive_int(self.n_feedback_heads, "n_feedback_heads (the ensemble size)"),
                "feedback_head_arch": check_layer_sizes(self.feedback_head_arch, "feedback_head_arch"),
                "feedback_bootstrap": None
                if self.feedback_bootstrap is None
                else check_rate(self.feedback_bootstrap, "feedback_bootstrap"),
                "feedback_pseudo_labels": None
                if self.feedback_pseudo_labels is None
                else check_above_half(self.feedback_pseudo_labels, "feedback_pseudo_labels (the confidence threshold tau)"),
                "feedback_pseudo_label_weight": check_positive(
                    self.feedback_pseudo_label_weight, "feedback_pseudo_label_weight"
                ),
                "feedback_positive_others_weight": check_probability(
                    self.feedback_positive_others_weight,
                    "feedback_positive_others_weight",
                    "the weight of the other actions' label 'not optimal'",
                ),
            },
        )


def resolve_auto(feedback: FeedbackSettings, uncertainty: bool) -> FeedbackSettings:
    """
    The settings with ``feedback_query="auto"`` replaced by the strategy it stands for (``budget_choice``).

    :param feedback: the checked settings
    :param uncertainty: whether the algorithm can ask by uncertainty
    """
    if feedback.feedback_query != AUTO:
        return feedback
    return dataclasses.replace(feedback, **budget_choice(feedback.feedback_budget, uncertainty))


def _set_checked(settings: Settings, values: dict[str, Any]) -> None:
    for name, value in values.items():
        object.__setattr__(settings, name, value)


def merge_policy_kwargs(policy_kwargs: dict[str, Any] | None, owner: str, **values: Any) -> dict[str, Any]:
    """
    Add an algorithm's settings to the policy's keyword arguments, refusing a key given in both places.

    :param policy_kwargs: the user's ``policy_kwargs``
    :param owner: name of the algorithm (for the error message)
    :param values: the settings the algorithm passes on to its policy
    """
    merged = dict(policy_kwargs or {})
    for key, value in values.items():
        if key in merged and merged[key] != value:
            raise ValueError(f"{key}: give it as an argument of {owner}, not in policy_kwargs")
        merged[key] = value
    return merged
