"""
Credit over time: which of the frames a person saw a key press was about. A press is credited to each frame shown
in a window before it, with a weight: the probability, under a reaction-time density, that the press came that
long after the frame (the integral of the density over the interval the frame was on screen, as Deep TAMER does).
"""

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy import special

#: The names ``credit=`` takes (or a ``ReactionTimeDensity``, or a callable: a density of the delay in seconds)
CREDIT_NAMES = ("gamma", "uniform", "point")
#: Frames whose weight is below this are not credited
MIN_CREDIT_WEIGHT = 0.05
#: TAMER's densities (Knox & Stone): Gamma(2, 0.28) s, uniform on [0.2, 0.6] s
TAMER_GAMMA_SHAPE, TAMER_GAMMA_SCALE = 2.0, 0.28
TAMER_UNIFORM = (0.2, 0.6)
#: The window a press may be about: no density reaches further back than this (seconds)
MAX_CREDIT_WINDOW = 4.0


class ReactionTimeDensity(ABC):
    """The density of the delay between the frame a press is about and the press (seconds, >= 0)."""

    name: str

    @abstractmethod
    def cdf(self, delays: np.ndarray) -> np.ndarray:
        """The probability that the delay is at most each of ``delays``."""

    @abstractmethod
    def shifted(self, shift: float) -> "ReactionTimeDensity":
        """The same density moved ``shift`` seconds later (what fitting a person's reaction time changes)."""

    @property
    @abstractmethod
    def median(self) -> float:
        """The median delay (seconds)."""

    @property
    @abstractmethod
    def window(self) -> float:
        """How far back a press may be about: the delay below which almost all (99.9%) of the density lies."""

    def weights(self, intervals: np.ndarray) -> np.ndarray:
        """
        The weight of each frame: the probability that the press was about it.

        :param intervals: shape (..., 2): for each frame, how long before the press it appeared and was replaced
            (seconds; 0 for the frame on screen; a negative pair is no frame: weight 0)
        """
        intervals = np.asarray(intervals, dtype=np.float64)
        return np.clip(self.cdf(intervals[..., 0]) - self.cdf(intervals[..., 1]), 0.0, 1.0)

    def describe(self) -> dict[str, Any]:
        """The density as JSON (what the log and the page are told)."""
        return {"credit": self.name, "median": self.median}


class GammaDensity(ReactionTimeDensity):
    """
    A Gamma density of the delay, moved ``location`` seconds later: TAMER's Gamma(2, 0.28) s by default.

    :param shape: the shape k (> 0)
    :param scale: the scale theta in seconds (> 0)
    :param location: the shortest delay (seconds, >= 0)
    """

    name = "gamma"

    def __init__(self, shape: float = TAMER_GAMMA_SHAPE, scale: float = TAMER_GAMMA_SCALE, location: float = 0.0) -> None:
        if not (math.isfinite(shape) and shape > 0):
            raise ValueError(f"credit shape must be > 0, got {shape}")
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"credit scale must be > 0, got {scale}")
        if not (math.isfinite(location) and location >= 0):
            raise ValueError(f"credit location must be >= 0, got {location}")
        self.shape, self.scale, self.location = float(shape), float(scale), float(location)

    def cdf(self, delays: np.ndarray) -> np.ndarray:
        return special.gammainc(self.shape, np.maximum(np.asarray(delays) - self.location, 0.0) / self.scale)

    def shifted(self, shift: float) -> "GammaDensity":
        return GammaDensity(self.shape, self.scale, max(0.0, self.location + shift))

    @property
    def median(self) -> float:
        return self.location + self.scale * float(special.gammaincinv(self.shape, 0.5))

    @property
    def window(self) -> float:
        return min(MAX_CREDIT_WINDOW, self.location + self.scale * float(special.gammaincinv(self.shape, 0.999)))

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "shape": self.shape, "scale": self.scale, "location": self.location}


