"""Shared test settings."""

import pytest
import torch

from dacsac_lite import valuecheck


@pytest.fixture(scope="session", autouse=True)
def one_thread():
    """The test networks are tiny: one CPU thread is faster than several (and much faster on a crowded machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session", autouse=True)
def debug_value_checks():
    """Every value check on, also inside the library's own calls (issue 20): a test meets a NaN where it starts."""
    previous = valuecheck.set_debug(True)
    yield
    valuecheck.set_debug(previous)
