"""A token bucket: what limits how many labels a person (simulated, or on the teaching page) gives."""

from typing import Any

from sb3_policy_shaping.checks import check_at_least


class TokenBucket:
    """
    At most ``burst`` tokens, full at the start: ``add`` refills it (up to ``burst``), ``take`` spends one token if
    a whole one is there. The caller decides what refills it: elapsed seconds times a rate, or a share per step.

    :param burst: the most tokens it holds (>= 1)
    :param name: the parameter's name in the error for a bad ``burst``
    """

    def __init__(self, burst: Any, name: str = "burst") -> None:
        self.burst = check_at_least(burst, name, 1.0)
        self.tokens = self.burst

    def add(self, tokens: float) -> None:
        """Refill by ``tokens`` (>= 0), up to ``burst``."""
        self.tokens = min(self.burst, self.tokens + tokens)

    def take(self) -> bool:
        """Whether a whole token was there (it is spent if so)."""
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False
