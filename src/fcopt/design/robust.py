"""Robust profiles: one voltage profile that keeps its window on K rigs at once.

The rigs (scenarios) are the nominal rig and rigs moved along the uncertain coefficients that
cost the nominal optimum most (:func:`choose_scenarios`). The multi-scenario problem
(:class:`MultiScenarioOCP`) stacks one copy of the plant per scenario, each with its own rig
coefficients, its own plant build and its own steady initial state, and drives them all with
the same voltage u(t): the control is the profile by time since release. By time, because the
events that shape the start-up are timed (the inverter's current ramp, the check valve's
closing) and because the measuring window the problem maximises is one window in time that
every scenario keeps: ``|dp| <= dp_max - margin`` and all other conditions of the valid window
(:mod:`fcopt.design.collocation`) hold for every scenario over the same interval. The profile
by piston position, the inverter's input, is derived from the nominal rig's simulation and
verified like the profile by time (the Monte Carlo check replays both).

Each scenario's check valve closes when its own dp reaches its own ``close_dp``: the release
phase of the nominal problem becomes one phase per closing, in the order the valves close in
the starting guess (from simulation); after the j-th phase the first j valves are closed.
A phase may shrink to zero length; the order itself is kept. Valves that close within
:data:`CLOSING_TIE_S` of each other in the guess close together. Where the start-ups
reopen the valves (natural gas at 20 bar), scenario k's n_k times, each valve's 2 n_k + 1 events
(closing, reopening, ..., closing) are phase ends, all scenarios' events in the order they happen
in the guess, each scenario with its own count; the valve of each scenario follows its own
hysteresis between them, as in the nominal problem's ``closed j`` / ``reopened j`` phases. For
K = 1 this is exactly the nominal problem (release, [closed j, reopened j, ...,] accelerate,
measure).

The physics is the plant's (each scenario's :class:`~fcopt.design.collocation.MeasuringTimeOCP`
supplies its dynamics and constraint Functions); nothing is restated here.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, replace
from typing import Any, Callable, Sequence

import casadi as ca
import numpy as np

from fcopt import ocp
from fcopt.design.baselines import best_constant_voltage
from fcopt.design.collocation import (ACCEPT_VIOLATION, IPOPT_OPTIONS, REOPENING_INTERVALS, CollocationSettings, MeasuringTimeOCP,
                                      check_options)
from fcopt.design.session import augmented_guess, candidate_guesses, start_up_reopenings, valve_switch_times
from fcopt.design.runs import RigSimulations
from fcopt.design.verification import VerificationReport, verify_profile
from fcopt.errors import InfeasibleError, OptionError, SolverError
from fcopt.plant import steady_initial_state
from fcopt.plant.model import DP_SCALE_PA
from fcopt.problem import Problem
from fcopt.simulate import SimulationResult, VoltageProfile

Progress = Callable[[str, dict], None]

#: Valves that close within this time of each other in the starting guess close together: the
#: first one's closing ends the phase. Rigs that differ only in a coefficient the release does
#: not feel (the thrust limit, the leakage's offset) close at the same instant, and one closing
#: row per rig would repeat the same row (a rank-deficient constraint Jacobian, on which IPOPT
#: crawled for hundreds of iterations). 2 ms is 4 % of the valve plate's time constant (50 ms
#: on the prototype): the plate barely notices.
CLOSING_TIE_S = 2e-3
#: On the way to a shared closing, the other valves of the group may see dp this far below
#: their close_dp (dp falls at ~500 Pa/s there: 2 ms are ~1 Pa).
TIE_BAND_PA = 5.0

#: IPOPT settings of the multi-scenario problem: the nominal problem's, and stop at an
#: "acceptable" point once 5 iterations in a row change the objective by < 1e-5 (relative)
#: with the constraints met to 1e-6 and the scaled NLP error < 1e-4: with K rigs IPOPT spends
#: its last ~100 iterations trading 1e-4 of the window between the scenarios, far inside the
#: 1 % that the verification by simulation resolves.
ROBUST_IPOPT_OPTIONS = IPOPT_OPTIONS | {"acceptable_tol": 1e-4, "acceptable_iter": 5,
                                       "acceptable_constr_viol_tol": 1e-6, "acceptable_obj_change_tol": 1e-5}


from fcopt.design.scenarios import (Scenario, ScenarioSet, choose_scenarios, clipped_values,  # noqa: F401
                                     coarse_simulations, scaled_scenarios, scaled_set)

# ---- the multi-scenario problem ---------------------------------------------------------------------

class _ScenarioView:
    """A scenario's view of the stacked problem's boundary symbols: its slice of the stacked
    state, its own parameters under their scenario names, the common durations."""

    def __init__(self, s, k: int, nxa: int, names: Sequence[str]):
        self._s, self._k, self._nxa, self._names = s, k, nxa, tuple(names)

    def _slice(self, v):
        return v[self._k * self._nxa:(self._k + 1) * self._nxa]

    def initial(self, phase, name=None):
        if name is not None:
            raise NotImplementedError("scenario view: by index only")
        return self._slice(self._s.initial(phase))

    def final(self, phase, name=None):
        if name is not None:
            raise NotImplementedError("scenario view: by index only")
        return self._slice(self._s.final(phase))

    def duration(self, phase):
        return self._s.duration(phase)

    def parameter(self, name):
        return self._s.parameter(f"{name}#{self._k}")

    @property
    def p(self):
        return ca.vertcat(*[self._s.parameter(n) for n in self._names])


def _suffix(name: str, k: int) -> str:
    return f"{name}#{k}"


class MultiScenarioOCP:
    """The measuring-time problem for K scenarios driven by one voltage profile.

    Parameters
    ----------
    problems : the scenarios' problems (nominal first).
    settings : collocation settings (shared).
    order : the valve events before the window in the order they happen: groups of scenarios
        whose valves switch together (indices into ``problems``; a bare index is a group of
        one). Index k appears 2 n_k + 1 times, n_k the reopenings of scenario k's start-up:
        its first appearance is its valve's closing, then reopening and closing alternate.
    meshes : interval fractions per phase (one per group of ``order``, accelerate, measure).
    labels : names of the scenarios for constraint labels.
    plants : built plants of the optimisation grid's structure, one per scenario, to reuse.
    ipopt_options : IPOPT settings (default :data:`ROBUST_IPOPT_OPTIONS`).
    map_parallelization : ``Function.map`` mode of the interval functions ("serial" or
        "thread": the intervals' evaluations, K plant copies each, run on threads).
    """

    def __init__(self, problems: Sequence[Problem], settings: CollocationSettings, order: Sequence[int],
                 meshes: list | None = None, labels: Sequence[str] | None = None, plants: Sequence | None = None,
                 ipopt_options: dict | None = None, map_parallelization: str = "serial"):
        t0 = time.perf_counter()
        self.problems = list(problems)
        K = self.K = len(self.problems)
        groups = [tuple(int(k) for k in g) if isinstance(g, (tuple, list)) else (int(g),) for g in order]
        counts = [sum(g.count(k) for g in groups) for k in range(K)]
        if (not all(groups) or any(len(set(g)) != len(g) for g in groups) or sum(counts) != sum(len(g) for g in groups)
                or any(c % 2 != 1 for c in counts)):
            raise OptionError(f"valve event order {order!r}: expected groups of distinct indices 0..{K - 1}, every "
                              "index an odd number of times (its closings and reopenings)")
        self.order = tuple(groups)
        #: per scenario, how often its valve reopens before the window
        self.reopenings = tuple((c - 1) // 2 for c in counts)
        self.settings = settings
        self.labels = list(labels or [f"scenario {k}" for k in range(K)])
        plants = list(plants) if plants is not None else [None] * K
        self.members = [MeasuringTimeOCP(pk, settings, plant=plants[k], build=False, reopenings=self.reopenings[k])
                        for k, pk in enumerate(self.problems)]
        m0 = self.members[0]
        nxa = self.nxa = m0.sym.nx
        if any(m.sym.nx != nxa for m in self.members):
            raise OptionError("scenarios: every scenario needs the same plant structure")
        self.dp_solve_pa = m0.dp_solve_pa
        # parameters: every scenario's rig coefficients (runtime) and its meter mean (static)
        params, self.param_names = [], []
        for k, m in enumerate(self.members):
            names = []
            for prm in m.ocp.parameters:
                params.append(replace(prm, name=_suffix(prm.name, k)))
                names.append(_suffix(prm.name, k))
            self.param_names.append(names)
        offsets = np.cumsum([0] + [len(n) for n in self.param_names])
        n_total = int(offsets[-1])
        X = ca.SX.sym("X", K * nxa)
        u = ca.SX.sym("u")
        P = ca.SX.sym("P", n_total)
        xs = [X[k * nxa:(k + 1) * nxa] for k in range(K)]
        ps = [P[int(offsets[k]):int(offsets[k + 1])] for k in range(K)]

        def stacked(name, fns):
            return ca.Function(name, [X, u, P], [ca.vertcat(*[fn(xs[k], u, ps[k]) for k, fn in fns])])

        def dynamics(closed: set):
            return stacked("scenario_dynamics", [(k, m.sym.f["closed" if k in closed else "open"])
                                                  for k, m in enumerate(self.members)])

        def wrap(pc, k):
            fn = ca.Function(ocp.model.casadi_name(f"{pc.name}_{k}"), [X, u, P], [pc.fn(xs[k], u, ps[k])])
            return replace(pc, name=f"{pc.name} [{self.labels[k]}]", fn=fn)

        def member_paths(k: int, phase: str):
            return list(next(ph for ph in self.members[k].ocp.phases if ph.name == phase).path)

        # ---- states, controls --------------------------------------------------------------------
        states = [replace(st, name=_suffix(st.name, k)) for k in range(K) for st in m0.ocp.states]
        controls = list(m0.ocp.controls)
        plant_states = [st.name for st in m0.plant.states]
        n_rel = len(groups)
        self.meshes = meshes if meshes is not None else self.default_meshes(self.problems[0], settings, n_rel,
                                                                            max(self.reopenings))
        # seen[j][k]: how many of scenario k's valve events (closing, reopening, closing, ...)
        # come before phase j; its valve is open in phase j while that count is even
        seen = [[sum(g.count(k) for g in groups[:j]) for k in range(K)] for j in range(n_rel + 1)]

        def follows(k, j):
            # the group that ends scenario k's current phase has another scenario first: k
            # switches with it (CLOSING_TIE_S), within TIE_BAND_PA of its own threshold
            nxt = next(i for i in range(j, n_rel) if k in groups[i])
            return groups[nxt][0] != k

        def valve_path(k, j):
            e = seen[j][k]
            if e == counts[k]:                                      # closed for good
                return wrap(member_paths(k, "accelerate")[0], k)
            if e % 2 == 0:                                          # open until it closes
                pc = wrap(member_paths(k, "release")[0], k)
                return replace(pc, lower=-TIE_BAND_PA / DP_SCALE_PA) if follows(k, j) else pc
            pc = wrap(member_paths(k, "closed 1")[0], k)           # closed until it reopens
            return replace(pc, upper=TIE_BAND_PA / DP_SCALE_PA) if follows(k, j) else pc

        # ---- phases: one per valve event (or group of events) before the window ------------------
        phases = []
        for j in range(n_rel):
            closed = {k for k in range(K) if seen[j][k] % 2 == 1}
            path = []
            for k in range(K):
                path += [valve_path(k, j), wrap(member_paths(k, "release")[1], k)]   # [valve, motor range]
            name = "release" if j == 0 else f"release {j}"
            first = j == 0
            if first:
                duration = ocp.Duration(0.02, 5.0, 0.6)
            elif set(groups[j - 1]) & set(groups[j]):
                # between two events of one valve: that valve's closed or reopened phase of the
                # nominal problem
                duration = ocp.Duration(1e-3, 5.0, 0.05)
            else:
                duration = ocp.Duration(0.0, 5.0, 0.01, ref=0.1)
            phases.append(ocp.Phase(
                name, duration, self.meshes[j], dynamics=dynamics(closed), path=path,
                runtime_initial=[_suffix(n, k) for k in range(K) for n in plant_states] if first else False,
                initial={_suffix(n, k): 0.0 for k in range(K) for n in ("meter_volume", "leak_volume")}
                if first else {}))
        everyone = set(range(K))
        acc_path = [wrap(pc, k) for k in range(K) for pc in member_paths(k, "accelerate")]
        phases.append(ocp.Phase("accelerate", ocp.Duration(1e-3, 5.0, 0.1), self.meshes[n_rel],
                                dynamics=dynamics(everyone), path=acc_path))
        mea_path, bounds, lagr = [], {}, []
        for k, m in enumerate(self.members):
            mph = next(ph for ph in m.ocp.phases if ph.name == "measure")
            mea_path += [wrap(pc, k) for pc in mph.path]
            for name, b in mph.bounds.items():
                bounds[_suffix(name, k)] = b
            if mph.lagrange is not None:
                lagr.append((k, mph.lagrange))
        # the dp weight per scenario, averaged: the trade of measuring time against dp is the
        # nominal problem's for any K
        lagrange = (ca.Function("dp_weight_mean", [X, u, P],
                                [sum(fn(xs[k], u, ps[k]) for k, fn in lagr) / K]) if lagr else None)
        phases.append(ocp.Phase("measure", ocp.Duration(0.05, 60.0, 3.0), self.meshes[n_rel + 1],
                                dynamics=dynamics(everyone), path_at_ends=True, path=mea_path, bounds=bounds,
                                lagrange=lagrange))

        # ---- boundary: each valve switches at its close_dp or open_dp; each scenario's window rows --
        boundary = []
        for j, group in enumerate(groups):
            k = group[0]
            m = self.members[k]
            reopens = seen[j][k] % 2 == 1
            event = m._valve_event(phases[j].name, m._i_open if reopens else m._i_close, m._n_p)
            boundary.append(ocp.BoundaryConstraint(
                f"valve {'reopens at open_dp' if reopens else 'closes at close_dp'} [{self.labels[k]}]",
                lambda s, event=event, k=k: event(_ScenarioView(s, k, nxa, self.param_names[k]))))
        for k, m in enumerate(self.members):
            for bc in m.ocp.boundary:
                if bc.name.startswith(("valve closes at close_dp", "valve reopens at open_dp")):
                    continue
                boundary.append(replace(bc, name=f"{bc.name} [{self.labels[k]}]",
                                        fn=lambda s, bc=bc, k=k: bc.fn(_ScenarioView(s, k, nxa, self.param_names[k]))))
        self.ocp = ocp.OCP(states, controls, dynamics(everyone), phases, parameters=params,
                           objective=lambda s: -s.duration("measure"), boundary=boundary, control_form="linear",
                           degree=settings.degree, scheme=settings.scheme)
        t1 = time.perf_counter()
        self.nlp = self.ocp.build(linear_solver=settings.linear_solver, ipopt_options=ipopt_options or ROBUST_IPOPT_OPTIONS,
                                  jit=False, derivatives="structured", map_parallelization=map_parallelization)
        self.build_time_s = time.perf_counter() - t0
        self.nlp_build_time_s = time.perf_counter() - t1
        self.x0 = np.concatenate([steady_initial_state(m.plant, m.p, s0_m=pk.cylinder.start_position_m).x
                                  for m, pk in zip(self.members, self.problems, strict=True)])

    @staticmethod
    def default_meshes(problem: Problem, settings: CollocationSettings, n_release: int, reopenings: int = 0) -> list:
        """The nominal meshes, with the release split into ``n_release`` phases: the first gets
        the nominal release's intervals, each later one (between two valve events) 2, or the
        nominal problem's :data:`REOPENING_INTERVALS` where the valves reopen."""
        nominal = MeasuringTimeOCP.default_meshes(problem, settings)
        later = REOPENING_INTERVALS if reopenings else 2
        return [nominal[0]] + [later] * (n_release - 1) + [nominal[1], nominal[2]]

    def solve(self, guess, callback=None):
        """Solve from ``guess`` (a :class:`ocp.Guess` or a previous solution)."""
        return self.nlp.solve(x0=self.x0, guess=guess, callback=callback)

    def profile(self, sol) -> VoltageProfile:
        """The common control as a profile by time (the nominal problem's reading)."""
        return MeasuringTimeOCP.profile(self.members[0], sol)

    def dp_between_nodes(self, sol, samples_per_interval: int = 10) -> float:
        """Largest |dp| of any scenario's collocation polynomials inside the measuring phase."""
        ph = sol.phase("measure")
        t = ph.sample_times(samples_per_interval)
        xs = ph.state(t)
        worst = 0.0
        for i, m in enumerate(self.members):
            pp = np.r_[m.p, np.zeros(m.sym.p.numel() - m.p.size)]
            dp = np.array(m._dp_fun.map(t.size)(xs[:, i * self.nxa:(i + 1) * self.nxa].T, pp)).ravel()
            worst = max(worst, float(np.max(np.abs(dp))))
        return worst


# ---- guesses -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StackedGuess:
    """A start for the multi-scenario problem from one schedule simulated on every scenario."""

    guess: Any
    order: tuple[tuple[int, ...], ...]
    common_measuring_time_s: float
    schedule: Any


def scenario_runs(runs: Sequence[RigSimulations], schedule) -> list[SimulationResult] | None:
    """``schedule`` simulated on every scenario's coarse rig (None if one run fails)."""
    try:
        return [r.run(schedule) for r in runs]
    except SolverError:
        return None


def stacked_guess(runs: Sequence[RigSimulations], schedule, *, relaxed: bool = False,
                  reopenings: int | Sequence[int] = 0,
                  sims: Sequence[SimulationResult] | None = None) -> StackedGuess | None:
    """Simulate ``schedule`` on each scenario's coarse rig; None unless every scenario has a
    valid window that opens after its valve closed and the windows overlap.

    ``relaxed``: take the nominal scenario's (the first) window for all, valid elsewhere or not:
    an infeasible start near the optimum (the nominal optimum, which loses its window on the
    other rigs by a few Pa) converges faster than a feasible one far from it.
    ``reopenings``: the phases of start-ups on which each scenario's valve reopens that often
    before its window (one count for all, or one per scenario; None unless each run does exactly
    that): the events (closing, reopening, ..., closing) of all scenarios in the order they
    happen. With 0 the first closing is the one event, whatever the valve does later (as in
    :func:`~fcopt.design.session.start_from_result`).
    ``sims``: the runs of ``schedule`` already simulated (:func:`scenario_runs`).
    """
    counts = [int(reopenings)] * len(runs) if np.isscalar(reopenings) else [int(n) for n in reopenings]
    if len(counts) != len(runs):
        raise OptionError(f"stacked guess: {len(counts)} reopening counts for {len(runs)} scenarios")
    if any(counts) and relaxed:
        raise OptionError("stacked guess: the relaxed start is for start-ups without reopenings")
    if sims is None:
        sims = scenario_runs(runs, schedule)
        if sims is None:
            return None
    sims = list(sims)
    events, closes = [], []
    for i, res in enumerate(sims):
        switches = valve_switch_times(res)
        w = res.window
        if switches.size == 0:
            return None
        if (not relaxed or i == 0) and w.duration_s <= 0:
            return None
        t_close = float(switches[0])
        if (not relaxed or i == 0) and w.start_s <= t_close:
            return None
        if any(counts):
            before = switches[switches < w.start_s]
            if before.size != 2 * counts[i] + 1:
                return None
            events += [(float(t), i) for t in before]
        else:
            events.append((t_close, i))
        closes.append(t_close)
    if relaxed:
        start, end = sims[0].window.start_s, sims[0].window.end_s
        if max(closes) >= start:
            return None
    else:
        start = max(r.window.start_s for r in sims)
        end = min(r.window.end_s for r in sims)
    if end - start <= 0.05:
        return None
    groups: list[list[int]] = []
    t_groups: list[float] = []
    for t, i in sorted(events, key=lambda e: e[0]):    # stable: ties in scenario order
        if groups and t - t_groups[-1] <= CLOSING_TIE_S and i not in groups[-1]:
            groups[-1].append(i)
        else:
            groups.append([i])
            t_groups.append(t)
    order = tuple(tuple(g) for g in groups)
    # between two events of one valve the phase is that valve's closed or reopened phase (at
    # least 1 ms): its guess as in the nominal problem's start
    durations = [t_groups[0]] + [max(b - a, 2e-3 if set(g0) & set(g1) else 1e-4) for a, b, g0, g1 in
                                 zip(t_groups[:-1], t_groups[1:], groups[:-1], groups[1:], strict=True)]
    durations += [start - sum(durations), end - start]
    if durations[-2] <= 0:
        return None
    guesses = [augmented_guess(r, res, [c, start - c, end - start]) for r, res, c in zip(runs, sims, closes,
                                                                                          strict=True)]

    def trajectory(t):
        parts = [g.trajectory(t) for g in guesses]
        return np.concatenate([p[0] for p in parts]), parts[0][1]

    params = {}
    for k, g in enumerate(guesses):
        for name, v in (g.parameters or {}).items():
            params[_suffix(name, k)] = v
    return StackedGuess(ocp.Guess(trajectory=trajectory, durations=durations, parameters=params or None),
                        order, end - start, schedule)


# ---- the robust optimum ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class ScenarioCheck:
    """The robust profile simulated on one scenario's rig (problem grid)."""

    name: str
    measuring_time_by_time_s: float
    measuring_time_by_position_s: float
    window_end_reason: str


@dataclass(frozen=True)
class RobustResult:
    """A robust profile with its check on every scenario.

    Attributes
    ----------
    problem : the nominal problem.
    scenarios : the scenario set and its screening.
    profile_time, profile_position : the robust profile by time (the design variable) and
        by piston position (from the nominal rig's simulation).
    predicted_measuring_time_s : the common window of the collocation problem.
    nominal_measuring_time_s : the robust profile's verified measuring time on the nominal
        rig (problem grid, by time).
    checks : the robust profile simulated on each scenario (problem grid).
    verification : the nominal rig's verification (problem grid, finer grid, by position).
    verified : the verification passed and every scenario keeps the predicted window
        (within the verification tolerance).
    message : why not, empty when verified.
    simulation : the nominal rig's simulation of the robust profile.
    solver : statistics (K, sizes, build and solve times, iterations, guess, refinements).
    wall_time_s : the robust solve with its checks.
    """

    problem: Problem
    scenarios: ScenarioSet
    profile_time: VoltageProfile
    profile_position: VoltageProfile
    predicted_measuring_time_s: float
    nominal_measuring_time_s: float
    checks: tuple[ScenarioCheck, ...]
    verification: VerificationReport
    verified: bool
    message: str
    simulation: SimulationResult
    solver: dict
    wall_time_s: float
    order: tuple[tuple[int, ...], ...] = ()
    meshes: tuple = dataclasses.field(default=(), repr=False, compare=False)
    solution: Any = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def min_scenario_measuring_time_s(self) -> float:
        """The shortest window over the scenarios (by time)."""
        return min(c.measuring_time_by_time_s for c in self.checks)

    def summary(self) -> dict:
        """JSON-safe summary."""
        return {"predicted_measuring_time_s": self.predicted_measuring_time_s,
                "nominal_measuring_time_s": self.nominal_measuring_time_s,
                "min_scenario_measuring_time_s": self.min_scenario_measuring_time_s,
                "verified": self.verified, "message": self.message,
                "scenarios": self.scenarios.to_dict(),
                "checks": [dataclasses.asdict(c) for c in self.checks],
                "verification": {"spread": self.verification.spread, "tolerance": self.verification.tolerance,
                                 "message": self.verification.message,
                                 "runs": [r.__dict__ for r in self.verification.runs]},
                "solver": self.solver, "wall_time_s": self.wall_time_s}


#: Shares of the way from the best constant voltage to a reference profile by time (the nominal
#: optimum) for ``robust_optimum(blend_shares=...)``, added to the starting guesses. The
#: nominal optimum itself rides on the band's edge and loses its window on the off-nominal rigs,
#: the constant voltage keeps a short window everywhere; half-way keeps most of the optimum's
#: shape and a common window on all rigs (prototype-116, 8 scenarios at 1 u: common windows 2.5,
#: 3.2, 3.6, 3.3, 2.1 s at 0.2, 0.4, 0.5, 0.6, 0.8; constant 2.0 s). Measured from the start
#: half-way (``benchmarks/bench_robust.py --k 8 --blend``): 101 IPOPT iterations instead of 217
#: from the constant voltage, to the same common window (4.601619 s vs 4.601602 s); with the
#: notebook's 2 rigs on the small grid 137 instead of 284 (4.630900 s vs 4.630836 s). Not the
#: default: the same common window is won by another profile, and over the Monte Carlo draws
#: (``fcopt optimize --robust``, 200 draws, seed 0) its p5 by position was 0.855 s against the
#: constant start's 1.559 s: the scenario problem does not see the draws, and its starts pick
#: between optima it cannot tell apart.
BLEND_SHARES = (0.25, 0.5, 0.75)


def blended_profile(reference: VoltageProfile, voltage_v: float, share: float) -> VoltageProfile:
    """``voltage_v + share (reference - voltage_v)`` at the reference's knots."""
    v = np.asarray(reference.voltages_v, dtype=float)
    return VoltageProfile(by=reference.by, knots=tuple(reference.knots),
                          voltages_v=tuple(float(x) for x in voltage_v + share * (v - voltage_v)),
                          source=f"{share:g} of the way from constant {voltage_v:g} V to the "
                                 f"{reference.source or 'reference'}")


def _candidates(runs: Sequence[RigSimulations], nominal_runs: RigSimulations, extra: Sequence = (),
                shares: Sequence[float] = ()):
    best_u = best_constant_voltage(nominal_runs).voltage_v
    for sched in list(extra) + list(candidate_guesses(nominal_runs, best_u)):
        yield sched
    for ref in extra:
        if isinstance(ref, VoltageProfile) and ref.by == "time":
            for share in shares:
                yield blended_profile(ref, best_u, share)


def robust_optimum(problem: Problem, scenarios: ScenarioSet, *, reference_profiles: Sequence = (),
                   progress: Progress | None = None, options: dict | None = None,
                   tolerance: float = 0.01, warm: RobustResult | None = None, ipopt_options: dict | None = None,
                   blend_shares: Sequence[float] = ()) -> RobustResult:
    """Solve the multi-scenario problem for ``scenarios`` and check the profile on every one.

    Parameters
    ----------
    problem : the nominal problem.
    scenarios : from :func:`choose_scenarios`.
    reference_profiles : schedules tried first as starting guesses (e.g. the nominal optimum).
    progress : callback(stage, info).
    options : collocation options (:class:`CollocationSettings`).
    tolerance : relative agreement of the simulated windows with the prediction.
    warm : a result for the same scenario directions at another robustness level: its valve
        closing order, mesh and solution start this solve (a continuation in the spread).
    ipopt_options : IPOPT settings over :data:`ROBUST_IPOPT_OPTIONS`.
    blend_shares : starting guesses between the best constant voltage and each reference
        profile by time at these shares (e.g. :data:`BLEND_SHARES`: half the iterations, see
        there); empty (the default): none.
    """
    t0 = time.perf_counter()
    settings = check_options(dict(options or {}))
    say = progress or (lambda stage, info: None)
    problems = [s.problem(problem) for s in scenarios.scenarios]
    labels = [s.name for s in scenarios.scenarios]
    runs = [coarse_simulations(pk, settings) for pk in problems]
    best = None
    tried = []
    if warm is not None:
        n_warm = len({k for g in warm.order for k in g})
        if n_warm != len(problems):
            raise OptionError(f"warm start: {n_warm} scenarios, this problem has {len(problems)}")
        best = StackedGuess(warm.solution, warm.order, warm.predicted_measuring_time_s,
                            _Described(f"the robust optimum at spread {warm.scenarios.spread:g} u"))
    else:
        say("robust", {"message": f"starting guesses on {len(problems)} scenarios"})
    ipopt = ROBUST_IPOPT_OPTIONS | dict(ipopt_options or {})
    plain, reopening, three_phase = None, None, False
    for sched in (() if warm is not None else _candidates(runs, runs[0], reference_profiles, blend_shares)):
        sims = scenario_runs(runs, sched)
        counts = [start_up_reopenings(res) for res in sims] if sims is not None else []
        g = stacked_guess(runs, sched, sims=sims) if sims is not None else None
        g_n = (stacked_guess(runs, sched, sims=sims, reopenings=counts)
               if counts and any(counts) and None not in counts else None)
        tried.append({"guess": sched.describe(), "common_measuring_time_s": g.common_measuring_time_s if g else 0.0,
                      "valve_reopenings": counts,
                      "common_measuring_time_with_reopenings_s": g_n.common_measuring_time_s if g_n else 0.0})
        if g is not None:
            three_phase = three_phase or not any(counts)
            if plain is None or g.common_measuring_time_s > plain.common_measuring_time_s:
                plain = g
        if g_n is not None and (reopening is None or g_n.common_measuring_time_s > reopening.common_measuring_time_s):
            reopening = g_n
    if warm is None:
        # as in the nominal problem (session.choose_start): a start-up that keeps every valve
        # closed after its first closing admits the plain phases, and then any start does; only
        # where every start-up reopens a valve do the phases follow the reopenings, each
        # scenario's own
        best = plain if three_phase else reopening
        if best is None:
            counted = "; ".join(f"{t['guess']}: {t['valve_reopenings']}" for t in tried if any(t["valve_reopenings"]))
            raise InfeasibleError(f"{problem.name}: no starting schedule keeps a common valid window on all "
                                  f"{len(problems)} scenarios (tried: {', '.join(t['guess'] for t in tried)}"
                                  + (f"; valve reopenings per scenario ({', '.join(labels)}): {counted}"
                                     if counted else "")
                                  + "); lower the scenario spread or the number of scenarios")
    say("robust", {"message": f"building the {len(problems)}-scenario NLP"})
    mt = MultiScenarioOCP(problems, settings, best.order, labels=labels, plants=[r.plant for r in runs],
                          meshes=list(warm.meshes) if warm is not None and warm.meshes else None,
                          ipopt_options=ipopt)
    history = []
    iterations, solve_time = 0, 0.0
    feasible: dict = {}

    def hook(info):
        say("ipopt", {"iter": info.iteration, "objective": info.objective, "inf_pr": info.inf_pr,
                      "inf_du": info.inf_du, "mu": info.mu})
        # the best feasible iterate, kept if IPOPT stops short (see below)
        if info.g is not None and info.objective < feasible.get("objective", np.inf):
            violation = mt.nlp.constraints.max_violation(info.g)      # mt: the current build
            if violation <= ACCEPT_VIOLATION:
                feasible.update(objective=info.objective, info=info, violation=violation)

    say("robust", {"message": f"solving ({mt.nlp.n_variables} variables; guess {best.schedule.describe()}, "
                              f"common window {best.common_measuring_time_s:.3f} s)"})
    sol = mt.solve(best.guess, callback=hook)
    iterations += sol.stats.iterations
    solve_time += sol.stats.solve_time
    if sol.stats.status == "User_Requested_Stop":
        raise KeyboardInterrupt
    accepted = None
    if not sol.stats.success and feasible:
        # IPOPT can crawl for hundreds of iterations near a feasible point of the scenario problem
        # (8 rigs at 1.25 u from the 1 u profile: feasible at 4.568 s by iteration 320, not
        # converged at 400). A feasible iterate with a longer common window than the start is a
        # profile like any other: the simulations below decide, and the result says it is no
        # converged optimum.
        cand = mt.nlp.iterate_solution(feasible["info"], sol)
        if float(cand.durations[-1]) > best.common_measuring_time_s:
            accepted = {"ipopt_status": sol.stats.status, "iteration": feasible["info"].iteration,
                        "max_violation": feasible["violation"],
                        "predicted_measuring_time_s": float(cand.durations[-1])}
            say("robust", {"message": f"IPOPT stopped ({sol.stats.status}); going on with its best feasible "
                                      f"iterate (iteration {accepted['iteration']}, common window "
                                      f"{accepted['predicted_measuring_time_s']:.3f} s)"})
            sol = cand
    if not sol.stats.success and accepted is None:
        raise InfeasibleError(f"{problem.name}: the {len(problems)}-scenario problem did not converge "
                              f"({sol.stats.status}); most violated: {'; '.join(str(r) for r in sol.violations(3))}")
    refinements = 0
    while True:
        predicted = float(sol.durations[-1])
        between = mt.dp_between_nodes(sol)
        history.append({"intervals": [ph.n_intervals for ph in mt.ocp.phases], "margin_pa": mt.settings.margin_pa,
                        "status": sol.stats.status, "iterations": sol.stats.iterations,
                        "predicted_measuring_time_s": predicted, "max_abs_dp_between_nodes_pa": between})
        profile = mt.profile(sol)
        say("verify", {})
        checks, report, sim, prof_pos, message = _check(problem, problems, labels, profile, predicted, between,
                                                        tolerance)
        if not message or refinements >= settings.max_refinements:
            break
        refinements += 1
        say("robust", {"message": f"refining ({message})"})
        meshes = ocp.split_worst_intervals(mt.nlp, sol)
        new_settings = replace(mt.settings, margin_pa=mt.settings.margin_pa + 1.0)
        previous = sol
        feasible.clear()
        mt = MultiScenarioOCP(problems, new_settings, best.order, meshes=meshes, labels=labels,
                              plants=[r.plant for r in runs], ipopt_options=ipopt)
        sol = mt.solve(previous, callback=hook)
        iterations += sol.stats.iterations
        solve_time += sol.stats.solve_time
        if not sol.stats.success:
            raise InfeasibleError(f"{problem.name}: re-solve of the scenario problem after refinement failed "
                                  f"({sol.stats.status})")
    wall = time.perf_counter() - t0
    solver = {"method": "multi-scenario collocation", "n_scenarios": len(problems), "status": sol.stats.status,
              "accepted_iterate": accepted,
              "iterations": iterations, "solve_time_s": solve_time, "build_time_s": mt.build_time_s,
              "n_variables": mt.nlp.n_variables, "n_constraints": mt.nlp.n_constraints, "refinements": refinements,
              "valve_closing_order": [[labels[k] for k in g] for g in best.order], "valve_reopenings": list(mt.reopenings),
              "guess": best.schedule.describe(),
              "guess_common_measuring_time_s": best.common_measuring_time_s, "guesses_tried": tried,
              "durations_s": [float(d) for d in sol.durations], "history": history,
              "settings": mt.settings.to_dict() | {"ipopt": ipopt},
              "discretisation": {"optimisation_cells_per_volume": settings.cells_per_volume,
                                 "optimisation_cells_pipe": settings.cells_pipe,
                                 "intervals": [ph.n_intervals for ph in mt.ocp.phases], "degree": settings.degree,
                                 "scheme": settings.scheme, "verification_cells_per_volume":
                                     problem.grid.cells_per_volume},
              "wall_time_s": wall}
    return RobustResult(problem=problem, scenarios=scenarios, profile_time=profile, profile_position=prof_pos,
                        predicted_measuring_time_s=predicted, nominal_measuring_time_s=report.measuring_time_s,
                        checks=checks, verification=report, verified=not message, message=message, simulation=sim,
                        solver=solver, wall_time_s=wall, order=tuple(best.order),
                        meshes=tuple(ph.mesh for ph in mt.ocp.phases), solution=sol)


@dataclass(frozen=True)
class _Described:
    text: str

    def describe(self) -> str:
        return self.text


def _check(problem, problems, labels, profile, predicted, between, tolerance):
    """Verify on the nominal rig (verify_profile) and simulate on every scenario's rig."""
    report, sim, prof_pos = verify_profile(problem, profile, between_nodes_dp_pa=between, tolerance=tolerance)
    checks = []
    for label, pk in zip(labels, problems, strict=True):
        r = RigSimulations(pk)
        try:
            a = r.run(profile)
            b = r.run(prof_pos).measuring_time_s
            checks.append(ScenarioCheck(label, a.measuring_time_s, b, a.window.end_reason))
        except SolverError as exc:
            checks.append(ScenarioCheck(label, 0.0, 0.0, f"simulation failed: {exc}"))
    problems_found = []
    if not report.verified:
        problems_found.append(f"nominal rig: {report.message}")
    t_min = min(c.measuring_time_by_time_s for c in checks)
    if t_min < (1.0 - tolerance) * predicted:
        worst = min(checks, key=lambda c: c.measuring_time_by_time_s)
        problems_found.append(f"scenario {worst.name} keeps {t_min:.4f} s in simulation, the common window is "
                              f"{predicted:.4f} s (> {100 * tolerance:g} % short)")
    return tuple(checks), report, sim, prof_pos, "; ".join(problems_found)


__all__ = ["BLEND_SHARES", "MultiScenarioOCP", "RobustResult", "Scenario", "ScenarioCheck", "ScenarioSet", "StackedGuess",
           "blended_profile", "choose_scenarios", "clipped_values", "robust_optimum", "scaled_scenarios", "scaled_set",
           "scenario_runs", "stacked_guess"]
