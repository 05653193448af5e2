"""
Subnormal floats flushed to zero while the package's small networks compute.

The weights of a ReLU network's dead units, and their Adam moments, decay towards zero through the subnormal range
(below 1.2e-38 in float32). On a CPU every product with a subnormal operand takes a slow path: a few hundred of
them in a 64 x 64 layer make the feedback ensemble's forward pass several times slower (the performance note of the
docs has the figures). ``subnormals_flushed`` flushes them to zero (``torch.set_flush_denormal``: the calling
thread's flush-to-zero and denormals-are-zero flags, which NumPy on that thread obeys as well) for the span of a
computation, and puts the thread's previous setting back afterwards, so that nothing outside it (the user's code,
the environment) sees a change. The values it changes are below 1.2e-38.
"""

import contextlib
from collections.abc import Iterator

import numpy as np
import torch as th

# (built from its bits: a float conversion made while this thread flushes would give 0 for good)
_SUBNORMAL = np.array(0x00010000, dtype=np.uint32).view(np.float32)[()]  # 9.2e-41
_ONE = np.float32(1.0)


def flushing_subnormals() -> bool:
    """Whether this thread flushes subnormal floats to zero (``th.set_flush_denormal``), which torch cannot tell."""
    # A NumPy scalar product obeys the same flags as torch's kernels, at a fiftieth of a torch probe's cost
    return bool(_SUBNORMAL * _ONE == 0)


@contextlib.contextmanager
def subnormals_flushed() -> Iterator[None]:
    """Flush subnormal floats to zero on this thread inside the ``with`` block; the previous setting afterwards."""
    was_flushing = flushing_subnormals()
    if not was_flushing:
        th.set_flush_denormal(True)
    try:
        yield
    finally:
        if not was_flushing:
            th.set_flush_denormal(False)
