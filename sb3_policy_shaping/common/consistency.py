"""
``consistency="auto"``: each trainer's consistency C (how often their labels are right) estimated online from the
labels, by expectation-maximisation (as Dawid and Skene estimate annotators' error rates), with the feedback
ensemble as the model of which actions are optimal.

Each label is judged by the ensemble's prediction made *before* the ensemble trained on it (when it arrives), so
that a network which has learnt a label by heart cannot vouch for it. E-step: for a label ``h`` of trainer ``k`` on
an action predicted optimal with probability ``p``, the posterior probability that the action is optimal is
``q = p c_h / (p c_h + (1 - p)(1 - c_h))``, ``c_h = C_k`` if ``h = 1`` else ``1 - C_k``. M-step: ``C_k`` is the
expected fraction of trainer ``k``'s labels that are right, ``E[h q + (1 - h)(1 - q)]``, with a prior of
``prior_strength`` labels at ``prior``. A prediction that knows nothing (``p`` the rate of optimal actions) leaves
the estimate where it is, but an over-confident one drags it down: the predictions of a network trained on fewer
than ``burn_in`` labels are not counted (measured on the Reacher at P = 0.75, one seed, 10,000 labels: counting
from 500 labels on gave 0.45, from 2,000 on 0.64, from 5,000 on 0.655), and a trainer's estimate replaces the
prior in the loss once ``min_labels`` of its labels count (otherwise early, confident mistakes of the network,
blamed on the trainer, would lower C, which makes the network learn less from the labels, and so on down to
C = 0.5, where it learns nothing).
"""

import warnings

import numpy as np

from sb3_policy_shaping.checks import check_consistency_prior, check_non_negative_int, check_positive, check_positive_int

#: The estimate used in the posterior is kept inside [EPSILON, 1 - EPSILON]; the one used in the loss inside
#: [0.5, 1 - EPSILON] (a trainer found worse than chance is taken as uninformative, not learnt from in reverse)
EPSILON = 1e-3


def label_posterior(probabilities: np.ndarray, labels: np.ndarray, consistency: np.ndarray) -> np.ndarray:
    """
    The probability that a labelled action is optimal, given the model's prior probability and the label
    (the E-step): ``p c_h / (p c_h + (1 - p)(1 - c_h))`` with ``c_h = C`` for a positive label, ``1 - C`` else.

    :param probabilities: the model's probability that each labelled action is optimal, in [0, 1]
    :param labels: the labels, 0 or 1
    :param consistency: the consistency of each label's trainer, in (0, 1)
    """
    c_h = np.where(labels > 0.5, consistency, 1.0 - consistency)
    optimal = probabilities * c_h
    return optimal / np.maximum(optimal + (1.0 - probabilities) * (1.0 - c_h), 1e-300)


