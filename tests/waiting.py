"""Waiting in tests: poll a condition until it holds or a deadline passes, never a fixed
sleep before an assertion (the machine may be busy: a deadline is generous, a poll is
quick)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def wait_until(condition: Callable[[], T], timeout: float, *, what: str = "the condition",
               interval: float = 0.05) -> T:
    """The first truthy value of `condition()`, polled every `interval` seconds; an
    AssertionError naming `what` when `timeout` seconds pass without one."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"waited {timeout:g} s for {what}")
        time.sleep(interval)
