"""Set-up of the engine's local worker processes (a Dask preload module).

Ctrl-C in a terminal reaches the whole process group, the worker processes of a local cluster
included. The command stops the study and closes its cluster; the workers ignore the signal so
that they are shut down by it instead of each printing a traceback.
"""

from __future__ import annotations

import signal
import threading


def dask_setup(worker) -> None:  # noqa: ARG001 - the preload protocol passes the worker
    """Ignore SIGINT in this worker process (called by Dask when the worker starts)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