class ConsistencyEstimator:
    """
    Online EM estimates of the consistency of each trainer (indexed as the feedback buffer's ``trainer_names``),
    from the model's prediction on each label made before it trained on it (``add_predictions``).

    :param prior: the consistency assumed before any label, in [0.5, 1)
    :param prior_strength: how many labels the prior weighs (> 0)
    :param burn_in: the predictions of a model trained on fewer labels than this are not counted (>= 0)
    :param min_labels: counted labels of a trainer before its estimate is used in the loss and judged (>= 1)
    """

    def __init__(self, prior: float = 0.8, prior_strength: float = 20.0, burn_in: int = 2000, min_labels: int = 200) -> None:
        self.prior = check_consistency_prior(prior)
        self.prior_strength = check_positive(prior_strength, "prior_strength")
        self.burn_in = check_non_negative_int(burn_in, "burn_in")
        self.min_labels = check_positive_int(min_labels, "min_labels")
        #: The model's probability that each label's action is optimal, predicted before it trained on the label
        self.predictions = np.zeros(0)
        #: How many labels the model had trained on when it made each prediction
        self.trained_on = np.zeros(0, dtype=np.int64)
        self._estimates = np.zeros(0)
        self._counts = np.zeros(0, dtype=np.int64)
        self.warned: set[int] = set()

    def __len__(self) -> int:
        return len(self.predictions)

    def add_predictions(self, probabilities: np.ndarray, trained_on: int) -> None:
        """
        Add the predictions on the labels that came after those already there (in the buffer's order).

        :param probabilities: the model's probability that each new label's action is optimal
        :param trained_on: how many labels the model that made them had trained on
        """
        probabilities = np.asarray(probabilities, dtype=np.float64).reshape(-1)
        self.predictions = np.concatenate([self.predictions, probabilities])
        self.trained_on = np.concatenate([self.trained_on, np.full(len(probabilities), int(trained_on), dtype=np.int64)])

    def reset(self) -> None:
        """Forget the predictions (another feedback buffer), keeping the estimates as the new starting point."""
        self.predictions = np.zeros(0)
        self.trained_on = np.zeros(0, dtype=np.int64)

    def estimates(self, n_trainers: int | None = None) -> np.ndarray:
        """The current estimate of each trainer's consistency (the prior for a trainer with no label yet)."""
        if n_trainers is not None and n_trainers > len(self._estimates):
            extra = n_trainers - len(self._estimates)
            self._estimates = np.concatenate([self._estimates, np.full(extra, self.prior)])
            self._counts = np.concatenate([self._counts, np.zeros(extra, dtype=np.int64)])
        return self._estimates.copy()

    def pooled_estimate(self) -> float:
        """The estimate over every trainer's labels together (weighted by their numbers of labels)."""
        if not self._counts.sum():
            return self.prior
        return float((self._estimates * self._counts).sum() / self._counts.sum())

    def loss_consistency(self, trainers: np.ndarray) -> np.ndarray:
        """
        The consistency of each label's trainer to use in the loss: the estimate, at least 0.5, once ``min_labels``
        of the trainer's labels count; the prior before.
        """
        trainers = np.asarray(trainers, dtype=np.int64)
        estimates = self.estimates(int(trainers.max()) + 1 if len(trainers) else None)
        used = np.where(self._counts >= self.min_labels, np.clip(estimates, 0.5, 1.0 - EPSILON), self.prior)
        return used[trainers]

    def update(self, trainers: np.ndarray, labels: np.ndarray, iterations: int = 1) -> None:
        """
        EM steps over every label that has a prediction.

        :param trainers: each label's trainer (an index), for the first ``len(self)`` labels or more
        :param labels: the labels, 0 or 1, same length
        :param iterations: EM steps, each from the estimates of the last
        """
        n = len(self.predictions)
        counted = self.trained_on >= self.burn_in
        trainers = np.asarray(trainers, dtype=np.int64).reshape(-1)[:n]
        labels = np.asarray(labels, dtype=np.float64).reshape(-1)[:n]
        if not n:
            return
        self.estimates(int(trainers.max()) + 1)
        trainers, labels, predictions = trainers[counted], labels[counted], self.predictions[counted]
        self._counts = np.bincount(trainers, minlength=len(self._estimates))
        pseudo_right = self.prior_strength * self.prior
        for _ in range(iterations):
            current = np.clip(self._estimates, EPSILON, 1.0 - EPSILON)
            posterior = label_posterior(predictions, labels, current[trainers])
            right = np.where(labels > 0.5, posterior, 1.0 - posterior)
            agreement = np.bincount(trainers, weights=right, minlength=len(self._estimates))
            self._estimates = (agreement + pseudo_right) / (self._counts + self.prior_strength)

    def check_better_than_chance(self, names: list[str]) -> list[str]:
        """
        Warn (once per trainer) about the trainers whose estimate fell below 0.5 after ``min_labels`` counted labels:
        their labels agree with the ensemble less often than chance (an adversarial or confused trainer), so they
        are treated as carrying no information (C = 0.5 in the loss) instead of being learnt from in reverse.

        :param names: the trainers' names, by index
        :return: the messages of the new warnings
        """
        estimates = self.estimates(len(names))
        messages = []
        for index, name in enumerate(names):
            if index not in self.warned and self._counts[index] >= self.min_labels and estimates[index] < 0.5:
                self.warned.add(index)
                message = (
                    f"consistency='auto': the labels of trainer {name!r} agree with the feedback network less often than "
                    f"chance (estimated C = {estimates[index]:.3f} < 0.5): an adversarial or confused trainer; their "
                    "labels are treated as uninformative (C = 0.5 in the loss)"
                )
                warnings.warn(message)
                messages.append(message)
        return messages
