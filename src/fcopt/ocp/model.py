"""Declarations of an optimal-control problem: variables, phases, constraints, the OCP.

Every state, control and parameter is declared once (name, unit, description, bounds,
scaling) and the declaration is reused for NLP scaling, bounds, labels and result columns.
Scaling follows dymos: the NLP carries ``(v - ref0) / (ref - ref0)``.
"""

from __future__ import annotations

import inspect
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import KW_ONLY, dataclass, field, replace
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from fcopt.errors import InputError, OptionError

if TYPE_CHECKING:  # pragma: no cover
    from fcopt.ocp.transcription import Transcription

CONTROL_FORMS = ("constant", "linear")
DURATION_MODES = ("per_interval", "scalar")


def _finite(value: float, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{what} must be finite, got {value!r}")
    return v


def _bound(value: float | None, default: float, what: str) -> float:
    if value is None:
        return default
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number or None, got {value!r}") from None
    if math.isnan(v):
        raise InputError(f"{what} must not be NaN")
    return v


def _check_name(name: str, what: str) -> None:
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"{what} name must be a non-empty string, got {name!r}")


@dataclass(frozen=True)
class Variable:
    """A scalar quantity with unit, description, bounds and scaling.

    Parameters
    ----------
    name
        Unique name (used in labels, result columns, guesses).
    unit, description
        For labels and result headers.
    lower, upper
        Bounds (``-inf``/``inf`` for none).
    ref, ref0
        Scaling: the NLP variable is ``(v - ref0) / (ref - ref0)``.
    guess
        Default initial guess; ``None`` picks a value inside the bounds.
    """

    name: str
    _: KW_ONLY
    unit: str = ""
    description: str = ""
    lower: float = -math.inf
    upper: float = math.inf
    ref: float = 1.0
    ref0: float = 0.0
    guess: float | None = None

    def __post_init__(self) -> None:
        kind = type(self).__name__
        _check_name(self.name, kind)
        lo = _bound(self.lower, -math.inf, f"{kind} {self.name!r} lower")
        hi = _bound(self.upper, math.inf, f"{kind} {self.name!r} upper")
        if lo > hi:
            raise InputError(f"{kind} {self.name!r}: lower {lo} exceeds upper {hi}")
        ref = _finite(self.ref, f"{kind} {self.name!r} ref")
        ref0 = _finite(self.ref0, f"{kind} {self.name!r} ref0")
        if ref == ref0:
            raise InputError(f"{kind} {self.name!r}: ref must differ from ref0")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        object.__setattr__(self, "ref", ref)
        object.__setattr__(self, "ref0", ref0)
        if self.guess is not None:
            object.__setattr__(self, "guess", _finite(self.guess, f"{kind} {self.name!r} guess"))

    @property
    def scale(self) -> float:
        """``ref - ref0``: one NLP unit in physical units."""
        return self.ref - self.ref0

    @property
    def label(self) -> str:
        """``name [unit]`` for plots and CSV headers."""
        return f"{self.name} [{self.unit}]" if self.unit else self.name

    def default_guess(self) -> float:
        """The declared guess, else a point inside the bounds (0 if allowed)."""
        if self.guess is not None:
            return self.guess
        return _inside(self.lower, self.upper, self.ref0)


def _inside(lo: float, hi: float, fallback: float) -> float:
    if math.isfinite(lo) and math.isfinite(hi):
        return 0.5 * (lo + hi) if not lo <= fallback <= hi else fallback
    return min(max(fallback, lo), hi)


@dataclass(frozen=True, kw_only=True)
class State(Variable):
    """A differential state; ``defect_ref`` scales its collocation defects (default: scale)."""

    defect_ref: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.defect_ref is not None:
            v = _finite(self.defect_ref, f"State {self.name!r} defect_ref")
            if v <= 0:
                raise InputError(f"State {self.name!r}: defect_ref must be > 0, got {v}")
            object.__setattr__(self, "defect_ref", v)

    @property
    def defect_scale(self) -> float:
        """Divisor of this state's defects: ``defect_ref`` or ``|ref - ref0|``."""
        return self.defect_ref if self.defect_ref is not None else abs(self.scale)


