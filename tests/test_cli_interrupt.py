"""Ctrl-C stops a run within seconds at any moment, writes nothing and exits with 130.

A real SIGINT is sent to an ``fcopt optimize`` subprocess when it prints a given progress
line (stderr is a pipe, so every stage is a plain line): during the baseline simulation
(CVODES), during IPOPT (the first iteration line is printed from IPOPT's callback), and
during the verification simulations.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
P116 = str(ROOT / "problems" / "prototype-116.toml")

#: Ctrl-C must end the run "within a second or two"; it takes ~0.2 s on an idle machine. The
#: bound allows for the test machine being shared by several jobs.
STOP_WITHIN_S = 10.0


@pytest.mark.parametrize("moment", ["fcopt optimize: simulating the baseline", "fcopt optimize: ipopt iteration 0",
                                    "fcopt optimize: verifying by simulation"])
def test_sigint_stops_optimize(tmp_path, moment):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "fcopt", "optimize", P116, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ.copy())
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if line.startswith(moment):
            sent = time.perf_counter()
            proc.send_signal(signal.SIGINT)
            break
    else:
        proc.wait(timeout=60)
        pytest.fail(f"never saw {moment!r}: {''.join(seen)}")
    stdout, rest = proc.communicate(timeout=120)
    took = time.perf_counter() - sent
    err = [ln for ln in (''.join(seen) + rest).splitlines() if ln.strip() and not ln.startswith("fcopt ")]
    assert proc.returncode == 130, (proc.returncode, err)
    assert err == ["interrupted"]                 # no error line, no traceback, no CasADi warning
    assert stdout == ""                           # no result line
    assert took < STOP_WITHIN_S, took
    assert sorted(p.name for p in tmp_path.iterdir()) == []      # no folder, no staging folder


def test_deferred_raises_after_the_block(monkeypatch):
    """Inside a deferred block SIGINT is only recorded; leaving the block raises."""
    from fcopt import interrupt

    # the handler the block must restore: Python's default, or SIG_IGN where the test process
    # was started in the background by a non-interactive shell
    before = signal.getsignal(signal.SIGINT)
    reached = []
    with pytest.raises(KeyboardInterrupt):
        with interrupt.deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)            # the handler runs here and must not raise
            reached.append(interrupt.requested())
    assert reached == [True]
    assert not interrupt.requested()        # handled: a later call starts afresh
    assert signal.getsignal(signal.SIGINT) is before
    with interrupt.deferred():
        pass                                # nothing recorded: no exception
