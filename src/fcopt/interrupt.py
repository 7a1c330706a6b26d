"""Ctrl-C (SIGINT) that always stops, also inside CasADi's integrators and IPOPT.

CasADi checks for signals while it evaluates functions: a ``KeyboardInterrupt`` raised there
turns into a failed right-hand side (CVODES) or a user stop (IPOPT), which the code around it
would take for a numerical failure or an infeasible problem. So fcopt handles SIGINT in two
ways:

- :func:`handling` (the CLI, for a whole command) installs a handler that records the
  request and raises ``KeyboardInterrupt`` at once in ordinary Python code;
- :func:`deferred` wraps a call into compiled code (an integrator call, an IPOPT solve):
  inside it SIGINT only records the request, the call ends normally or at the next IPOPT
  iteration (the iteration callback of :mod:`fcopt.ocp` asks IPOPT to stop), and leaving
  the block raises ``KeyboardInterrupt``. A second Ctrl-C raises at once.

:func:`requested` tells a loop whether to stop; :func:`check` raises if so.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

_requested = threading.Event()
_deferred_depth = 0     # deferred sections active in the main thread


def _handler(signum, frame) -> None:
    first = not _requested.is_set()
    _requested.set()
    if _deferred_depth == 0 or not first:
        raise KeyboardInterrupt


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _restore(previous) -> None:
    # None: the previous handler was not installed from Python; fall back to Python's own
    signal.signal(signal.SIGINT, previous if previous is not None else signal.default_int_handler)


def requested() -> bool:
    """True once SIGINT has arrived (or :func:`request` was called) and was not yet handled."""
    return _requested.is_set()


def request() -> None:
    """Record an interrupt (e.g. a ``KeyboardInterrupt`` caught inside a callback)."""
    _requested.set()


def clear() -> None:
    """Forget a recorded interrupt."""
    _requested.clear()


def check() -> None:
    """Raise ``KeyboardInterrupt`` if an interrupt was recorded."""
    if _requested.is_set():
        raise KeyboardInterrupt


@contextlib.contextmanager
def handling() -> Iterator[None]:
    """Install fcopt's SIGINT handler for the duration of a command (main thread only)."""
    if not _main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, _handler)
    _requested.clear()
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Run compiled code that must not see a ``KeyboardInterrupt``; raise it afterwards.

    Outside :func:`handling` (library use) the handler is installed for the block only.
    In other threads the block only checks for a recorded interrupt when it ends.
    """
    global _deferred_depth
    main = _main_thread()
    own = main and signal.getsignal(signal.SIGINT) is not _handler
    previous = None
    if own:
        _requested.clear()
        previous = signal.signal(signal.SIGINT, _handler)
    if main:
        _deferred_depth += 1
    try:
        yield
    except BaseException as exc:
        if _requested.is_set() and not isinstance(exc, KeyboardInterrupt):
            raise KeyboardInterrupt from exc
        raise
    else:
        check()
    finally:
        if main:
            _deferred_depth -= 1
        if own:
            _restore(previous)
            _requested.clear()      # handled here: a later library call starts afresh
