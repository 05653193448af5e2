"""Running means and variances of rows that arrive a few at a time."""

import numpy as np


class RunningMoments:
    """
    The mean and variance of the rows added so far, from running sums of the rows less the first one (so that a
    large offset does not cancel the variance out).
    """

    def __init__(self) -> None:
        self.count = 0
        self.shift: np.ndarray | None = None
        self.total: np.ndarray | None = None
        self.square_total: np.ndarray | None = None

    def add(self, rows: np.ndarray) -> None:
        """Add ``rows`` (one flat row each)."""
        rows = np.asarray(rows, dtype=np.float64).reshape(len(rows), -1)
        if not len(rows):
            return
        if self.shift is None:
            self.shift = rows[0].copy()
            self.total, self.square_total = np.zeros_like(self.shift), np.zeros_like(self.shift)
        assert self.total is not None and self.square_total is not None
        centred = rows - self.shift
        self.total += centred.sum(axis=0)
        self.square_total += np.square(centred).sum(axis=0)
        self.count += len(rows)

    def moments(self) -> tuple[np.ndarray, np.ndarray]:
        """The mean and the (population) variance of the rows added."""
        if self.shift is None or self.total is None or self.square_total is None:
            raise ValueError("RunningMoments: no rows added yet")
        offset = self.total / self.count
        return self.shift + offset, np.maximum(self.square_total / self.count - np.square(offset), 0.0)