class UniformDensity(ReactionTimeDensity):
    """
    A uniform density of the delay on [``low``, ``high``] seconds: TAMER's [0.2, 0.6] s by default.

    :param low: the shortest delay (>= 0)
    :param high: the longest (> ``low``)
    """

    name = "uniform"

    def __init__(self, low: float = TAMER_UNIFORM[0], high: float = TAMER_UNIFORM[1]) -> None:
        if not (math.isfinite(low) and math.isfinite(high) and 0 <= low < high <= MAX_CREDIT_WINDOW):
            raise ValueError(f"credit low and high must satisfy 0 <= low < high <= {MAX_CREDIT_WINDOW}, got {low}, {high}")
        self.low, self.high = float(low), float(high)

    def cdf(self, delays: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(delays) - self.low) / (self.high - self.low), 0.0, 1.0)

    def shifted(self, shift: float) -> "UniformDensity":
        shift = max(shift, -self.low)
        return UniformDensity(self.low + shift, min(MAX_CREDIT_WINDOW, self.high + shift))

    @property
    def median(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def window(self) -> float:
        return self.high

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "low": self.low, "high": self.high}


class PointDensity(ReactionTimeDensity):
    """
    Every press is about the frame on screen ``reaction_time`` seconds before it (weight 1).

    :param reaction_time: the delay (seconds, >= 0)
    """

    name = "point"

    def __init__(self, reaction_time: float = 0.2) -> None:
        if not (math.isfinite(reaction_time) and 0 <= reaction_time <= MAX_CREDIT_WINDOW):
            raise ValueError(f"reaction_time must be in [0, {MAX_CREDIT_WINDOW}] seconds, got {reaction_time}")
        self.reaction_time = float(reaction_time)

    def cdf(self, delays: np.ndarray) -> np.ndarray:
        # (at the delay itself: the frame shown exactly reaction_time before is the one; one on screen still is not)
        return (np.asarray(delays) >= self.reaction_time).astype(np.float64)

    def shifted(self, shift: float) -> "PointDensity":
        return PointDensity(min(MAX_CREDIT_WINDOW, max(0.0, self.reaction_time + shift)))

    @property
    def median(self) -> float:
        return self.reaction_time

    @property
    def window(self) -> float:
        return self.reaction_time

    def weights(self, intervals: np.ndarray) -> np.ndarray:
        intervals = np.asarray(intervals, dtype=np.float64)
        # The frame on screen at press - reaction_time: appeared at or before it, replaced after it
        replaced = intervals[..., 1]
        before = (replaced < self.reaction_time) | ((replaced == 0) & (self.reaction_time == 0))  # (0: the one on screen)
        return ((intervals[..., 0] >= self.reaction_time) & before).astype(np.float64)


class CallableDensity(ReactionTimeDensity):
    """
    A density given as a function of the delay in seconds (integrated numerically on a 1 ms grid over
    [0, ``window``]; normalised there).

    :param density: ``density(delays) -> values`` (NumPy arrays), >= 0
    :param window: the longest delay it has mass at (seconds)
    :param shift: moves it this many seconds later
    """

    name = "callable"

    def __init__(self, density: Callable[[np.ndarray], np.ndarray], window: float = 2.0, shift: float = 0.0) -> None:
        if not (math.isfinite(window) and 0 < window <= MAX_CREDIT_WINDOW):
            raise ValueError(f"credit window must be in (0, {MAX_CREDIT_WINDOW}] seconds, got {window}")
        self.density, self._window, self.shift = density, float(window), float(shift)
        grid = np.linspace(0.0, self._window, round(self._window * 1000) + 1)
        values = np.asarray(density(grid), dtype=np.float64).reshape(-1)
        if values.shape != grid.shape or not np.all(np.isfinite(values)) or (values < 0).any() or values.sum() <= 0:
            raise ValueError("credit: a callable density must return finite values >= 0 for an array of delays, not all 0")
        cumulative = np.concatenate([[0.0], np.cumsum(0.5 * (values[1:] + values[:-1]) * np.diff(grid))])
        self._grid, self._cumulative = grid + self.shift, cumulative / cumulative[-1]

    def cdf(self, delays: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(delays, dtype=np.float64), self._grid, self._cumulative, left=0.0, right=1.0)

    def shifted(self, shift: float) -> "CallableDensity":
        return CallableDensity(self.density, self._window, max(-float(self._grid[0] - self.shift), self.shift + shift))

    @property
    def median(self) -> float:
        return float(np.interp(0.5, self._cumulative, self._grid))

    @property
    def window(self) -> float:
        return min(MAX_CREDIT_WINDOW, float(self._grid[-1]))


