"""The switch of the value checks: NaN / inf and sign checks of tensors, on at the public API, off inside it.

Every public function checks the shapes of its inputs (always: free) and their values (NaN, inf, signs). A value
check reads the tensor back (`isfinite(x).all()` and friends), which on a GPU is a host synchronisation, and a
training step makes about 140 such calls. So value checks run where a call comes from outside the library, and
are skipped in the calls the library makes itself inside `internal()` (the pipeline's forward, the training
step); a NaN produced inside still shows, in the loss (the trainer checks it once per step). Debug mode
(`set_debug(True)`, or the environment variable `DACSAC_DEBUG_CHECKS=1` at import; the test suite turns it on)
runs every value check everywhere, to find where a NaN first appears.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator

import torch

_debug = os.environ.get("DACSAC_DEBUG_CHECKS", "") == "1"
_state = threading.local()  # `depth`: how many `internal()` blocks the current thread is in


def set_debug(enabled: bool) -> bool:
    """Debug mode on or off (every value check runs, also inside `internal()`); returns the previous setting."""
    global _debug
    previous, _debug = _debug, bool(enabled)
    return previous


def check_values() -> bool:
    """Whether a value check should run now: outside `internal()`, or anywhere in debug mode."""
    return _debug or getattr(_state, "depth", 0) == 0


@contextlib.contextmanager
def internal() -> Iterator[None]:
    """Calls inside are the library's own: their value checks are skipped (unless debug mode)."""
    _state.depth = getattr(_state, "depth", 0) + 1
    try:
        yield
    finally:
        _state.depth -= 1


def check_finite(name: str, x: torch.Tensor) -> None:
    """Raise ValueError "`name` contains NaN or inf" where `x` holds one (when `check_values()`)."""
    if check_values() and not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf")


def is_finite_number(x: object) -> bool:
    """x is a real Python number (not a bool), neither NaN nor infinite: the test of a numeric option's value.

    >>> [is_finite_number(v) for v in (3, 0.5, True, float("nan"), float("inf"), "1")]
    [True, True, False, False, False, False]
    """
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x == x and abs(x) != float("inf")