@dataclass(frozen=True, kw_only=True)
class Control(Variable):
    """A control; ``rate`` limits its slew rate, ``|du/dt| <= rate`` (units per second)."""

    rate: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rate is not None:
            v = _finite(self.rate, f"Control {self.name!r} rate")
            if v <= 0:
                raise InputError(f"Control {self.name!r}: rate must be > 0, got {v}")
            object.__setattr__(self, "rate", v)


@dataclass(frozen=True, kw_only=True)
class Parameter(Variable):
    """A static decision parameter, optimised within its bounds."""


@dataclass(frozen=True)
class RuntimeParameter:
    """A fixed parameter whose value is given at solve time (the NLP parameter vector).

    ``value`` is the default used when :meth:`Transcription.solve` is not told otherwise.
    """

    name: str
    _: KW_ONLY
    unit: str = ""
    description: str = ""
    value: float | None = None

    def __post_init__(self) -> None:
        _check_name(self.name, "RuntimeParameter")
        if self.value is not None:
            v = _finite(self.value, f"RuntimeParameter {self.name!r} value")
            object.__setattr__(self, "value", v)

    @property
    def label(self) -> str:
        """``name [unit]``."""
        return f"{self.name} [{self.unit}]" if self.unit else self.name


@dataclass(frozen=True)
class Duration:
    """Duration of a phase: fixed (``lower == upper``) or free within bounds.

    ``ref`` scales the NLP variable (default: ``guess``).
    """

    lower: float = 0.0
    upper: float = math.inf
    guess: float = 1.0
    ref: float | None = None

    def __post_init__(self) -> None:
        lo = _finite(self.lower, "Duration lower")
        hi = _bound(self.upper, math.inf, "Duration upper")
        g = _finite(self.guess, "Duration guess")
        if lo < 0:
            raise InputError(f"Duration lower must be >= 0, got {lo}")
        if lo > hi:
            raise InputError(f"Duration lower {lo} exceeds upper {hi}")
        if hi <= 0:
            raise InputError(f"Duration upper must be > 0, got {hi}")
        g = min(max(g, lo), hi)
        if g <= 0:
            g = min(1.0, hi) if lo == 0 else lo
        ref = g if self.ref is None else _finite(self.ref, "Duration ref")
        if ref <= 0:
            raise InputError(f"Duration ref must be > 0, got {ref}")
        for k, v in (("lower", lo), ("upper", hi), ("guess", g), ("ref", ref)):
            object.__setattr__(self, k, v)

    @classmethod
    def fixed(cls, value: float) -> Duration:
        """A fixed duration."""
        v = _finite(value, "Duration value")
        if v <= 0:
            raise InputError(f"Duration value must be > 0, got {v}")
        return cls(lower=v, upper=v, guess=v)

    @property
    def is_fixed(self) -> bool:
        """True when the bounds coincide."""
        return self.lower == self.upper


@dataclass(frozen=True)
class PathConstraint:
    """Path constraint ``lower <= g(x, u, p[, t]) <= upper``, scaled by ``ref``.

    ``fn`` is a ``casadi.Function`` with inputs (x, u, p) or (x, u, p, t), or a Python
    callable of the same arguments returning a CasADi expression.
    """

    name: str
    fn: Any
    lower: float | Sequence[float] = -math.inf
    upper: float | Sequence[float] = math.inf
    ref: float | Sequence[float] = 1.0
    unit: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        _check_name(self.name, "PathConstraint")
        if not callable(self.fn):
            raise InputError(f"PathConstraint {self.name!r}: fn must be callable")


@dataclass(frozen=True)
class BoundaryConstraint:
    """Event constraint ``lower <= fn(sym) <= upper`` on initial/final values and durations.

    ``fn`` receives a :class:`Symbols` view (durations, initial/final states and controls of
    any phase, parameters) and returns a CasADi expression.
    """

    name: str
    fn: Callable[[Symbols], Any]
    lower: float | Sequence[float] = 0.0
    upper: float | Sequence[float] = 0.0
    ref: float | Sequence[float] = 1.0

    def __post_init__(self) -> None:
        _check_name(self.name, "BoundaryConstraint")
        if not callable(self.fn):
            raise InputError(f"BoundaryConstraint {self.name!r}: fn must be callable")


