"""The measuring-time problem by direct collocation (on the generic :mod:`fcopt.ocp` layer).

Three phases (more where the valve reopens), one per state of the check valve's hysteresis, so the optimiser uses the same
switched plant model as the simulator (no smoothed valve):

1. ``release``: valve open (target 1), from the steady initial state; ``dp >= close_dp`` on
   the way, and the phase ends where dp reaches ``close_dp`` (the valve's closing event).
2. ``accelerate``: valve closed; ``dp <= open_dp`` (it stays closed).
   Where every simulated start-up reopens the valve (the piston lags the gas after the first
   closing: at a rest dp just above ``close_dp`` the valve closes as soon as the piston starts),
   ``reopenings`` pairs of phases come before it: ``closed j`` (valve closed, ending where dp
   reaches ``open_dp``) and ``reopened j`` (valve open, ending where dp falls to ``close_dp``),
   the same hysteresis the simulator follows.
3. ``measure``: the valid measuring window (:mod:`fcopt.simulate.metrics`), whose duration is
   maximised: ``|dp| <= dp_max - margin``, ``s <= s_max``, the check valve shut (its plate's
   open fraction low enough that even at dp_max it passes less than the window allows), the meter
   flow within its tolerance of its mean over the phase (the mean is an NLP variable tied to
   the meter volume integrated over the phase), the leaked volume within its share of the swept
   volume, and, if given, the start trigger passed.

In every phase the motor stays inside the range its law was fitted over: the voltage within
``[motor] law_min_voltage_v .. law_max_voltage_v`` (and the inverter's range and slew limit) and
the slip within ``law_min_slip .. law_max_slip``; the thrust limit is part of the law.

The objective is the measuring time (``objective = "time"``, the default) or the calibration's
standard uncertainty u(f) (``"uncertainty"``): the budget of ``fcopt calibrate`` on the window's
edge values and a few integrals carried as extra states
(:mod:`fcopt.design.uncertainty_objective`), solved warm from the time optimum, with every
window condition kept.

All durations are free (carried per interval, so the KKT system stays banded). Rig
coefficients and the initial state are NLP parameters: one built solver serves every parameter
set with the same structure.

The optimisation runs on a coarse grid (2 cells per cylinder volume, 2 pipe cells) and every
optimum is verified by simulation on the problem's grid (:mod:`fcopt.design.verification`):
that is what decides. The margins of :class:`CollocationSettings` keep the fine-grid result
inside the limits that the coarse grid was solved for.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from fcopt import ocp
from fcopt.design.baselines import usable_voltage_range
from fcopt.errors import OptionError
from fcopt.plant import OUTPUT_NAMES, PlantConfig, build_plant
from fcopt.plant.model import DP_SCALE_PA
from fcopt.problem import Problem
from fcopt.simulate import VoltageProfile

#: IPOPT settings that work on this problem: a monotone barrier from a good guess, a small
#: initial mu and bound push so that the feasible guess is not pushed away. tol 1e-6: the
#: measuring time is then within 2e-4 of its tol-1e-8 value (in about 70 instead of 180
#: iterations), far inside what verification on the problem's grid resolves. MUMPS with the AMD
#: ordering (pivot order 0) factorises this KKT system in half the time of its automatic choice
#: (8.5 s instead of 17 s for the default problem's first solve, about 100 iterations either way).
IPOPT_OPTIONS = {"mu_strategy": "monotone", "mu_init": 1e-3, "bound_push": 1e-4, "bound_frac": 1e-4,
                 "tol": 1e-6, "max_iter": 400, "mumps_pivot_order": 0}

#: IPOPT settings of the u(f) problem: those of the time problem with fewer iterations. Its
#: objective is flat near the optimum (the last hundreds of iterations change u(f) by < 1e-3
#: of itself) and the Δp sign changes it rewards are sharp, so IPOPT often stops short of its
#: tolerance; a feasible iterate below the start's u(f) is kept (see ``ACCEPT_VIOLATION``) and
#: verification decides.
UNCERTAINTY_IPOPT_OPTIONS = {**IPOPT_OPTIONS, "max_iter": 300}
#: Largest scaled constraint violation of an unconverged u(f) iterate that is kept.
ACCEPT_VIOLATION = 1e-6

#: Mesh intervals of each closed and reopened phase of a start-up on which the check valve
#: reopens: such a phase lasts a few hundredths of a second (the valve plate's time constant),
#: 6 intervals resolve it as finely as the release phase's 16 resolve the ramp.
REOPENING_INTERVALS = 6

#: Objectives of the collocation problem.
OBJECTIVES = ("time", "uncertainty")


@dataclass(frozen=True)
class CollocationSettings:
    """Settings of the collocation problem, each with the reason for its default.

    Attributes
    ----------
    cells_per_volume, cells_pipe : grid of the optimisation model. 2 + 2 cells: the NLP stays
        small (about 20 states) and the measuring time of a profile agrees with the problem's
        8 cells to about 1e-3 (docs/verification.md); verification on the problem's grid decides.
    margin_pa : the band is solved for dp_max - margin: the fine grid and the between-node
        values differ from the coarse nodes by a few Pa.
    validity_share : share of the valid-window limits (meter tolerance, leak budget, valve
        flow) the coarse problem may use; the rest is margin for the fine-grid verification.
    dp_weight_s : the objective is -T + dp_weight_s x the integral of (dp/dp_max)^2 over the
        window: among profiles of nearly the same measuring time it takes the one with dp
        nearest 0 (the leak correction and its uncertainty shrink with |dp|), giving up at most
        about dp_weight_s x T x (rms dp / dp_max)^2 of measuring time for it.
    valve_margin_pa : after the valve closes, dp stays this far below its opening pressure: a
        start-up that rides on the cracking pressure reopens the valve between the nodes
        (seen at 50 bar), and a valve's cracking pressure is not known to a few Pa anyway.
    intervals_release, intervals_accelerate : mesh intervals of the start-up phases (steps of
        ~0.03 s: the motor ramp and the valve's closing).
    measure_interval_s, intervals_measure_min : the measuring phase gets intervals of about
        this length over the longest window the stroke allows (the usable stroke over the gas
        velocity), at least ``intervals_measure_min``: a change of the dp level shifts gas between
        the pipe and volume 1 and swings the meter flow for ~0.3 s, which coarser intervals miss
        between their nodes.
    measure_start_fraction, measure_start_intervals : short intervals at the start of the
        measuring phase, where the piston settles on its gas springs (between-node dp errors
        concentrate there).
    degree, scheme : collocation polynomial (Radau IIA of degree 3).
    linear_solver : IPOPT's linear solver (MUMPS; SPRAL is the alternative).
    jit : compile the NLP with gcc and cache it (``--jit``).
    max_refinements : re-solves on a refined mesh while verification fails.
    objective : "time" (maximise the measuring time) or "uncertainty" (minimise u(f) of the
        calibration, :mod:`fcopt.design.uncertainty_objective`; the dp weight is not used).
    """

    cells_per_volume: int = 2
    cells_pipe: int = 2
    margin_pa: float = 4.0
    validity_share: float = 0.8
    valve_margin_pa: float = 20.0
    dp_weight_s: float = 0.01
    intervals_release: int = 16
    intervals_accelerate: int = 8
    measure_interval_s: float = 0.1
    intervals_measure_min: int = 50
    measure_start_fraction: float = 0.15
    measure_start_intervals: int = 20
    degree: int = 3
    scheme: str = "radau"
    linear_solver: str = "mumps"
    jit: bool = False
    max_refinements: int = 2
    objective: str = "time"

    @classmethod
    def from_options(cls, options: dict | None) -> "CollocationSettings":
        """Settings from a mapping of option names (the CLI's), validated."""
        options = dict(options or {})
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(options) - names
        if unknown:
            raise OptionError(f"collocation: unknown option(s) {', '.join(sorted(unknown))}; known: "
                              f"{', '.join(sorted(names))}")
        settings = cls(**options)
        if not float(settings.margin_pa) >= 0:
            raise OptionError(f"margin_pa: expected a value >= 0, got {settings.margin_pa!r}")
        if settings.objective not in OBJECTIVES:
            raise OptionError(f"--objective {settings.objective!r}: expected one of {', '.join(OBJECTIVES)}")
        if not 0 < float(settings.validity_share) <= 1:
            raise OptionError(f"validity_share: expected a value in (0, 1], got {settings.validity_share!r}")
        return replace(settings, linear_solver=ocp.check_linear_solver(settings.linear_solver))

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class CollocationResult:
    """The collocation optimum before verification on the problem grid.

    Attributes
    ----------
    profile_time : optimal voltage by time (knots at the mesh points).
    predicted_measuring_time_s : the optimiser's measuring time (duration of ``measure``).
    durations_s : durations of the phases (release, [closed j, reopened j, ...,] accelerate,
        measure).
    max_abs_dp_between_nodes_pa : largest |dp| of the collocation polynomials in the
        measuring phase, sampled between the nodes.
    stats : JSON-safe solver statistics and settings.
    """

    profile_time: VoltageProfile
    predicted_measuring_time_s: float
    durations_s: tuple[float, ...]
    max_abs_dp_between_nodes_pa: float
    stats: dict


def quadrature_states(phase, integrand: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """Node values of states ``z' = g`` on a phase's collocation polynomials, from ``initial``.

    ``integrand`` holds g at the phase's nodes, shape (n_nodes, n). On every interval the
    collocation equations ``diff @ Z = h g(points)`` are solved for Z at the collocation points
    (``diff``'s rows sum to zero, so only the differences to the interval's start enter): the
    values satisfy the transcription's defects to rounding.
    """
    c = phase.collocation
    d = c.degree
    step = d if c.end_is_node else d + 1      # Gauss-Legendre carries the interval's end as a node
    g = np.asarray(integrand, dtype=float)
    z = np.empty_like(g)
    z[0] = initial
    inv = np.linalg.inv(c.diff[:, 1:d + 1])
    h = np.diff(phase.mesh_time)
    for k in range(phase.n_intervals):
        i0 = k * step
        z[i0 + 1:i0 + d + 1] = z[i0] + h[k] * (inv @ g[i0 + 1:i0 + d + 1])
        if not c.end_is_node:
            z[i0 + d + 1] = c.end @ z[i0:i0 + d + 1]
    return z


class _PlantSymbols:
    """The plant's dynamics and outputs as CasADi Functions of the augmented state.

    The state vector of the collocation problem is the plant's, followed by two integrals used
    by the valid window: the meter volume (over the nominal volume flow, in s) and the leaked
    volume (over the nominal volume flow, in s); with a ``budget``
    (:class:`~fcopt.design.uncertainty_objective.UncertaintyBudget`), its integrals follow.
    """

    INTEGRALS = ("meter_volume", "leak_volume")

    def __init__(self, plant, n_p: int, extra_p: int = 0, budget=None):
        self.plant = plant
        nx = plant.nx
        self.budget_integrals = tuple(budget.integral_names) if budget is not None else ()
        self.nx = nx + len(self.INTEGRALS) + len(self.budget_integrals)
        self.x = ca.SX.sym("x", self.nx)
        self.u = ca.SX.sym("u")
        self.p = ca.SX.sym("p", n_p + extra_p)
        xp, pp = self.x[:nx], self.p[:n_p]
        self._row = {name: i for i, name in enumerate(OUTPUT_NAMES)}
        self.y = {}
        self.f = {}
        for target, key in ((1.0, "open"), (0.0, "closed")):
            y = plant.outputs(xp, self.u, pp, target)
            q_rel = y[self._row["meter_flow_m3_per_h"]] / (3600.0 * self.volume_flow_nominal(pp))
            leak_rel = y[self._row["leak_m3_per_s"]] / self.volume_flow_nominal(pp)
            xdot = ca.vertcat(plant.f(xp, self.u, pp, target), q_rel, leak_rel)
            if budget is not None:
                xdot = ca.vertcat(xdot, budget.integrands(y[self._row[budget.reading_output]]))
            self.f[key] = ca.Function(f"plant_valve_{key}", [self.x, self.u, self.p], [xdot])
            self.y[key] = y

    @staticmethod
    def volume_flow_nominal(p):
        """The nozzle's volume flow in m3/s (a parameter of the plant)."""
        from fcopt.plant import PARAMETER_KEYS

        return p[PARAMETER_KEYS.index("flow.flow_m3_per_h")] / 3600.0

    def output(self, name: str, valve: str = "closed"):
        """A plant output as an expression of (x, u, p)."""
        return self.y[valve][self._row[name]]

    def function(self, name: str, expr) -> ca.Function:
        """A Function (x, u, p) -> expr."""
        return ca.Function(name.replace(" ", "_").replace(":", ""), [self.x, self.u, self.p], [expr])

    @property
    def i_meter(self) -> int:
        return self.plant.nx

    @property
    def i_leak(self) -> int:
        return self.plant.nx + 1

    @property
    def i_budget(self) -> range:
        return range(self.plant.nx + 2, self.nx)


class MeasuringTimeOCP:
    """The transcribed measuring-time problem for one plant structure.

    Parameters
    ----------
    problem : the problem (its grid is replaced by the optimisation grid).
    settings : the collocation settings.
    meshes : interval fractions per phase (default from the settings).
    relaxed_duration_s : build the relaxed problem instead (see :func:`relaxed_guess`): a
        measuring phase of this fixed length whose band half-width is minimised.
    plant : a built plant of the optimisation grid's structure to reuse.
    ipopt_options : IPOPT options over :data:`IPOPT_OPTIONS` (e.g. a tighter ``tol``).
    build : transcribe the problem and create its solver (``nlp``); False keeps only the
        declarations (``ocp``, ``sym``, the plant), for a caller that assembles its own NLP
        from them (the multi-scenario problem).
    """

    #: Rig coefficients of the plant's parameter vector that this class also reads as constants
    #: (the nominal flow sets the valve-shut bound and, in the default mesh, the interval count):
    #: a change of one of them changes more than the NLP parameters.
    PROBLEM_CONSTANT_KEYS: tuple[str, ...] = ("flow.flow_m3_per_h",)
    #: Rig coefficients that this class also uses for variable bounds, and nothing else: the
    #: (kind, name) of the variables they bound (the stroke and dead length the piston
    #: position's, the valve's area and zeta the valve-shut bound on its plate). Where those
    #: bounds are inactive at an optimum, the key moves it through the parameter vector alone.
    #: ``tests/test_studies_optimum.py`` checks both lists: every other parameter key enters the
    #: NLP through its parameter vector only (on a given mesh: the default mesh's interval count
    #: also reads the diameter).
    BOUND_KEYS: dict[str, tuple[str, str]] = {"cylinder.stroke_m": ("state", "s"),
                                              "cylinder.dead_length_m": ("state", "s"),
                                              "check_valve.area_m2": ("state", "valve"),
                                              "check_valve.zeta": ("state", "valve")}

    def __init__(self, problem: Problem, settings: CollocationSettings, meshes: list | None = None,
                 relaxed_duration_s: float | None = None, plant=None, ipopt_options: dict | None = None,
                 reopenings: int = 0, build: bool = True):
        self.problem = self.built_problem = problem
        self.settings = settings
        self.relaxed = relaxed_duration_s is not None
        self.reopenings = int(reopenings)
        if self.reopenings < 0 or (self.reopenings and self.relaxed):
            raise OptionError(f"reopenings {reopenings!r}: expected an integer >= 0 (0 for the relaxed problem)")
        self.plant = plant = self._plant(problem, settings, plant)
        self.p = plant.parameters(problem)
        names = plant.parameter_names
        self._i_close = names.index("check_valve.close_dp_pa")
        self._i_open = names.index("check_valve.open_dp_pa")
        n_p = self.p.size
        lim, motor = problem.limits, problem.motor
        # one extra NLP parameter after the rig's: the band half-width (relaxed problem) or the
        # meter's mean flow over the window
        self.budget = None
        if settings.objective == "uncertainty" and not self.relaxed:
            from fcopt.design.uncertainty_objective import UncertaintyBudget

            self.budget = UncertaintyBudget(problem)
        sym = _PlantSymbols(plant, n_p, extra_p=1 if self.relaxed or lim.meter_flow_tolerance < 1.0 else 0,
                            budget=self.budget)
        self.sym = sym
        self._n_p = n_p
        if self.budget is not None:
            from fcopt.design.uncertainty_objective import EDGE_OUTPUTS

            self._edge_fun = sym.function("window_edges", ca.vertcat(*[sym.output(n) for n in EDGE_OUTPUTS]))
            self._reading_fun = sym.function("budget_reading", sym.output(self.budget.reading_output))
        self.dp_solve_pa = lim.dp_max_pa - settings.margin_pa
        if self.dp_solve_pa <= 0:
            raise OptionError(f"margin_pa {settings.margin_pa:g}: must be below [limits] dp_max_pa {lim.dp_max_pa:g}")

        # ---- declarations: states (the plant's and two integrals) and the voltage -----------
        states = []
        for st in plant.states:
            lo, hi = -np.inf, np.inf
            if st.name == "s":
                lo, hi = -0.5 * problem.cylinder.dead_length_m, problem.cylinder.stroke_m
            elif st.name == "v":
                lo, hi = -1.0, 3.0
            states.append(ocp.State(st.name, unit=st.unit, description=st.description, lower=lo, upper=hi))
        states.append(ocp.State("meter_volume", unit="s", description="meter volume over the nominal flow"))
        states.append(ocp.State("leak_volume", unit="s", description="leaked volume over the nominal flow"))
        for name in sym.budget_integrals:
            states.append(ocp.State(name, description="integral over time for the uncertainty budget"))
        u_lo, u_hi = usable_voltage_range(problem)
        controls = [ocp.Control("u", unit="V", description="inverter control voltage", lower=u_lo, upper=u_hi,
                                ref0=u_lo, ref=u_hi, rate=problem.inverter.slew_rate_v_per_s)]

        # ---- path constraints -------------------------------------------------------------------
        x, p = sym.x, sym.p
        dp = plant.dp(x[:plant.nx], p[:n_p])
        slip = sym.output("motor_slip")
        motor_range = ocp.PathConstraint("motor slip within the law's range", sym.function("slip", slip),
                                         lower=motor.law_min_slip, upper=max(motor.law_max_slip, 1.0 + 1e-9))
        valve_open = ocp.PathConstraint("valve open: dp >= close_dp",
                                        sym.function("valve_open_dp", (dp - p[self._i_close]) / DP_SCALE_PA),
                                        lower=0.0, unit="100 Pa")
        valve_closed = ocp.PathConstraint("valve closed: dp <= open_dp - valve margin",
                                          sym.function("valve_closed_dp", (dp - p[self._i_open]) / DP_SCALE_PA),
                                          upper=-settings.valve_margin_pa / DP_SCALE_PA, unit="100 Pa")
        # a closed phase that ends where the valve reopens: dp up to open_dp itself (the event)
        valve_shut = ocp.PathConstraint("valve closed: dp <= open_dp",
                                        sym.function("valve_shut_dp", (dp - p[self._i_open]) / DP_SCALE_PA),
                                        upper=0.0, unit="100 Pa")
        measure_path = [valve_closed, motor_range] + self._window_path(problem, settings, sym, dp, n_p)

        # ---- phases -------------------------------------------------------------------------------
        self.meshes = meshes if meshes is not None else self.default_meshes(problem, settings, self.reopenings)
        if len(self.meshes) != 3 + 2 * self.reopenings:
            raise OptionError(f"meshes: expected {3 + 2 * self.reopenings} phases, got {len(self.meshes)}")
        plant_states = [st.name for st in plant.states]
        phases = [
            ocp.Phase("release", ocp.Duration(0.02, 5.0, 0.6), self.meshes[0], dynamics=sym.f["open"],
                      runtime_initial=plant_states, initial={"meter_volume": 0.0, "leak_volume": 0.0,
                                                             **{n: 0.0 for n in sym.budget_integrals}},
                      path=[valve_open, motor_range])]
        # a start-up on which the valve reopens (the piston lags the gas after the first closing):
        # closed until dp reaches open_dp, open until it falls to close_dp, per reopening
        for j in range(1, self.reopenings + 1):
            phases += [ocp.Phase(f"closed {j}", ocp.Duration(1e-3, 5.0, 0.05), self.meshes[2 * j - 1],
                                 dynamics=sym.f["closed"], path=[valve_shut, motor_range]),
                       ocp.Phase(f"reopened {j}", ocp.Duration(1e-3, 5.0, 0.05), self.meshes[2 * j],
                                 dynamics=sym.f["open"], path=[valve_open, motor_range])]
        phases += [
            ocp.Phase("accelerate", ocp.Duration(1e-3, 5.0, 0.1), self.meshes[-2], dynamics=sym.f["closed"],
                      path=[valve_closed, motor_range]),
            ocp.Phase("measure", ocp.Duration.fixed(relaxed_duration_s) if self.relaxed else
                      ocp.Duration(0.05, 60.0, 3.0), self.meshes[-1], dynamics=sym.f["closed"], path_at_ends=True,
                      path=measure_path, bounds=self._valve_shut_bound(problem, settings),
                      lagrange=None if self.relaxed or self.budget is not None or settings.dp_weight_s <= 0 else
                      sym.function("dp_weight", settings.dp_weight_s * (dp / lim.dp_max_pa) ** 2)),
        ]

        # ---- parameters, boundary conditions, objective -------------------------------------------
        params = [ocp.RuntimeParameter(k, value=float(v)) for k, v in zip(names, self.p, strict=True)]
        if self.relaxed:
            params.append(ocp.Parameter("band_pa", unit="Pa", lower=0.0, upper=1e5, ref=100.0, guess=200.0))
        if lim.meter_flow_tolerance < 1.0 and not self.relaxed:
            params.append(ocp.Parameter("meter_mean", unit="-", lower=0.5, upper=1.5, guess=1.0,
                                        description="mean meter flow over the window, over the nominal flow"))
        boundary = [ocp.BoundaryConstraint("valve closes at close_dp", self._valve_event("release", self._i_close, n_p))]
        for j in range(1, self.reopenings + 1):
            boundary += [ocp.BoundaryConstraint(f"valve reopens at open_dp ({j})",
                                                self._valve_event(f"closed {j}", self._i_open, n_p)),
                         ocp.BoundaryConstraint(f"valve closes at close_dp ({j + 1})",
                                                self._valve_event(f"reopened {j}", self._i_close, n_p))]
        if not self.relaxed:
            boundary += self._window_boundary(problem, settings, plant, n_p)
        if self.relaxed:
            objective = lambda s: s.parameter("band_pa") / lim.dp_max_pa  # noqa: E731
        elif self.budget is not None:
            objective = self._uncertainty_objective
        else:
            objective = lambda s: -s.duration("measure")  # noqa: E731
        self.ocp = ocp.OCP(states, controls, sym.f["closed"], phases, parameters=params, objective=objective,
                           boundary=boundary, control_form="linear", degree=settings.degree, scheme=settings.scheme)

        # ---- build ----------------------------------------------------------------------------------
        t0 = time.perf_counter()
        # structured exact derivatives (per-interval SX blocks, a fraction of a second) unless the
        # compiled, cached NLP is asked for (--jit)
        base_options = IPOPT_OPTIONS if self.budget is None else UNCERTAINTY_IPOPT_OPTIONS
        self.ipopt_options = {**base_options, **(ipopt_options or {})}
        self.nlp = self.ocp.build(linear_solver=settings.linear_solver, ipopt_options=self.ipopt_options,
                                  jit=settings.jit, derivatives="mx" if settings.jit else "structured") if build else None
        self.build_time_s = time.perf_counter() - t0
        self._dp_fun = ca.Function("dp", [x, p], [dp])

    # -- construction helpers ---------------------------------------------------------------------
    @staticmethod
    def _plant(problem: Problem, settings: CollocationSettings, plant):
        cfg = replace(PlantConfig.from_problem(problem), cells_per_volume=settings.cells_per_volume,
                      cells_pipe=settings.cells_pipe)
        # a plant of the same structure (e.g. the coarse simulations') is reused, not rebuilt
        if plant is not None and (plant.config.cells_per_volume, plant.config.cells_pipe) == (
                cfg.cells_per_volume, cfg.cells_pipe):
            return plant
        return build_plant(problem, cfg)

    @staticmethod
    def default_meshes(problem: Problem, settings: CollocationSettings, reopenings: int = 0) -> list:
        """Interval fractions of the phases (see :class:`CollocationSettings`): release, the
        ``reopenings`` pairs of closed and reopened phases, accelerate, measure."""
        area = np.pi / 4.0 * problem.cylinder.diameter_m ** 2
        longest_s = (problem.cylinder.end_of_measurement_m - problem.cylinder.start_position_m) / (
            problem.flow.flow_m3_per_h / 3600.0 / area)
        frac = settings.measure_start_fraction
        n_start = settings.measure_start_intervals
        n_rest = max(settings.intervals_measure_min - n_start,
                     int(np.ceil((1.0 - frac) * longest_s / settings.measure_interval_s)))
        return [settings.intervals_release, *[REOPENING_INTERVALS] * (2 * int(reopenings)),
                settings.intervals_accelerate,
                np.r_[np.full(n_start, frac / n_start), np.full(n_rest, (1 - frac) / n_rest)]]

    def _window_path(self, problem, settings, sym: _PlantSymbols, dp, n_p) -> list:
        """The valid window's sample-wise conditions in the measuring phase."""
        lim = problem.limits
        x, p = sym.x, sym.p
        s_max = problem.cylinder.end_of_measurement_m
        s = x[self.plant.index["s"]]
        if self.relaxed:
            # the band half-width b is the last parameter; the valve must stay closed too:
            # above open_dp it would reopen (the phase's model)
            band = p[n_p]
            g = ca.vertcat((dp - band) / lim.dp_max_pa, (dp + band) / lim.dp_max_pa, s)
            return [ocp.PathConstraint("band (relaxed)", sym.function("band", g), lower=[-np.inf, 0.0, -np.inf],
                                       upper=[0.0, np.inf, s_max])]
        share = settings.validity_share
        path = [ocp.PathConstraint("band", sym.function("band", ca.vertcat(dp / lim.dp_max_pa, s)),
                                   lower=[-self.dp_solve_pa / lim.dp_max_pa, -np.inf],
                                   upper=[self.dp_solve_pa / lim.dp_max_pa, s_max])]

        if lim.meter_flow_tolerance < 1.0:
            # |Q / Q_n - q_mean| <= share x tolerance x q_mean, with q_mean the NLP variable
            # "meter_mean" (the last parameter), tied to the phase's meter volume by a boundary row
            q_rel = sym.output("meter_flow_m3_per_h") / (3600.0 * _PlantSymbols.volume_flow_nominal(p[:n_p]))
            q_mean = p[n_p]
            g = (q_rel - q_mean) / (lim.meter_flow_tolerance * q_mean)
            path.append(ocp.PathConstraint("meter flow steady", sym.function("meter_steady", g), lower=-share,
                                           upper=share, unit="of meter_flow_tolerance"))
        return path

    def _valve_shut_bound(self, problem, settings) -> dict:
        """The check valve shut, as a bound on its open fraction in the measuring phase.

        Its flow f A sqrt(2 rho max(dp, 0) / zeta) stays below ``max_valve_flow_fraction`` of the
        nominal mass flow whenever |dp| <= dp_max if the open fraction f does at dp_max: a
        sufficient condition, linear in a state. Since the closing plate's f decays
        monotonically, holding it at the nodes holds it between them too (the flow itself, with
        dp rising after the valve closes, can peak between nodes).
        """
        lim, valve = problem.limits, problem.check_valve
        if lim.max_valve_flow_fraction >= 1.0 or self.relaxed:
            return {}
        rho = self.plant.nominal_mass_flow_kg_per_s / (problem.flow.flow_m3_per_h / 3600.0)
        open_flow = valve.area_m2 * np.sqrt(2.0 * rho * lim.dp_max_pa / valve.zeta)
        f_max = settings.validity_share * lim.max_valve_flow_fraction * self.plant.nominal_mass_flow_kg_per_s / open_flow
        return {"valve": (None, min(f_max, 1.0))}

    def _valve_event(self, phase: str, i_threshold: int, n_p):
        """The valve's switching event at the end of ``phase``: dp there equals the threshold
        parameter (close_dp or open_dp)."""
        plant = self.plant

        def valve_event(s):
            xf = s.final(phase)
            return (plant.dp(xf[:plant.nx], s.p[:n_p]) - s.p[i_threshold]) / DP_SCALE_PA

        return valve_event

    def _window_boundary(self, problem, settings, plant, n_p) -> list:
        """The valid window's whole-window conditions on the measuring phase."""
        lim = problem.limits
        i_s, i_q, i_l = plant.index["s"], self.sym.i_meter, self.sym.i_leak
        rows = []
        if lim.meter_flow_tolerance < 1.0:
            rows.append(ocp.BoundaryConstraint(
                "meter mean over the window",
                lambda s: (s.final("measure")[i_q] - s.initial("measure")[i_q]) / s.duration("measure")
                - s.parameter("meter_mean")))
        if lim.max_leak_fraction < 1.0:
            from fcopt.plant import PARAMETER_KEYS

            i_d = PARAMETER_KEYS.index("cylinder.diameter_m")
            budget = settings.validity_share * lim.max_leak_fraction

            def leak_margin(s):
                # leaked volume against the budget's share of the swept volume, both over the
                # nominal volume flow (s): |V_leak| <= budget x A x (s_end - s_start); the area
                # from the parameter vector, so that the diameter stays an NLP parameter
                area = np.pi / 4.0 * s.p[i_d] ** 2
                v_n = _PlantSymbols.volume_flow_nominal(s.p[:n_p])
                leaked = s.final("measure")[i_l] - s.initial("measure")[i_l]
                swept = area * (s.final("measure")[i_s] - s.initial("measure")[i_s]) / v_n
                return ca.vertcat(leaked - budget * swept, -leaked - budget * swept)

            rows.append(ocp.BoundaryConstraint("leak budget", leak_margin, lower=[-np.inf, -np.inf],
                                               upper=[0.0, 0.0]))
        if lim.start_position_m > 0:
            rows.append(ocp.BoundaryConstraint("start trigger passed", lambda s: s.initial("measure")[i_s],
                                               lower=lim.start_position_m, upper=np.inf))
        return rows

    # -- the uncertainty objective -------------------------------------------------------------------
    def _figures(self, x0, u0, xf, uf, p, t0, duration):
        """:class:`~fcopt.design.uncertainty_objective.WindowFigures` of the measuring phase."""
        from fcopt.design.uncertainty_objective import EDGE_OUTPUTS, WindowFigures

        e0, ef = self._edge_fun(x0, u0, p), self._edge_fun(xf, uf, p)
        edges = {}
        for k, (a, b) in enumerate(EDGE_OUTPUTS.values()):
            edges[a], edges[b] = e0[k], ef[k]
        sym = self.sym
        v_n = _PlantSymbols.volume_flow_nominal(p[:self._n_p])
        integrals = {n: xf[i] - x0[i] for n, i in zip(sym.budget_integrals, sym.i_budget, strict=True)}
        return WindowFigures(t_start_s=t0, t_end_s=t0 + duration, edges=edges,
                             meter_volume_m3=(xf[sym.i_meter] - x0[sym.i_meter]) * v_n, integrals=integrals)

    def _uncertainty_objective(self, s):
        from fcopt.design.uncertainty_objective import U_REF

        fig = self._figures(s.initial("measure"), s.initial_control("measure"), s.final("measure"),
                            s.final_control("measure"), s.p, s.start_time("measure"), s.duration("measure"))
        return self.budget.variance(fig)[1] / U_REF ** 2

    def solution_figures(self, sol):
        """The window figures of a solution (numbers); needs the budget's integral states."""
        ph = sol.phase("measure")
        pp = np.r_[self.p, np.zeros(self.sym.p.numel() - self.p.size)]
        x0, xf = ph.state(ph.t0), ph.state(ph.t_end)
        u0, uf = ph.control(ph.t0), ph.control(ph.t_end)
        fig = self._figures(ca.DM(x0), ca.DM(u0), ca.DM(xf), ca.DM(uf), ca.DM(pp), ph.t0, ph.duration)
        num = lambda v: float(ca.evalf(v)) if isinstance(v, (ca.DM, ca.SX, ca.MX)) else float(v)  # noqa: E731
        return replace(fig, t_start_s=num(fig.t_start_s), t_end_s=num(fig.t_end_s),
                       edges={k: num(v) for k, v in fig.edges.items()}, meter_volume_m3=num(fig.meter_volume_m3),
                       integrals={k: num(v) for k, v in fig.integrals.items()})

    def with_budget_states(self, sol):
        """A solution of the time problem extended by this problem's budget integrals (a warm start).

        The integrands are evaluated at the solution's nodes and integrated by the collocation's
        own quadrature (``diff @ Z = h g`` on every interval, solved for the integrals), so the
        extended start satisfies the integral states' defects exactly: it is as feasible as the
        time optimum it came from (a trapezoidal sum would leave defects of a few 1e-2 where the
        leak law's slope peaks at dp = 0: an infeasible start).
        """
        names = self.sym.budget_integrals
        pp = np.r_[self.p, np.zeros(self.sym.p.numel() - self.p.size)]
        n_old = sol.phases[0].states.shape[1]
        total = np.zeros(len(names))
        phases = []
        for ph in sol.phases:
            t = ph.node_time
            X = np.hstack([ph.states, np.zeros((t.size, self.sym.nx - n_old))])
            U = ph.control(t).reshape(t.size, -1)
            reading = np.asarray(self._reading_fun.map(t.size)(X.T, U.T, pp)).ravel()
            X[:, n_old:] = quadrature_states(ph, self.budget.integrand_values(reading).T, total)
            total = X[-1, n_old:]
            phases.append(replace(ph, states=X, state_names=tuple(ph.state_names) + tuple(names)))
        return replace(sol, phases=tuple(phases))

    # -- solving and reading a solution ------------------------------------------------------------
    def solve(self, x0: np.ndarray, guess, callback=None):
        """Solve for the initial plant state ``x0`` (scaled) from ``guess``."""
        return self.nlp.solve(x0=x0, guess=guess, callback=callback, params=self._runtime_params())

    def _runtime_params(self):
        # the rig's parameters as last set (the build's unless retarget() changed them)
        return dict(zip(self.plant.parameter_names, map(float, self.p), strict=True))

    def retarget(self, problem: Problem) -> None:
        """Serve another flow with the built solver: the problem's rig parameters become the
        runtime parameters of the next solves.

        Only the flow may differ from the built problem (the inlet state and the rig enter the
        build as references too). The valve-shut bound, the one limit computed from the flow,
        is reset for it; the state scaling and the mesh stay those of the build.
        """
        built = self.built_problem

        def rest(prob):
            d = {k: v for k, v in prob.to_dict().items() if k != "meta"}
            d["flow"] = {k: v for k, v in d["flow"].items() if k != "flow_m3_per_h"}
            return d

        if rest(problem) != rest(built):
            raise OptionError(f"retarget: {problem.name} differs from the built problem in more than the flow "
                              "(a new structure or reference state needs a new build)")
        bound = self._valve_shut_bound(built, self.settings)
        self.p = self.plant.parameters(problem)
        self.problem = problem
        if bound:
            # share x fraction x nominal mass flow over the open valve's flow: at the same inlet
            # state it scales with the volume flow
            ratio = problem.flow.flow_m3_per_h / built.flow.flow_m3_per_h
            self.nlp.set_state_bounds("measure", "valve", -np.inf, min(bound["valve"][1] * ratio, 1.0))

    def profile(self, sol) -> VoltageProfile:
        """The optimal control as a profile by time (mesh-point knots, end held)."""
        t = np.concatenate([ph.control_time for ph in sol.phases])
        u = np.concatenate([ph.controls[:, 0] for ph in sol.phases])
        order = np.argsort(t, kind="stable")
        t, u = t[order], u[order]
        keep = np.r_[True, np.diff(t) > 1e-12]
        t, u = t[keep], u[keep]
        end = max(self.problem.simulation.duration_s, float(t[-1]) + 1e-3)
        return VoltageProfile(by="time", knots=tuple(np.r_[t, end]), voltages_v=tuple(np.r_[u, u[-1]]))

    def dp_between_nodes(self, sol, samples_per_interval: int = 10) -> float:
        """Largest |dp| of the collocation polynomials inside the measuring phase."""
        ph = sol.phase("measure")
        t = ph.sample_times(samples_per_interval)
        xs = ph.state(t)
        pp = np.r_[self.p, np.zeros(self.sym.p.numel() - self.p.size)]
        dp = np.array(self._dp_fun.map(t.size)(xs.T, pp)).ravel()
        return float(np.max(np.abs(dp)))


def check_options(options: dict) -> CollocationSettings:
    """Validate collocation options (names, values, linear solver) before any work."""
    return CollocationSettings.from_options(options)
