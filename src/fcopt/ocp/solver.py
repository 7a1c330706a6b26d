"""IPOPT through CasADi: option checks, live iteration callback, solver statistics."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import signal
import subprocess
import tempfile
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import casadi as ca
import numpy as np

from fcopt import interrupt
from fcopt.errors import OptionError, SolverError

#: Linear solvers that work in this CasADi build (tested: tests/test_ocp_solver.py).
LINEAR_SOLVERS = ("mumps", "spral")
_REFUSED = {
    "pardiso": "linear_solver 'pardiso' crashes the process in this CasADi build; use 'mumps'",
    **{
        k: f"linear_solver {k!r} needs the HSL library, which is not installed; use 'mumps'"
        for k in ("ma27", "ma57", "ma77", "ma86", "ma97")
    },
}

#: IPOPT defaults of this layer. With MUMPS' default scaling (permuting_scaling 7, scaling 77)
#: MUMPS reports the wrong inertia on collocation KKT systems (the 20-state chain of
#: tests/test_ocp_perf.py: ~18 refactorisations per iteration, 10-20x slower); with
#: permuting_scaling 0 each iteration factorises once. SPRAL's default matching-based
#: scaling is ~20x slower per iteration on the same chain than Ruiz scaling; SPRAL stays
#: 2-5x slower than MUMPS there. MUMPS' work space: IPOPT's default adds 1000 % to MUMPS' own
#: estimate (mumps_mem_percent 1000) and the allocation shows in every factorisation; with
#: 100 the Flow Comparator's continued envelope solves take the same iterates (the same
#: iterations, optima equal to the printed digits) in 8-12 % less CPU time
#: (benchmarks/bench_envelope.py), and IPOPT still enlarges the space if MUMPS asks for more.
DEFAULT_IPOPT_OPTIONS: Mapping[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "mumps_permuting_scaling": 0,
    "mumps_mem_percent": 100,
    "spral_scaling": "ruiz",
}

SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
INFEASIBLE_STATUSES = ("Infeasible_Problem_Detected",)


def check_linear_solver(name: str) -> str:
    """Return ``name`` if IPOPT may use it here, else raise :class:`OptionError`."""
    if not isinstance(name, str):
        raise OptionError(f"linear_solver must be a string, got {name!r}")
    key = name.strip().lower()
    if key in _REFUSED:
        raise OptionError(_REFUSED[key])
    if key not in LINEAR_SOLVERS:
        raise OptionError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {name!r}")
    return key


def ipopt_options(linear_solver: str, user: Mapping[str, Any] | None) -> dict[str, Any]:
    """Merged IPOPT options (keys without the ``ipopt.`` prefix) after validation."""
    solver = check_linear_solver(linear_solver)
    other = "spral_" if solver == "mumps" else "mumps_"
    opts = {k: v for k, v in DEFAULT_IPOPT_OPTIONS.items() if not k.startswith(other)}
    if user is not None:
        if not isinstance(user, Mapping):
            raise OptionError("ipopt_options must be a mapping")
        for k, v in user.items():
            if not isinstance(k, str):
                raise OptionError(f"ipopt_options keys must be strings, got {k!r}")
            key = k.removeprefix("ipopt.")
            if key == "linear_solver":
                raise OptionError("pass the linear solver as linear_solver=, not in ipopt_options")
            opts[key] = v
    opts["linear_solver"] = solver
    return opts


@dataclass(frozen=True)
class IterationInfo:
    """One IPOPT iteration, as passed to a progress callback.

    ``objective`` is the objective in the problem's own units and sign (as
    :attr:`Solution.objective <fcopt.ocp.solution.Solution.objective>`); ``inf_pr``,
    ``inf_du`` and ``mu`` are IPOPT's primal and dual infeasibility and barrier parameter
    on the scaled NLP. ``x`` and ``g`` are the iterate's NLP variables and constraint values
    (copies; :meth:`Transcription.iterate_solution <fcopt.ocp.transcription.Transcription.iterate_solution>`
    makes a solution of them), for a caller that keeps an iterate of its own choosing.
    """

    iteration: int
    objective: float
    inf_pr: float
    inf_du: float
    mu: float
    x: Any = field(default=None, repr=False, compare=False)
    g: Any = field(default=None, repr=False, compare=False)


#: A progress hook: receives an :class:`IterationInfo` per IPOPT iteration; returning
#: True stops IPOPT (status ``User_Requested_Stop``).
IterationHook = Callable[[IterationInfo], Any]


class IterationCallback(ca.Callback):
    """CasADi iteration callback that forwards IPOPT's live iteration record to a hook.

    The NLP outputs CasADi hands over carry no mu or dual infeasibility, but the solver's
    ``stats()`` holds the iteration record while it runs, so the hook reads it there.
    CasADi stops IPOPT when the callback returns a nonzero value: the hook's True, or any
    exception it raises (kept in ``error`` for the caller to re-raise after the solve).
    A SIGINT that arrives while IPOPT runs raises KeyboardInterrupt at the next callback,
    so it takes the same path instead of being swallowed by CasADi.
    """

    def __init__(self, nx: int, ng: int, npar: int) -> None:
        ca.Callback.__init__(self)
        self._sizes = {"x": nx, "f": 1, "g": ng, "lam_x": nx, "lam_g": ng, "lam_p": npar}
        self.hook: IterationHook | None = None
        self.solver: ca.Function | None = None
        self.error: BaseException | None = None
        self.objective_scale = 1.0
        self.construct("ocp_iteration", {})

    def arm(self, hook: IterationHook | None, objective_scale: float) -> None:
        """Forward the next solve's iterations to ``hook``; the NLP objective times
        ``objective_scale`` is the problem's objective."""
        self.hook = hook
        self.error = None
        self.objective_scale = float(objective_scale)

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        n = self._sizes[ca.nlpsol_out(i)]
        return ca.Sparsity.dense(n, 1) if n != 1 else ca.Sparsity.dense(1, 1)

    def eval(self, arg: list) -> list:
        if interrupt.requested():   # Ctrl-C recorded (also by InterruptGuard while we ran): stop IPOPT here
            return [1]
        try:
            if self.hook is None or self.solver is None:
                return [0]
            rec = self.solver.stats().get("iterations", {})
            mu = rec.get("mu", [])
            k = len(mu) - 1
            info = IterationInfo(
                iteration=max(k, 0),
                objective=self.objective_scale * (float(rec["obj"][k]) if k >= 0 else float(arg[1])),
                inf_pr=float(rec["inf_pr"][k]) if k >= 0 else float("nan"),
                inf_du=float(rec["inf_du"][k]) if k >= 0 else float("nan"),
                mu=float(mu[k]) if k >= 0 else float("nan"),
                x=np.array(arg[0], dtype=float).ravel(), g=np.array(arg[2], dtype=float).ravel(),
            )
            stop = self.hook(info)
        except BaseException as exc:  # noqa: BLE001 - KeyboardInterrupt too: re-raised after the solve
            self.error = exc
            return [1]
        return [1 if stop is True or interrupt.requested() else 0]