BoundSpec = float | tuple[float | None, float | None]


def _freeze_map(m: Mapping[str, Any] | None, what: str) -> Mapping[str, Any]:
    if m is None:
        return MappingProxyType({})
    if not isinstance(m, Mapping):
        raise InputError(f"{what} must be a mapping of names, got {type(m).__name__}")
    return MappingProxyType(dict(m))


def normalise_mesh(mesh: int | Sequence[float], what: str = "mesh") -> np.ndarray:
    """Interval fractions (sum 1) from a count (uniform) or a sequence of positive lengths."""
    if isinstance(mesh, (int, np.integer)) and not isinstance(mesh, bool):
        if mesh < 1:
            raise InputError(f"{what} must have at least one interval, got {mesh}")
        return np.full(int(mesh), 1.0 / int(mesh))
    try:
        arr = np.asarray(mesh, dtype=float).ravel()
    except (TypeError, ValueError):
        raise InputError(f"{what} must be an int or a sequence of fractions") from None
    if arr.size < 1 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InputError(f"{what} fractions must be positive and finite")
    return arr / arr.sum()


@dataclass(frozen=True, eq=False)
class Phase:
    """One phase: duration, mesh, constraints, and its link to the previous phase.

    Parameters
    ----------
    name
        Unique phase name (labels).
    duration
        A :class:`Duration` or a number (fixed duration).
    mesh
        Number of uniform intervals or interval fractions (normalised to sum 1).
    dynamics
        Overrides the OCP's dynamics for this phase.
    path
        Path constraints, enforced at collocation points; with ``path_at_ends`` also at the
        interval starts and the phase's end. (A Radau interval's start is the previous
        interval's end, a collocation point: with a linear control only the phase's start is
        added, so that no row is there twice.)
    lagrange
        Integrand L(x, u, p[, t]) added to the objective, integrated with the collocation
        quadrature.
    initial, final
        Bounds on the phase's initial/final state or control values: ``{name: value}`` or
        ``{name: (lower, upper)}``.
    bounds
        Per-phase overrides of declared state/control bounds: ``{name: (lower, upper)}``.
    runtime_initial
        States (all if True) whose initial value is a runtime parameter, given at solve time.
    link_states, link_controls
        Continuity with the previous phase (all if True, none if False, or a list of names).
    """

    name: str
    duration: Duration | float
    mesh: int | Sequence[float] = 20
    _: KW_ONLY
    dynamics: Any = None
    path: Sequence[PathConstraint] = ()
    lagrange: Any = None
    initial: Mapping[str, BoundSpec] = field(default_factory=dict)
    final: Mapping[str, BoundSpec] = field(default_factory=dict)
    bounds: Mapping[str, tuple[float | None, float | None]] = field(default_factory=dict)
    runtime_initial: bool | Sequence[str] = False
    link_states: bool | Sequence[str] = True
    link_controls: bool | Sequence[str] = True
    path_at_ends: bool = False

    def __post_init__(self) -> None:
        _check_name(self.name, "Phase")
        d = self.duration
        if not isinstance(d, Duration):
            d = Duration.fixed(d)
        object.__setattr__(self, "duration", d)
        frac = normalise_mesh(self.mesh, f"Phase {self.name!r} mesh")
        frac.setflags(write=False)
        object.__setattr__(self, "mesh", frac)
        path = tuple(self.path)
        for c in path:
            if not isinstance(c, PathConstraint):
                raise InputError(f"Phase {self.name!r}: path entries must be PathConstraint")
        object.__setattr__(self, "path", path)
        for key in ("initial", "final", "bounds"):
            object.__setattr__(self, key, _freeze_map(getattr(self, key), f"Phase {key}"))
        for key in ("runtime_initial", "link_states", "link_controls"):
            v = getattr(self, key)
            if not isinstance(v, bool):
                if isinstance(v, str) or not isinstance(v, Sequence):
                    raise InputError(f"Phase {self.name!r}: {key} must be a bool or list of names")
                object.__setattr__(self, key, tuple(v))

    @property
    def n_intervals(self) -> int:
        """Number of mesh intervals."""
        return int(self.mesh.size)

    def with_mesh(self, mesh: int | Sequence[float]) -> Phase:
        """A copy on another mesh."""
        return replace(self, mesh=mesh)