def make_density(credit: Any, reaction_time: float = 0.2, **parameters: float) -> ReactionTimeDensity:
    """
    The reaction-time density ``credit`` names.

    :param credit: ``"gamma"``, ``"uniform"``, ``"point"``, a ``ReactionTimeDensity``, or a callable density of the
        delay in seconds
    :param reaction_time: the delay of ``"point"``
    :param parameters: the density's shape parameters (``"gamma"``: shape, scale, location; ``"uniform"``: low,
        high; a callable: window)
    """
    if isinstance(credit, ReactionTimeDensity):
        if parameters:
            raise ValueError(f"credit_parameters: a ReactionTimeDensity takes none, got {sorted(parameters)}")
        return credit
    accepted = {"gamma": ("shape", "scale", "location"), "uniform": ("low", "high"), "point": ()}
    if isinstance(credit, str):
        if credit not in CREDIT_NAMES:
            raise ValueError(f"credit must be one of {CREDIT_NAMES}, a ReactionTimeDensity or a callable, got {credit!r}")
        unknown = sorted(set(parameters) - set(accepted[credit]))
        if unknown:
            raise ValueError(f"credit_parameters: {credit!r} takes {list(accepted[credit])}, got {unknown}")
        if credit == "gamma":
            return GammaDensity(**parameters)
        if credit == "uniform":
            return UniformDensity(**parameters)
        return PointDensity(reaction_time)
    if callable(credit):
        unknown = sorted(set(parameters) - {"window"})
        if unknown:
            raise ValueError(f"credit_parameters: a callable credit takes ['window'], got {unknown}")
        return CallableDensity(credit, **parameters)
    raise ValueError(f"credit must be one of {CREDIT_NAMES}, a ReactionTimeDensity or a callable, got {credit!r}")


