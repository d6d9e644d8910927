"""Stopping on SIGINT and SIGTERM: one mechanism for every command and every stage.

The command line installs `handle_signals()` once. A signal then records itself here
(`requested()`) and, outside a `deferred()` section, raises `Interrupted` in the main
thread at once: a blocking socket read (an LLM request), a sleep or a Python loop stops
within milliseconds. Inside a `deferred()` section (a CasADi or OMPL solve, which call back
into Python and must not see an exception there; an event being written to a recording)
the signal is only recorded, and `Interrupted` is raised when the section ends. Long
native work polls `requested()` to end early (OMPL's termination condition); worker
threads, which never receive signals, poll it too (`stop_event()`).

`Interrupted` is a KeyboardInterrupt, so everything that handles Ctrl-C handles SIGTERM
the same way; its exit code is 128 + the signal (130 for SIGINT, 143 for SIGTERM).
A CasADi solve interrupted by a KeyboardInterrupt raises RuntimeError: `reraise(exc)`
turns such an error back into `Interrupted` when a signal came, so no handler of solver
failures swallows a stop.

A second signal while the first is being handled is ignored (the recording is being
closed); a third ends the process at once.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

SIGNALS = (signal.SIGINT, signal.SIGTERM)
FORCE_AFTER = 3  # signals: the third one exits without cleaning up


class Interrupted(KeyboardInterrupt):
    """A stop asked for by a signal; `signum` says which."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


class StopEvent(threading.Event):
    """Set when a stop is requested; `signal` says which signal asked (None before)."""

    @property
    def signal(self) -> int | None:
        return _state.signum


class _State:
    def __init__(self) -> None:
        self.signum: int | None = None
        self.count = 0
        self.raised = False
        self.depth = 0  # deferred() sections open in the main thread (and the startup hold)
        self.holding = False
        self.event = StopEvent()


_state = _State()


def requested() -> int | None:
    """The signal that asked this process to stop, or None."""
    return _state.signum


def stop_event() -> StopEvent:
    """A threading.Event set when a stop is requested (for threads, waits and loops)."""
    return _state.event


def request(signum: int = signal.SIGINT) -> None:
    """Ask for a stop as a signal would (without raising)."""
    if _state.signum is None:
        _state.signum = signum
    _state.count += 1
    _state.event.set()


def reset() -> None:
    """Forget a stop (tests, and long-lived hosts that handled one)."""
    _state.signum, _state.count, _state.raised = None, 0, False
    _state.depth, _state.holding = 0, False
    _state.event.clear()


def exit_code(default: int = 130) -> int:
    """128 + the signal that asked for the stop (default when none did)."""
    return 128 + _state.signum if _state.signum is not None else default


def _interrupted(signum: int) -> Interrupted:
    """The exception to raise; the main thread raises it once (its cleanup then runs
    without a second one), worker threads at every checkpoint."""
    if threading.current_thread() is threading.main_thread():
        _state.raised = True
    return Interrupted(signum)


def check() -> None:
    """Raise Interrupted when a stop was requested (a checkpoint of a loop that runs where
    signals cannot raise: a worker thread, a deferred section). In the main thread only
    once: after that it is cleaning up."""
    if _state.signum is None:
        return
    if threading.current_thread() is threading.main_thread() and _state.raised:
        return
    raise _interrupted(_state.signum)


def reraise(exc: BaseException) -> None:
    """Raise Interrupted if `exc` (a solver's RuntimeError, say) happened because of a
    stop: a signal came, or the library wrapped a KeyboardInterrupt."""
    if _state.signum is not None or "KeyboardInterrupt" in str(exc):
        raise _interrupted(_state.signum or signal.SIGINT) from exc


@contextmanager
def native() -> Iterator[None]:
    """Around a call into a native solver (CasADi, OMPL): signals wait until it returns,
    and an error it raises because of one is an Interrupted, not a solver failure."""
    with deferred():
        try:
            yield
        except RuntimeError as exc:
            reraise(exc)
            raise


@contextmanager
def _held() -> Iterator[bool]:
    """The main thread's signals wait while inside (sections nest); yields whether this
    is the main thread (signals are delivered there only)."""
    main = threading.current_thread() is threading.main_thread()
    if main:
        _state.depth += 1
    try:
        yield main
    finally:
        if main:
            _state.depth -= 1


@contextmanager
def deferred() -> Iterator[None]:
    """A section a signal must not interrupt: a signal is recorded, and raised as
    Interrupted when the outermost section ends."""
    with _held() as main:
        yield
    if main and _state.depth == 0:
        check()


@contextmanager
def polled() -> Iterator[None]:
    """A section whose loops watch `stop_event()` and shut down themselves (the
    long-running distributed processes): a signal only sets the event, and nothing is
    raised when the section ends."""
    with _held() as main:
        try:
            yield
        finally:
            if main:
                _state.raised = _state.raised or _state.signum is not None


def hold() -> None:
    """Start of a command: signals wait until `release()` (a command that records releases
    once its recording is open, so an early signal still leaves a closed recording)."""
    if threading.current_thread() is threading.main_thread() and not _state.holding:
        _state.holding = True
        _state.depth += 1


def release() -> None:
    """End the hold of `hold()`; a signal that came meanwhile is raised now."""
    if threading.current_thread() is not threading.main_thread() or not _state.holding:
        return
    _state.holding = False
    _state.depth -= 1
    if _state.depth == 0:
        check()


def _handler(signum: int, frame: FrameType | None) -> None:
    request(signum)
    if _state.count >= FORCE_AFTER:
        sys.stderr.write(f"eflux: {signal.Signals(signum).name} again: exiting without "
                         f"cleaning up\n")
        sys.stderr.flush()
        os._exit(128 + signum)
    if _state.count > 1:
        sys.stderr.write("eflux: stopping (closing the recording); signal once more to "
                         "exit at once\n")
        sys.stderr.flush()
        return
    if _state.depth == 0 and not _state.raised:
        raise _interrupted(signum)


def handle_signals() -> None:
    """Install the handlers for SIGINT and SIGTERM (main thread only; a no-op elsewhere)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for s in SIGNALS:
        signal.signal(s, _handler)


def exit_at_once() -> None:
    """From now on SIGINT and SIGTERM end the process at once with 128 + the signal (the
    command has finished: nothing is left to close)."""
    def leave(signum: int, frame: FrameType | None) -> None:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(128 + signum)

    if threading.current_thread() is threading.main_thread():
        for s in SIGNALS:
            signal.signal(s, leave)


@contextmanager
def signals_handled() -> Iterator[None]:
    """handle_signals() for the duration of a block, restoring the previous handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    handle_signals()
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