class InterruptGuard:
    """Keeps Ctrl-C a KeyboardInterrupt while IPOPT runs.

    CasADi checks for signals while it evaluates the NLP functions; a KeyboardInterrupt
    raised there is caught in its C++ layer and IPOPT ends with ``NonIpopt_Exception_Thrown``,
    a failed solve like any other. Inside the guard, SIGINT goes to the previous handler as
    before (so IPOPT still stops at once), and the guard notes when that handler raised
    KeyboardInterrupt, so that the caller can raise it again after the solve
    (``interrupted``). With ``record_only`` (a solve with the live iteration callback) the
    KeyboardInterrupt is never let loose inside IPOPT: it is recorded
    (:func:`fcopt.interrupt.request`) and the callback answers the next iteration with "stop";
    an exception raised anywhere in CasADi's callback path would make it print a warning on
    stderr. Outside the main thread signals cannot be handled; the guard does nothing there.
    """

    def __init__(self, record_only: bool = False) -> None:
        self.interrupted = False
        self.record_only = record_only
        self._previous: Any = None
        self._installed = False
        self._recorded = False

    def __enter__(self) -> InterruptGuard:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.getsignal(signal.SIGINT)
            signal.signal(signal.SIGINT, self._handle)
            self._installed = True
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        try:
            if callable(self._previous):
                self._previous(signum, frame)
            elif self._previous != signal.SIG_IGN:  # SIG_DFL or not set from Python: interrupt
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            self.interrupted = True
            if self.record_only:
                self._recorded = True
                interrupt.request()
                return
            raise

    def __exit__(self, *exc: object) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, self._previous if self._previous is not None else signal.SIG_DFL)
        if self._recorded:
            interrupt.clear()       # handled by the solve's KeyboardInterrupt: a later solve starts afresh