def credited_frames(density: ReactionTimeDensity, intervals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Which frames a press is credited to, and their weights: those of weight at least ``MIN_CREDIT_WEIGHT``.

    :param density: the reaction-time density
    :param intervals: shape (n, 2), see ``ReactionTimeDensity.weights``
    :return: the frames' positions in ``intervals`` and their weights
    """
    weights = density.weights(intervals)
    kept = np.flatnonzero(weights >= MIN_CREDIT_WEIGHT)
    return kept, weights[kept]


#: Fitting a person's reaction time: how many presses it needs first, how often it runs again (presses), how many of the
#: latest presses it reads, the shifts it tries (seconds)
MIN_PRESSES_TO_FIT = 100
FIT_EVERY = 100
FIT_PRESSES = 1000
FIT_SHIFTS = np.round(np.arange(-0.6, 1.2001, 0.025), 4)
#: The medians a fitted reaction time may have (seconds): what people's reactions to a frame span
FIT_MEDIANS = (0.1, 1.5)
#: A fitted move must raise the agreement by this many of its standard errors
FIT_MARGIN = 4.0
#: Neighbours compared, and the presses too close in time to be compared (they saw nearly the same frames)
FIT_NEIGHBOURS = 5
FIT_MIN_STEP_GAP = 10


def label_agreement(
    observations: np.ndarray, actions: np.ndarray, labels: np.ndarray, timesteps: np.ndarray, valid: np.ndarray
) -> tuple[float, float]:
    """
    How consistent labels are with each other: the mean fraction, over the labels, of their nearest labels (same
    action, nearest observations, not about nearly the same step) that say the same, less the fraction that labels
    drawn at random at the action's positive rate would (0: no more consistent than chance). Observations are
    scaled per entry by their spread first. Returned with its standard error.

    :param observations: shape (n, d)
    :param actions: shape (n,)
    :param labels: shape (n,), 0 or 1
    :param timesteps: shape (n,)
    :param valid: shape (n,), which entries count
    """
    spread = observations[valid].std(axis=0) if valid.any() else np.ones(observations.shape[1])
    scaled = observations / np.where(spread > 1e-8, spread, 1.0)
    agreements: list[np.ndarray] = []
    for action in np.unique(actions[valid]):
        members = np.flatnonzero(valid & (actions == action))
        if len(members) < 2:
            continue
        points = scaled[members]
        distances = ((points[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
        distances[np.abs(timesteps[members][:, None] - timesteps[members][None, :]) < FIT_MIN_STEP_GAP] = np.inf
        k = min(FIT_NEIGHBOURS, len(members) - 1)
        nearest = np.argpartition(distances, k - 1, axis=1)[:, :k]
        finite = np.isfinite(np.take_along_axis(distances, nearest, axis=1))
        same = (labels[members][nearest] == labels[members][:, None]) & finite
        counted = finite.sum(axis=1)
        # Above what labels drawn at the action's positive rate would agree by chance (a skewed set agrees anyway)
        rate = labels[members].mean()
        chance = rate**2 + (1.0 - rate) ** 2
        agreements.append(same.sum(axis=1)[counted > 0] / counted[counted > 0] - chance)
    values = np.concatenate(agreements) if agreements else np.zeros(0)
    if not len(values):
        return math.nan, math.nan
    return float(values.mean()), float(values.std() / np.sqrt(len(values)))


def _agreement_at(
    density: ReactionTimeDensity,
    intervals: np.ndarray,
    observations: np.ndarray,
    actions: np.ndarray,
    steps: np.ndarray,
    labels: np.ndarray,
) -> tuple[float, float]:
    """``label_agreement`` of the presses, each credited to its frame of largest weight under ``density``."""
    presses = np.arange(len(intervals))
    weights = density.weights(intervals)
    top = np.argmax(weights, axis=1)
    valid = weights[presses, top] >= MIN_CREDIT_WEIGHT
    if valid.sum() < MIN_PRESSES_TO_FIT // 2:
        return math.nan, math.nan
    return label_agreement(observations[presses, top], actions[presses, top], labels, steps[presses, top], valid)


def fit_shift(
    density: ReactionTimeDensity,
    intervals: np.ndarray,
    observations: np.ndarray,
    actions: np.ndarray,
    steps: np.ndarray,
    labels: np.ndarray,
) -> tuple[float, float]:
    """
    The shift of ``density`` that makes a person's labels most consistent with each other (``label_agreement``):
    for each shift tried, each press is credited to its frame of largest weight.

    :param density: the density to move
    :param intervals: shape (n_presses, n_frames, 2): each press's frames' intervals (a negative pair: no frame)
    :param observations: shape (n_presses, n_frames, d): their observations, flat
    :param actions: shape (n_presses, n_frames): the action each frame's label is about (the one taken, or the
        advised one)
    :param steps: shape (n_presses, n_frames): their time steps
    :param labels: shape (n_presses,): the presses' labels (1 right, 0 wrong; advice: 1)
    :return: the best shift (seconds; 0 unless it beats the density as given by ``FIT_MARGIN`` standard errors of
        the agreement) and the agreement it reaches (``(0.0, nan)`` when nothing could be compared)
    """
    data = (intervals, observations, actions, steps, labels)
    scores = {}
    for shift in FIT_SHIFTS:
        candidate = density.shifted(float(shift))
        if FIT_MEDIANS[0] <= candidate.median <= FIT_MEDIANS[1] or shift == 0:
            scores[float(shift)] = _agreement_at(candidate, *data)
    finite = {shift: score for shift, score in scores.items() if math.isfinite(score[0])}
    if not finite:
        return 0.0, math.nan
    best = max(finite, key=lambda shift: (finite[shift][0], -abs(shift)))
    # A move must beat the density as given by more than the noise of the agreement
    unshifted = finite.get(0.0, (-math.inf, 0.0))[0]
    if finite[best][0] - unshifted <= FIT_MARGIN * finite[best][1]:
        return 0.0, finite.get(0.0, finite[best])[0]
    return best, finite[best][0]