def _n_args(fn: Callable) -> int:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return 3
    params = [
        p for p in sig.parameters.values()
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
    ]
    return len(params)


def casadi_name(text: str) -> str:
    """A valid CasADi Function name derived from ``text``."""
    name = re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_")
    name = re.sub(r"_+", "_", name)
    return name if name[:1].isalpha() else f"f_{name}"


def as_function(
    fn: Any, name: str, nx: int, nu: int, npar: int, n_out: int | None = None
) -> ca.Function:
    """A ``casadi.Function`` (x, u, p, t) from a Function or callable of (x, u, p[, t]).

    The returned function always has four inputs, whether or not the user's takes time.
    """
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    p = ca.SX.sym("p", npar)
    t = ca.SX.sym("t")
    if isinstance(fn, ca.Function):
        n_in = fn.n_in()
        if n_in not in (3, 4):
            raise InputError(f"{name} must take (x, u, p) or (x, u, p, t), has {n_in} inputs")
        sizes = [(nx, "x"), (nu, "u"), (npar, "p"), (1, "t")][:n_in]
        for i, (n, what) in enumerate(sizes):
            if fn.numel_in(i) != n:
                raise InputError(
                    f"{name}: input {i} ({what}) has {fn.numel_in(i)} elements, expected {n}"
                )
        if fn.n_out() < 1:
            raise InputError(f"{name} must have an output")
        args = [x, u, p, t][:n_in]
        out = fn(*args)
        out = out[0] if isinstance(out, (list, tuple)) else out
    elif callable(fn):
        try:
            out = fn(x, u, p, t) if _n_args(fn) >= 4 else fn(x, u, p)
        except Exception as exc:  # a user callable may raise anything while tracing
            raise InputError(f"{name} failed on symbolic arguments: {exc}") from exc
        out = ca.vertcat(*out) if isinstance(out, (list, tuple)) else out
    else:
        raise InputError(f"{name} must be a casadi.Function or a callable")
    try:
        out = ca.SX(out)
    except (NotImplementedError, TypeError, RuntimeError):
        raise InputError(f"{name} must return a CasADi SX expression (use SX-compatible ops)") from None
    out = ca.vec(out)
    if n_out is not None and out.numel() != n_out:
        raise InputError(f"{name} returns {out.numel()} values, expected {n_out}")
    f = ca.Function(casadi_name(name), [x, u, p, t], [out], ["x", "u", "p", "t"], ["out"])
    return f


class Symbols:
    """Symbolic view of boundary quantities for Mayer objectives and boundary constraints.

    Phases are referenced by index or name; states, controls and parameters by name.
    """

    def __init__(self, transcription: Transcription) -> None:
        self._tr = transcription

    def duration(self, phase: int | str) -> ca.MX:
        """Duration of ``phase`` (s)."""
        return self._tr.phase_symbols(phase).duration

    def start_time(self, phase: int | str) -> ca.MX:
        """Start time of ``phase`` (sum of the earlier durations)."""
        return self._tr.phase_symbols(phase).start_time

    def initial(self, phase: int | str, name: str | None = None) -> ca.MX:
        """Initial state vector of ``phase``, or one state by name."""
        return self._tr.boundary_value(phase, "initial", "state", name)

    def final(self, phase: int | str, name: str | None = None) -> ca.MX:
        """Final state vector of ``phase``, or one state by name."""
        return self._tr.boundary_value(phase, "final", "state", name)

    def initial_control(self, phase: int | str, name: str | None = None) -> ca.MX:
        """Control value at the start of ``phase``."""
        return self._tr.boundary_value(phase, "initial", "control", name)

    def final_control(self, phase: int | str, name: str | None = None) -> ca.MX:
        """Control value at the end of ``phase``."""
        return self._tr.boundary_value(phase, "final", "control", name)

    def parameter(self, name: str) -> ca.MX:
        """A static or runtime parameter by name."""
        return self._tr.parameter_symbol(name)

    @property
    def p(self) -> ca.MX:
        """The full parameter vector as passed to the dynamics."""
        return self._tr.parameter_symbols