@dataclass(frozen=True)
class SolverStats:
    """Outcome of one NLP solve.

    ``time_per_iteration`` is ``solve_time / max(iterations, 1)``; ``function_time`` is
    CasADi's wall time in NLP function and derivative evaluations (the rest is IPOPT and
    the linear solver).
    """

    status: str
    success: bool
    iterations: int
    objective: float
    build_time: float
    solve_time: float
    function_time: float
    n_variables: int
    n_constraints: int
    linear_solver: str

    @property
    def time_per_iteration(self) -> float:
        """Wall time per IPOPT iteration (s)."""
        return self.solve_time / max(self.iterations, 1)

    @property
    def infeasible(self) -> bool:
        """True when IPOPT reported the problem locally infeasible."""
        return self.status in INFEASIBLE_STATUSES


def stats_from(
    raw: Mapping[str, Any], *, objective: float, build_time: float, solve_time: float,
    n_variables: int, n_constraints: int, linear_solver: str,
) -> SolverStats:
    """:class:`SolverStats` from ``solver.stats()``."""
    status = str(raw.get("return_status", "unknown"))
    ftime = sum(
        float(v) for k, v in raw.items()
        if k.startswith("t_wall_nlp_") and isinstance(v, (int, float))
    )
    return SolverStats(
        status=status,
        success=bool(raw.get("success", False)) and status in SUCCESS_STATUSES,
        iterations=int(raw.get("iter_count", 0)),
        objective=objective,
        build_time=build_time,
        solve_time=solve_time,
        function_time=ftime,
        n_variables=n_variables,
        n_constraints=n_constraints,
        linear_solver=linear_solver,
    )


def casadi_message(exc: BaseException) -> str:
    """The informative line of a CasADi error, without its source-file prefix."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    pick = next((ln for ln in lines if "Unknown option" in ln or "No such" in ln), None)
    if pick is None:
        pick = lines[-1] if lines else repr(exc)
    return re.sub(r"^\S*\.(cpp|hpp):\d+:\s*", "", pick)


def default_jit_cache() -> Path:
    """Directory for compiled NLPs: ``$FCOPT_JIT_CACHE`` or ``~/.cache/fcopt/ocp``."""
    env = os.environ.get("FCOPT_JIT_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "fcopt" / "ocp"


def compile_nlp(
    key: str, make_solver: Callable[[], ca.Function], cache_dir: Path, flags: tuple[str, ...]
) -> Path:
    """Shared library of the NLP functions, compiled with gcc and cached by ``key``.

    ``key`` identifies the NLP (its serialised graph); the C code of the derivatives comes
    from ``make_solver()`` only on a cache miss, since generating it costs about as much as
    a build while serialising the graph is cheap.
    """
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise OptionError("jit=True needs gcc (or cc) on PATH")
    digest = hashlib.sha256(
        "\n".join([ca.__version__, cc, " ".join(flags), key]).encode()
    ).hexdigest()[:24]
    cache_dir.mkdir(parents=True, exist_ok=True)
    lib = cache_dir / f"ocp_nlp_{digest}.so"
    if lib.exists():
        return lib
    with tempfile.TemporaryDirectory() as tmp:
        solver = make_solver()
        cwd = os.getcwd()
        os.chdir(tmp)  # generate_dependencies writes into the working directory
        try:
            solver.generate_dependencies("ocp_nlp.c")
        finally:
            os.chdir(cwd)
        src = Path(tmp) / "ocp_nlp.c"
        part = cache_dir / f".{lib.name}.{os.getpid()}.tmp"
        cmd = [cc, *flags, "-fPIC", "-shared", str(src), "-o", str(part), "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            part.unlink(missing_ok=True)
            raise SolverError(f"compiling the NLP failed: {res.stderr.strip()[:300]}")
        part.replace(lib)  # atomic, so parallel builds never load a half-written library
    return lib