@dataclass(frozen=True, eq=False)
class OCP:
    """A multi-phase optimal-control problem, transcribed by direct collocation.

    Parameters
    ----------
    states, controls
        Declarations shared by all phases (order = the order in x and u).
    dynamics
        ``casadi.Function`` f(x, u, p) -> xdot (or f(x, u, p, t)); a Python callable of the
        same arguments is traced with SX symbols.
    phases
        Phases in time order; phase i + 1 starts where phase i ends.
    parameters
        :class:`Parameter` (optimised) and :class:`RuntimeParameter` (fixed at solve time),
        in the order of the dynamics' ``p`` vector.
    objective
        Mayer term: callable receiving :class:`Symbols`, returning a scalar.
    boundary
        :class:`BoundaryConstraint` on initial/final values, durations and parameters.
    maximize
        Maximise the objective ``J = Mayer + sum of Lagrange terms`` instead of minimising
        it. Solutions, progress callbacks and refinement report ``J`` itself either way.
    objective_ref
        Positive scale of the objective: the NLP minimises ``J / objective_ref`` (or
        ``-J / objective_ref`` with ``maximize``).
    scheme, degree
        "radau" (default) or "legendre", collocation degree (default 3).
    control_form
        "constant" (one value per interval) or "linear" (continuous, values at mesh points).
    duration_mode
        "per_interval" (default: one duration variable per interval, linked by equalities,
        banded KKT) or "scalar" (one variable per phase).
    """

    states: Sequence[State]
    controls: Sequence[Control]
    dynamics: Any
    phases: Sequence[Phase]
    _: KW_ONLY
    parameters: Sequence[Parameter | RuntimeParameter] = ()
    objective: Callable[[Symbols], Any] | None = None
    boundary: Sequence[BoundaryConstraint] = ()
    maximize: bool = False
    objective_ref: float = 1.0
    scheme: str = "radau"
    degree: int = 3
    control_form: str = "constant"
    duration_mode: str = "per_interval"

    def __post_init__(self) -> None:
        for key, cls in (
            ("states", State), ("controls", Control), ("phases", Phase),
            ("boundary", BoundaryConstraint),
        ):
            items = tuple(getattr(self, key))
            for it in items:
                if not isinstance(it, cls):
                    raise InputError(f"OCP {key} entries must be {cls.__name__}, got {type(it).__name__}")
            object.__setattr__(self, key, items)
        params = tuple(self.parameters)
        for it in params:
            if not isinstance(it, (Parameter, RuntimeParameter)):
                raise InputError("OCP parameters must be Parameter or RuntimeParameter")
        object.__setattr__(self, "parameters", params)
        if not self.states:
            raise InputError("OCP needs at least one state")
        if not self.phases:
            raise InputError("OCP needs at least one phase")
        names = [v.name for v in (*self.states, *self.controls, *params)]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise InputError(f"OCP: duplicate variable names {sorted(dup)}")
        pnames = [p.name for p in self.phases]
        if len(set(pnames)) != len(pnames):
            raise InputError(f"OCP: duplicate phase names in {pnames}")
        if self.scheme not in ("radau", "legendre"):
            raise OptionError(f"scheme must be 'radau' or 'legendre', got {self.scheme!r}")
        if self.control_form not in CONTROL_FORMS:
            raise OptionError(f"control_form must be one of {CONTROL_FORMS}, got {self.control_form!r}")
        if self.duration_mode not in DURATION_MODES:
            raise OptionError(f"duration_mode must be one of {DURATION_MODES}, got {self.duration_mode!r}")
        ref = _finite(self.objective_ref, "objective_ref")
        if ref <= 0:
            raise InputError(f"objective_ref must be > 0 (maximize=True maximises), got {ref}")
        object.__setattr__(self, "objective_ref", ref)
        if not isinstance(self.maximize, (bool, np.bool_)):
            raise InputError(f"maximize must be True or False, got {self.maximize!r}")
        object.__setattr__(self, "maximize", bool(self.maximize))
        if self.objective is not None and not callable(self.objective):
            raise InputError("objective must be a callable receiving Symbols")
        if self.objective is None and all(p.lagrange is None for p in self.phases):
            raise InputError("OCP needs an objective (Mayer) or a Lagrange term in a phase")
        self._check_phase_names()

    def _check_phase_names(self) -> None:
        states = {s.name for s in self.states}
        controls = {c.name for c in self.controls}
        both = states | controls
        for ph in self.phases:
            for key in ("initial", "final", "bounds"):
                unknown = set(getattr(ph, key)) - both
                if unknown:
                    raise InputError(f"Phase {ph.name!r} {key}: unknown names {sorted(unknown)}")
            for key, allowed in (
                ("runtime_initial", states), ("link_states", states), ("link_controls", controls),
            ):
                v = getattr(ph, key)
                if not isinstance(v, bool):
                    unknown = set(v) - allowed
                    if unknown:
                        raise InputError(f"Phase {ph.name!r} {key}: unknown names {sorted(unknown)}")
            if ph.runtime_initial is not False:
                clash = set(self.runtime_initial_names(ph)) & set(ph.initial)
                if clash:
                    raise InputError(
                        f"Phase {ph.name!r}: {sorted(clash)} are both runtime_initial and in initial"
                    )

    def runtime_initial_names(self, ph: Phase) -> tuple[str, ...]:
        """The states of ``ph`` whose initial values are runtime parameters."""
        if ph.runtime_initial is True:
            return tuple(s.name for s in self.states)
        if ph.runtime_initial is False:
            return ()
        return tuple(ph.runtime_initial)

    @property
    def objective_scale(self) -> float:
        """The NLP objective times this is ``J``: ``objective_ref``, negated to maximise."""
        return -self.objective_ref if self.maximize else self.objective_ref

    @property
    def static_parameters(self) -> tuple[Parameter, ...]:
        """The optimised parameters, in declaration order."""
        return tuple(p for p in self.parameters if isinstance(p, Parameter))

    @property
    def runtime_parameters(self) -> tuple[RuntimeParameter, ...]:
        """The parameters given at solve time, in declaration order."""
        return tuple(p for p in self.parameters if isinstance(p, RuntimeParameter))

    @property
    def n_x(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def n_u(self) -> int:
        """Number of controls."""
        return len(self.controls)

    def phase_index(self, phase: int | str) -> int:
        """Index of a phase given by index or name."""
        if isinstance(phase, str):
            for i, ph in enumerate(self.phases):
                if ph.name == phase:
                    return i
            raise InputError(f"unknown phase {phase!r}")
        if isinstance(phase, (int, np.integer)) and not isinstance(phase, bool):
            if 0 <= phase < len(self.phases):
                return int(phase)
        raise InputError(f"phase must be a name or an index < {len(self.phases)}, got {phase!r}")

    def with_meshes(self, meshes: Sequence[int | Sequence[float]]) -> OCP:
        """A copy with new meshes, one per phase."""
        if len(meshes) != len(self.phases):
            raise InputError(f"meshes: expected {len(self.phases)} entries, got {len(meshes)}")
        return replace(self, phases=tuple(p.with_mesh(m) for p, m in zip(self.phases, meshes, strict=True)))

    def build(self, **options: Any) -> Transcription:
        """Transcribe and create the NLP solver; see :class:`fcopt.ocp.Transcription` for options."""
        from fcopt.ocp.transcription import Transcription

        return Transcription(self, **options)
