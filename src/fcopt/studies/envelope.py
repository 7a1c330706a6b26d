"""The operating envelope of a rig: measuring times over flow x inlet pressure x medium.

For every point: the best constant voltage, the verified optimal profile, the kinematic bound
and a status (ok / unverified / infeasible, with the diagnosis). The points of one pressure
and medium form a chain along the flow (:mod:`fcopt.design.continuation`): one built NLP per
chain and worker, each point warm-started from its solved neighbour.

On the studies engine every point is a case of its own (keyed by its values and the task, not
by the warm start): the driver runs the chains in rounds, one point of every chain segment per
round, and hands each point its neighbour's stored profile. A killed envelope resumes from the
store: finished points are read back, their profiles seed the next round. A grid point whose
optimisation failed (or did not verify) is solved once more from its other solved neighbour
(:class:`SecondStart`); where that succeeds it is the point's result.

Headline per pressure and medium: the highest flow at which the best constant voltage still
gives a measuring time >= ``required_time_s``, and the highest at which the optimised profile
does, by bisection on the flow once the grid brackets it (the measuring time falls with the flow:
the gas velocity, which the piston must follow, rises with it). The limit is named from the
point just above it: the motor's velocity or the kinematic bound (thrust against the stroke),
an infeasible optimisation's diagnosis, the stroke with the start-up, or the dp band.

With a robust stage (:mod:`fcopt.studies.envelope_robust`) every grid point with a verified
optimum also carries the robust profile and the Monte Carlo p5 of its measuring time, and a
third headline is bisected the same way on p5 >= ``required_time_s``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from fcopt.errors import OptionError
from fcopt.problem import Problem
from fcopt.studies.cases import Case, canonical_json
from fcopt.studies.engine import CaseResult, StudyProgress
from fcopt.studies.envelope_robust import RobustOptions, robust_point
from fcopt.studies.tasks import TaskOutput

#: Keys an envelope varies.
FLOW_KEY, PRESSURE_KEY, MEDIUM_KEY = "flow.flow_m3_per_h", "gas.inlet_pressure_pa", "gas.medium"
DURATION_KEY = "simulation.duration_s"
#: Simulated time before the piston moves at the gas velocity (s): release, the inverter's
#: ramp (the prototype's ends 0.7 s after release) and the acceleration, with room to spare.
START_UP_ALLOWANCE_S = 2.0
#: Bisection rounds after the grid brackets a headline flow: the bracket shrinks by 2^5 = 32.
BISECTION_STEPS = 5


def point_id(medium: str, pressure_pa: float, flow_m3_per_h: float) -> str:
    """Identity of an operating point (for warm starts and file names)."""
    return f"{medium}|{float(pressure_pa)!r}|{float(flow_m3_per_h)!r}"


def problem_point_id(problem: Problem) -> str:
    """:func:`point_id` of a problem."""
    return point_id(problem.gas.medium, problem.gas.inlet_pressure_pa, problem.flow.flow_m3_per_h)


# ---- the task ----------------------------------------------------------------------------------

#: Built chains of this process (a Dask worker keeps its own), by reference problem and settings.
_CHAINS: dict[str, Any] = {}
_MAX_CHAINS = 4


def _chain(reference: Problem, options: Mapping[str, Any]):
    from fcopt.design.collocation import CollocationSettings
    from fcopt.design.continuation import FlowChain

    key = canonical_json({"problem": {k: v for k, v in reference.to_dict().items() if k != "meta"},
                          "options": dict(options)})
    chain = _CHAINS.get(key)
    if chain is None:
        while len(_CHAINS) >= _MAX_CHAINS:
            _CHAINS.pop(next(iter(_CHAINS)))
        chain = _CHAINS[key] = FlowChain(reference, CollocationSettings.from_options(dict(options)))
    return chain


def point_figures(result, required_time_s: float) -> dict[str, Any]:
    """The scalar figures of a :class:`fcopt.design.continuation.PointResult` (one row)."""
    best, bound = result.best_constant, result.bound
    t_opt = result.measuring_time_s
    sim = result.simulation
    w = sim.window if sim is not None else None
    figures = {
        "best_constant_voltage_v": best.voltage_v,
        "best_constant_measuring_time_s": best.measuring_time_s,
        "best_constant_search_edge": best.search_edge,
        "kinematic_bound_s": bound.bound_s,
        "gas_velocity_m_per_s": bound.gas_velocity_m_per_s,
        "measuring_time_s": t_opt,
        "predicted_measuring_time_s": result.predicted_measuring_time_s,
        "verified": result.status == "ok" and math.isfinite(t_opt),
        "meets_required_constant": bool(best.measuring_time_s >= required_time_s),
        "meets_required_optimal": bool(math.isfinite(t_opt) and t_opt >= required_time_s and result.status == "ok"),
        "gain_vs_best_constant": t_opt / best.measuring_time_s if best.measuring_time_s > 0 else None,
        "fraction_of_kinematic_bound": t_opt / bound.bound_s if bound.bound_s > 0 else None,
        "window_end_reason": w.end_reason if w is not None else "",
        "max_abs_dp_window_pa": w.max_abs_dp_pa if w is not None else None,
        "start": result.start,
        "solver_iterations": result.iterations,
        "solver_solve_time_s": result.solve_time_s,
        "point_wall_time_s": result.wall_time_s,
    }
    if result.status in ("infeasible", "failed"):
        figures["measuring_time_s"] = 0.0
    return figures


@dataclass(frozen=True)
class EnvelopePointTask:
    """One operating point of an envelope (see :class:`fcopt.design.continuation.FlowChain`).

    Parameters
    ----------
    reference_flow_m3_per_h : flow the chains' NLPs are built at (the envelope's lowest).
    required_time_s : the measuring time a calibration needs (for the figures ``meets_*``).
    options : collocation options (:class:`fcopt.design.collocation.CollocationSettings`).
    constant_only : compute the best constant voltage and the kinematic bound only.
    robust : settings of the robust stage (:class:`fcopt.studies.envelope_robust.RobustOptions`),
        None for none; part of the case key, so a robust and a nominal envelope never share points.
    robust_stage : with ``robust``, run the robust stage at this point (the driver turns it off
        for the bisection of the optimal headline, which needs the nominal optimum only).
    warm : warm starts by :func:`point_id` (arrays of
        :meth:`fcopt.design.continuation.WarmStart.to_series`); not part of the case key: a
        warm start changes the path to the optimum, not the point.
    second_start : the point is solved again from its other neighbour after its first
        optimisation failed (:class:`SecondStart`); part of the case key, so the second attempt
        is a case of its own and the first stays stored.
    """

    reference_flow_m3_per_h: float
    required_time_s: float
    options: Mapping[str, Any] = field(default_factory=dict)
    constant_only: bool = False
    robust: RobustOptions | None = None
    robust_stage: bool = True
    warm: Mapping[str, Mapping[str, np.ndarray]] = field(default_factory=dict, compare=False)
    second_start: bool = False
    name: str = "envelope-point"

    def spec(self) -> dict:
        """Task description for the case key (without the warm starts)."""
        spec = {"task": self.name, "reference_flow_m3_per_h": float(self.reference_flow_m3_per_h),
                "required_time_s": float(self.required_time_s), "options": dict(self.options),
                "constant_only": bool(self.constant_only)}
        if self.robust is not None:
            # only then: the keys of a nominal envelope stay what they were
            spec["robust"] = self.robust.to_dict()
            spec["robust_stage"] = bool(self.robust_stage and not self.constant_only)
        if self.second_start:       # only then: the keys of first attempts stay what they were
            spec["second_start"] = True
        return spec

    def __call__(self, problem: Problem) -> TaskOutput:
        from fcopt.design.continuation import WarmStart, at_flow

        chain = _chain(at_flow(problem, self.reference_flow_m3_per_h), self.options)
        stored = self.warm.get(problem_point_id(problem))
        warm = WarmStart.from_series(stored) if stored else None
        result = chain.point(problem, warm, constant_only=self.constant_only)
        series = {}
        if result.warm is not None:
            series.update(result.warm.to_series())
        if result.profile_position is not None:
            series["profile_s_m"] = np.asarray(result.profile_position.knots)
            series["profile_u_v"] = np.asarray(result.profile_position.voltages_v)
        figures = point_figures(result, self.required_time_s)
        figures["warm_start_flow_m3_per_h"] = warm.flow_m3_per_h if warm is not None else float("nan")
        if self.robust is not None and self.robust_stage and not self.constant_only:
            rob_figures, rob_series = robust_point(problem, result, self.robust, self.options, self.required_time_s)
            figures.update(rob_figures)
            series.update(rob_series)
        return TaskOutput(figures, series or None, result.status, result.message)


# ---- the plan ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class EnvelopePlan:
    """The grid of an envelope.

    Attributes
    ----------
    flows_m3_per_h : the flow axis, rising.
    pressures_pa : inlet pressures.
    media : media.
    required_time_s : the measuring time a calibration needs.
    bisection_steps : rounds of bisection of each headline flow.
    duration_s : simulated time of every point (``[simulation] duration_s``, lengthened so
        that the stroke at the lowest flow fits: see :func:`stroke_duration_s`).
    """

    flows_m3_per_h: tuple[float, ...]
    pressures_pa: tuple[float, ...]
    media: tuple[str, ...]
    required_time_s: float
    bisection_steps: int = BISECTION_STEPS
    duration_s: float = 8.0

    def chains(self) -> list[tuple[str, float]]:
        """(medium, pressure) of each chain."""
        return [(m, p) for m in self.media for p in self.pressures_pa]

    def to_dict(self) -> dict:
        """JSON-safe definition."""
        return {"flows_m3_per_h": list(self.flows_m3_per_h), "pressures_pa": list(self.pressures_pa),
                "media": list(self.media), "required_time_s": self.required_time_s,
                "bisection_steps": self.bisection_steps, "duration_s": self.duration_s}


def _numbers(text: str, option: str, unit: str) -> tuple[float, ...]:
    parts = text.split(":")
    try:
        if len(parts) == 3:
            lo, hi, n = float(parts[0]), float(parts[1]), float(parts[2])
            if not n.is_integer() or n < 1:
                raise OptionError(f"{option} {text}: N must be a whole number >= 1")
            values = np.linspace(lo, hi, int(n)) if n > 1 else np.array([lo])
        elif len(parts) == 1:
            values = np.array([float(v) for v in text.split(",") if v.strip()])
        else:
            raise OptionError(f"{option} {text}: expected START:STOP:N or V1,V2,... ({unit})")
    except ValueError:
        raise OptionError(f"{option} {text}: expected START:STOP:N or V1,V2,... ({unit})") from None
    if values.size == 0 or not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise OptionError(f"{option} {text}: expected positive numbers ({unit})")
    if np.unique(values).size != values.size:
        raise OptionError(f"{option} {text}: a value is listed twice")
    return tuple(float(v) for v in values)


def make_plan(problem: Problem, flow: str, *, pressure_bar: str | None = None, media: str | None = None,
              required_time_s: float | None = None, bisection_steps: int = BISECTION_STEPS) -> EnvelopePlan:
    """Parse the command's options; every point is resolved against the problem's schema here.

    ``required_time_s`` None takes the problem's ``[robust] required_measuring_time_s`` (the
    measuring time a calibration point needs, as ``fcopt optimize --robust`` counts it).
    """
    from fcopt.problem import with_values

    flows = tuple(sorted(_numbers(flow, "--flow", "m3/h")))
    pressures = (tuple(sorted(1e5 * p for p in _numbers(pressure_bar, "--pressure", "bar")))
                 if pressure_bar else (float(problem.gas.inlet_pressure_pa),))
    names = tuple(m.strip() for m in media.split(",") if m.strip()) if media else (problem.gas.medium,)
    if not names or len(set(names)) != len(names):
        raise OptionError(f"--medium {media}: expected distinct medium names, e.g. air,natural-gas-typical")
    if required_time_s is None:
        required_time_s = float(problem.robust.required_measuring_time_s)
        if not required_time_s > 0:
            raise OptionError(f"{problem.name}: [robust] required_measuring_time_s is {required_time_s:g} s: give "
                              "--required-time-s, the measuring time a calibration needs, > 0 s")
    if not required_time_s > 0:
        raise OptionError("--required-time-s: expected the measuring time a calibration needs, > 0 s")
    if bisection_steps < 0:
        raise OptionError(f"--bisection-steps {bisection_steps}: expected >= 0")
    duration = max(problem.simulation.duration_s, stroke_duration_s(problem, flows[0]))
    for m in names:
        for p in pressures:
            for q in (flows[0], flows[-1]):
                with_values(problem, {MEDIUM_KEY: m, PRESSURE_KEY: p, FLOW_KEY: q, DURATION_KEY: duration},
                            origin=f"envelope point (medium {m}, {p / 1e5:g} bar, {q:g} m3/h)")
    return EnvelopePlan(flows, pressures, names, float(required_time_s), int(bisection_steps), float(duration))


def stroke_duration_s(problem: Problem, flow_m3_per_h: float) -> float:
    """Simulated time that holds the start-up and the measuring stroke at the gas velocity of
    ``flow_m3_per_h`` (the problem's ``duration_s`` may cut a long window at a low flow).

    :data:`START_UP_ALLOWANCE_S` plus 1.1 x the measuring stroke over the gas velocity, whole
    seconds up.
    """
    cyl = problem.cylinder
    v_gas = flow_m3_per_h / 3600.0 / (math.pi / 4.0 * cyl.diameter_m ** 2)
    return float(math.ceil(START_UP_ALLOWANCE_S + 1.1 * (cyl.end_of_measurement_m - cyl.start_position_m) / v_gas))


def point_case(plan: EnvelopePlan, medium: str, pressure_pa: float, flow_m3_per_h: float,
               kind: str = "grid") -> Case:
    """The engine case of one point (every point of a plan simulates the same time)."""
    return Case.of({MEDIUM_KEY: medium, PRESSURE_KEY: float(pressure_pa), FLOW_KEY: float(flow_m3_per_h),
                    DURATION_KEY: plan.duration_s}, kind=kind)


# ---- the result ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class EnvelopePoint:
    """One computed point: where, what kind (grid or bisection) and the stored case."""

    medium: str
    pressure_pa: float
    flow_m3_per_h: float
    kind: str
    case: CaseResult

    @property
    def measuring_time_s(self) -> float:
        """Optimised measuring time (0 if infeasible, nan if not computed)."""
        if self.case.status in ("infeasible", "failed"):
            return 0.0
        return float(self.case.figure("measuring_time_s"))

    @property
    def constant_time_s(self) -> float:
        """Best constant voltage's measuring time."""
        return float(self.case.figure("best_constant_measuring_time_s"))


#: Statuses of a grid point whose optimisation is tried once more from its other neighbour.
SECOND_START_STATUSES = ("failed", "unverified")


@dataclass(frozen=True)
class SecondStart:
    """A grid point solved again from its other neighbour after its first optimisation failed.

    Attributes
    ----------
    medium, pressure_pa, flow_m3_per_h : the point.
    first_status, first_message : the first attempt (started from the neighbour below, or
        cold at the start of a chain segment).
    from_flow_m3_per_h : the neighbour the second start came from.
    status, message : the second attempt; when "ok" it is the point's result.
    """

    medium: str
    pressure_pa: float
    flow_m3_per_h: float
    first_status: str
    first_message: str
    from_flow_m3_per_h: float
    status: str
    message: str

    def to_dict(self) -> dict:
        """JSON-safe."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Headline:
    """The highest usable flow of one chain, with the constant voltage and the optimised profile.

    Attributes
    ----------
    medium, pressure_pa : the chain.
    kind : "constant" or "optimal".
    max_flow_m3_per_h : highest flow found to give >= T_req (None: not even the lowest flow).
    bracket_m3_per_h : (max flow, the lowest flow found not to) after the bisection; the second
        is None when the whole grid meets T_req (the limit lies above it).
    limit : what ends the range, from the point just above it.
    gaps_m3_per_h : flows below the max flow that did not give T_req (an optimisation that
        failed, a point short of T_req): the range up to the max flow has holes there.
    """

    medium: str
    pressure_pa: float
    kind: str
    max_flow_m3_per_h: float | None
    bracket_m3_per_h: tuple[float | None, float | None]
    limit: str
    gaps_m3_per_h: tuple[float, ...] = ()

    def to_dict(self) -> dict:
        """JSON-safe."""
        return {"medium": self.medium, "pressure_pa": self.pressure_pa, "pressure_bar": self.pressure_pa / 1e5,
                "kind": self.kind, "max_flow_m3_per_h": self.max_flow_m3_per_h,
                "bracket_m3_per_h": list(self.bracket_m3_per_h), "limit": self.limit,
                "gaps_m3_per_h": list(self.gaps_m3_per_h)}


@dataclass(frozen=True)
class EnvelopeResult:
    """A finished envelope.

    Attributes
    ----------
    problem : the base problem.
    plan : the grid.
    points : every computed point (grid first, then the bisection's).
    headlines : per chain, "constant" and "optimal".
    wall_time_s : the whole envelope.
    workers : worker threads used (0 if all points came from the store).
    n_computed, n_reused : points computed now and read from the store.
    options : the collocation options.
    robust : the robust stage's settings (:meth:`RobustOptions.to_dict`), None without one.
    second_starts : grid points whose optimisation failed and that were solved again from
        their other neighbour (a successful one is the point's result in ``points``).
    """

    problem: Problem
    plan: EnvelopePlan
    points: tuple[EnvelopePoint, ...]
    headlines: tuple[Headline, ...]
    wall_time_s: float
    workers: int
    n_computed: int
    n_reused: int
    options: Mapping[str, Any] = field(default_factory=dict)
    robust: Mapping[str, Any] | None = None
    second_starts: tuple[SecondStart, ...] = ()

    def grid(self, medium: str, name: str = "measuring_time_s") -> np.ndarray:
        """A figure on the grid of ``medium``: (pressures, flows)."""
        out = np.full((len(self.plan.pressures_pa), len(self.plan.flows_m3_per_h)), np.nan)
        ip = {p: i for i, p in enumerate(self.plan.pressures_pa)}
        iq = {q: j for j, q in enumerate(self.plan.flows_m3_per_h)}
        for pt in self.points:
            if pt.kind == "grid" and pt.medium == medium:
                v = pt.measuring_time_s if name == "measuring_time_s" else pt.case.figure(name)
                out[ip[pt.pressure_pa], iq[pt.flow_m3_per_h]] = v if isinstance(v, (int, float)) else np.nan
        return out

    def statuses(self) -> dict[str, int]:
        """Points per status."""
        out: dict[str, int] = {}
        for pt in self.points:
            out[pt.case.status] = out.get(pt.case.status, 0) + 1
        return out

    def rows(self) -> list[dict[str, Any]]:
        """One row per point (``envelope.csv``)."""
        rows = []
        names: list[str] = []
        for pt in self.points:
            for k in pt.case.figures:
                if k not in names:
                    names.append(k)
        for pt in self.points:
            row = {"medium": pt.medium, "inlet_pressure_pa": pt.pressure_pa, "inlet_pressure_bar": pt.pressure_pa / 1e5,
                   "flow_m3_per_h": pt.flow_m3_per_h, "kind": pt.kind, "status": pt.case.status,
                   "diagnosis": pt.case.message.splitlines()[0] if pt.case.message else "",
                   "required_time_s": self.plan.required_time_s}
            row.update({k: pt.case.figures.get(k) for k in names})
            if pt.case.status in ("infeasible", "failed"):
                row["measuring_time_s"] = 0.0
            row.update({"case_key": pt.case.key, "wall_time_s": pt.case.wall_time_s, "reused": pt.case.reused})
            rows.append({k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()})
        return rows

    def summary(self) -> dict:
        """JSON-safe headline, plan, statuses and provenance (``envelope.json``)."""
        from fcopt.results import provenance

        solver: dict[str, Any] = {"collocation": dict(self.options)}
        if self.robust is not None:
            solver["robust"] = dict(self.robust)
        prov = provenance(self.problem, solver=solver,
                          discretisation={"optimisation": "see fcopt.design.collocation.CollocationSettings",
                                          "verification_cells_per_volume": self.problem.grid.cells_per_volume},
                          wall_time_s=self.wall_time_s)
        prov["dask_workers"] = self.workers
        heads = [h.to_dict() for h in self.headlines]
        by_chain: dict[tuple[str, float], dict] = {}
        for h in self.headlines:
            entry = by_chain.setdefault((h.medium, h.pressure_pa), {
                "medium": h.medium, "pressure_pa": h.pressure_pa, "pressure_bar": h.pressure_pa / 1e5})
            entry[f"max_flow_{h.kind}_m3_per_h"] = h.max_flow_m3_per_h
            entry[f"{h.kind}_bracket_m3_per_h"] = list(h.bracket_m3_per_h)
            entry[f"{h.kind}_limit"] = h.limit
            entry[f"{h.kind}_gaps_m3_per_h"] = list(h.gaps_m3_per_h)
        return {
            "command": "envelope",
            "problem": self.problem.name,
            "required_time_s": self.plan.required_time_s,
            "plan": self.plan.to_dict(),
            "robust": dict(self.robust) if self.robust is not None else None,
            "headline": list(by_chain.values()),
            "headlines": heads,
            "n_points": len(self.points),
            "n_computed": self.n_computed,
            "n_reused": self.n_reused,
            "statuses": self.statuses(),
            "failures": [{"medium": p.medium, "pressure_pa": p.pressure_pa, "flow_m3_per_h": p.flow_m3_per_h,
                          "status": p.case.status, "message": p.case.message}
                         for p in self.points if p.case.status not in ("ok",)],
            "second_starts": [s.to_dict() for s in self.second_starts],
            "provenance": prov,
        }


# ---- files ---------------------------------------------------------------------------------------

def profile_name(pt: EnvelopePoint, several_media: bool, suffix: str = "") -> str:
    """``<flow>-<pressure>[-<medium>][<suffix>].csv`` (flow in m3/h, pressure in bar; suffix
    ``-robust`` for the robust profile)."""
    name = f"{pt.flow_m3_per_h:.6g}-{pt.pressure_pa / 1e5:.6g}"
    return f"{name}-{pt.medium}{suffix}.csv" if several_media else f"{name}{suffix}.csv"


def write_envelope(result: EnvelopeResult, folder, run: str = "") -> None:
    """``envelope.csv``, ``envelope.json``, ``profiles/*.csv`` and ``profiles/index.csv`` into ``folder``."""
    from pathlib import Path

    from fcopt.design.continuation import at_flow
    from fcopt.problem import with_values
    from fcopt.results import write_json
    from fcopt.studies.export import write_table_csv

    folder = Path(folder)
    write_table_csv(result.rows(), folder / "envelope.csv")
    write_json(folder / "envelope.json", result.summary())
    lib = folder / "profiles"
    lib.mkdir(exist_ok=True)
    several = len(result.plan.media) > 1
    index = []
    for pt in result.points:
        series = pt.case.series()
        entry = {"medium": pt.medium, "inlet_pressure_pa": pt.pressure_pa, "flow_m3_per_h": pt.flow_m3_per_h,
                 "kind": pt.kind, "status": pt.case.status, "measuring_time_s": pt.measuring_time_s,
                 "best_constant_voltage_v": pt.case.figure("best_constant_voltage_v"), "profile": ""}
        if "profile_s_m" in series or "robust_profile_s_m" in series:
            prob = at_flow(with_values(result.problem, {MEDIUM_KEY: pt.medium, PRESSURE_KEY: pt.pressure_pa,
                                                        DURATION_KEY: result.plan.duration_s},
                                       origin="envelope point"), pt.flow_m3_per_h)
        if "profile_s_m" in series:
            verdict = "verified" if pt.case.status == "ok" else f"NOT VERIFIED ({pt.case.message[:200]})"
            entry["profile"] = _write_library_profile(
                lib, pt, several, series, "", prob, "envelope", run, "the optimal control voltage by piston position: the inverter's input",
                f"measuring time: {pt.measuring_time_s:.4f} s ({verdict} by simulation, |dp| <= "
                f"{result.problem.limits.dp_max_pa:g} Pa)")
        if result.robust is not None:
            entry.update({"robust_status": pt.case.figures.get("robust_status"),
                          "robust_measuring_time_s": pt.case.figures.get("robust_measuring_time_s"),
                          "robust_p5_s": pt.case.figures.get("robust_p5_s"), "robust_profile": ""})
        if "robust_profile_s_m" in series:
            f = pt.case.figures
            rob = result.robust or {}
            verdict = ("verified" if f.get("robust_status") == "ok"
                       else f"NOT VERIFIED ({str(f.get('robust_message', ''))[:200]})")
            entry["robust_profile"] = _write_library_profile(
                lib, pt, several, series, "robust_", prob, "envelope --robust", run,
                "the robust control voltage by piston position: the inverter's input",
                f"robust over {rob.get('n_scenarios')} scenarios at {rob.get('spread')} u: "
                f"{f.get('robust_scenarios', '')}",
                f"measuring time on the nominal rig: {f['robust_measuring_time_s']:.4f} s ({verdict} by simulation)",
                f"Monte Carlo over {rob.get('n_draws')} drawn rigs (seed {rob.get('seed')}): p5 "
                f"{f['robust_p5_s']:.4f} s, p50 {f['robust_p50_s']:.4f} s")
        index.append(entry)
    write_table_csv(index, lib / "index.csv")


def read_envelope(folder) -> tuple[list[dict[str, Any]], dict]:
    """``envelope.csv`` (numbers and booleans typed, empty fields None) and ``envelope.json`` of a folder."""
    import csv
    import json
    from pathlib import Path

    folder = Path(folder)

    def typed(v: str):
        if v == "":
            return None
        if v in ("True", "False"):
            return v == "True"
        try:
            return float(v)
        except ValueError:
            return v

    with open(folder / "envelope.csv", encoding="utf-8", newline="") as fh:
        rows = [{k: typed(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    return rows, json.loads((folder / "envelope.json").read_text(encoding="utf-8"))


# ---- the driver ----------------------------------------------------------------------------------

def _write_library_profile(lib, pt: EnvelopePoint, several_media: bool, series: Mapping[str, Any], prefix: str,
                           problem: Problem, command: str, run, *lines: str) -> str:
    """The point's stored profile ``<prefix>profile_s_m``/``_u_v`` as a file of the library
    ``lib`` (``-robust`` appended for the robust one), with ``#`` lines; its path in the folder."""
    from fcopt.results import csv_header
    from fcopt.simulate import VoltageProfile, write_voltage_profile

    name = profile_name(pt, several_media, "-robust" if prefix == "robust_" else "")
    point = f"envelope point: {pt.medium}, {pt.pressure_pa / 1e5:.6g} bar, {pt.flow_m3_per_h:.6g} m3/h"
    profile = VoltageProfile(by="position", knots=tuple(series[f"{prefix}profile_s_m"]),
                             voltages_v=tuple(series[f"{prefix}profile_u_v"]))
    write_voltage_profile(lib / name, profile, comments=csv_header(problem, command, run=run, lines=(point, *lines)))
    return f"profiles/{name}"


def _segments(flows: Sequence[float], n: int) -> list[list[float]]:
    """Split the flow axis into ``n`` runs of neighbours (each a chain segment started cold)."""
    n = max(1, min(n, len(flows) // 2 or 1))
    return [list(part) for part in np.array_split(np.asarray(flows), n) if len(part)]


class _Rounds:
    """Runs rounds of cases on the engine and reports overall progress."""

    def __init__(self, engine, problem: Problem, command: str, definition: dict, total: int,
                 progress: Callable[[StudyProgress], None] | None):
        self.engine, self.problem, self.command, self.definition = engine, problem, command, definition
        self.total = total
        self.done = self.reused = self.failed = 0
        self.computed = 0
        self.workers = 0
        self.progress = progress
        self.t0 = time.perf_counter()

    def add(self, n: int) -> None:
        self.total += n

    def run(self, cases: Sequence[Case], task) -> list[CaseResult]:
        base = (self.done, self.reused, self.failed)

        def say(p: StudyProgress) -> None:
            if self.progress is None:
                return
            elapsed = time.perf_counter() - self.t0
            done = base[0] + p.done
            rate = done / elapsed if elapsed > 0 else 0.0
            remaining = self.total - base[1] - p.reused - done
            self.progress(StudyProgress(self.total, base[1] + p.reused, done, base[2] + p.failed, p.running,
                                        elapsed, rate, remaining / rate if rate > 0 else float("nan"), p.last))

        self.engine.progress = say
        study = self.engine.run(self.problem, cases, task, command=self.command, definition=self.definition)
        self.workers = max(self.workers, study.workers)
        self.computed += study.n_computed
        self.done += study.n_computed
        self.reused += study.n_reused
        self.failed += sum(c.status not in ("ok", "unverified") for c in study.cases if not c.reused)
        return list(study.cases)


def run_envelope(problem: Problem, plan: EnvelopePlan, engine, *, task: Any, command: str = "",
                 parallel: int = 1, progress: Callable[[StudyProgress], None] | None = None) -> EnvelopeResult:
    """Compute the envelope's grid and headlines on ``engine`` (:class:`fcopt.studies.engine.StudyEngine`).

    Parameters
    ----------
    problem : the base problem.
    plan : the grid.
    engine : the studies engine (its store makes the envelope resumable).
    task : the point task (:class:`EnvelopePointTask`, or a stand-in with the same fields
        ``constant_only``, ``warm`` and ``second_start`` and the figures ``measuring_time_s``,
        ``best_constant_measuring_time_s``, ``kinematic_bound_s``).
    parallel : worker threads to keep busy: each chain is split into this many segments over
        the chains (each segment starts cold).
    progress : receives overall :class:`StudyProgress` snapshots.
    """
    t0 = time.perf_counter()
    chains = plan.chains()
    n_seg = max(1, math.ceil(parallel / len(chains)))
    segments = [(m, p, seg) for m, p in chains for seg in _segments(plan.flows_m3_per_h, n_seg)]
    rounds = _Rounds(engine, problem, command, {"envelope": plan.to_dict()},
                     len(chains) * len(plan.flows_m3_per_h), progress)
    points: list[EnvelopePoint] = []
    series: dict[str, dict] = {}   # point id -> stored arrays (the warm start of its neighbour)
    started_from: dict[str, float] = {}   # point id -> the flow of the neighbour it started from
    depth = max(len(seg) for _, _, seg in segments)
    for r in range(depth):
        cases, warm = [], {}
        for m, p, seg in segments:
            if r < len(seg):
                cases.append(point_case(plan, m, p, seg[r]))
                if r > 0:
                    prev = series.get(point_id(m, p, seg[r - 1]))
                    if prev:
                        warm[point_id(m, p, seg[r])] = prev
                        started_from[point_id(m, p, seg[r])] = seg[r - 1]
        for c in rounds.run(cases, _for_kind(task, "grid", warm)):
            over = dict(c.case.overrides)
            m, p, q = over[MEDIUM_KEY], over[PRESSURE_KEY], over[FLOW_KEY]
            series[point_id(m, p, q)] = c.series()
            points.append(EnvelopePoint(m, p, q, "grid", c))
    second = _second_starts(plan, chains, points, series, started_from, rounds, task)
    # ---- headlines: bracket on the grid, then bisection -----------------------------------------
    kinds = headline_kinds(task)
    brackets = {}
    for m, p in chains:
        chain_pts = sorted((pt for pt in points if pt.medium == m and pt.pressure_pa == p),
                           key=lambda pt: pt.flow_m3_per_h)
        for kind in kinds:
            brackets[(m, p, kind)] = _bracket(chain_pts, kind, plan.required_time_s)
    for _ in range(plan.bisection_steps):
        open_ = {k: b for k, b in brackets.items() if b[0] is not None and b[1] is not None}
        if not open_:
            break
        cases, warm, what = [], {}, []
        for (m, p, kind), (lo, hi) in open_.items():
            mid = 0.5 * (lo.flow_m3_per_h + hi.flow_m3_per_h)
            what.append((m, p, kind, mid))
            cases.append(point_case(plan, m, p, mid, kind=f"bisection-{kind}"))
            prev = series.get(point_id(m, p, lo.flow_m3_per_h))
            if prev:
                warm[point_id(m, p, mid)] = prev
        rounds.add(len(cases))
        results = []
        # the constant voltage's bisection needs no optimisation, the optimal one no robust stage:
        # each its own task (and case keys)
        for kind in kinds:
            idx = [i for i, w in enumerate(what) if w[2] == kind]
            if idx:
                out = rounds.run([cases[i] for i in idx], _for_kind(task, kind, warm))
                results += list(zip(idx, out, strict=True))
        for i, c in sorted(results, key=lambda t: t[0]):
            m, p, kind, mid = what[i]
            pt = EnvelopePoint(m, p, mid, f"bisection-{kind}", c)
            points.append(pt)
            stored = c.series()
            if stored:
                series[point_id(m, p, mid)] = stored
            lo, hi = brackets[(m, p, kind)]
            good = _VALUE[kind](pt) >= plan.required_time_s
            brackets[(m, p, kind)] = (pt, hi) if good else (lo, pt)
    headlines = []
    for (m, p, kind), (lo, hi) in brackets.items():
        gaps = _gaps(kind, lo, points, plan.required_time_s)
        headlines.append(Headline(m, p, kind, None if lo is None else lo.flow_m3_per_h,
                                  (None if lo is None else lo.flow_m3_per_h, None if hi is None else hi.flow_m3_per_h),
                                  _limit(kind, hi, plan, points, gaps), tuple(pt.flow_m3_per_h for pt in gaps)))
    robust = getattr(task, "robust", None)
    return EnvelopeResult(problem, plan, tuple(points), tuple(headlines), time.perf_counter() - t0,
                          rounds.workers, rounds.computed, rounds.reused, dict(getattr(task, "options", {}) or {}),
                          robust.to_dict() if robust is not None else None, tuple(second))


def _second_starts(plan: EnvelopePlan, chains, points: list[EnvelopePoint], series: dict[str, dict],
                   started_from: dict[str, float], rounds: "_Rounds", task) -> list[SecondStart]:
    """Solve each grid point whose optimisation failed again from its other solved neighbour.

    A continued solve converges from some starts and not from others (start-ups with valve
    reopenings most of all); the neighbour on the other side of the flow axis is a second,
    equally informed start. A point that then succeeds replaces its first attempt in
    ``points`` (in place) and its series joins ``series``, so the next failed point down (or
    up) the chain may start from it. Each point gets one second start; every one is returned.
    """
    out: list[SecondStart] = []
    tried: set[str] = set()
    flows = plan.flows_m3_per_h
    while True:
        at = {(pt.medium, pt.pressure_pa, pt.flow_m3_per_h): i for i, pt in enumerate(points) if pt.kind == "grid"}
        cases, warm, what = [], {}, []
        for m, p in chains:
            for j, q in enumerate(flows):
                pid = point_id(m, p, q)
                i = at.get((m, p, q))
                if i is None or pid in tried or points[i].case.status not in SECOND_START_STATUSES:
                    continue
                for nb in (j + 1, j - 1):       # the neighbour above first: the one below started it
                    if not 0 <= nb < len(flows) or flows[nb] == started_from.get(pid):
                        continue
                    k = at.get((m, p, flows[nb]))
                    stored = series.get(point_id(m, p, flows[nb]))
                    if k is not None and points[k].case.status == "ok" and stored:
                        tried.add(pid)
                        cases.append(point_case(plan, m, p, q, kind="second-start"))
                        warm[pid] = stored
                        what.append((i, flows[nb]))
                        break
        if not cases:
            return out
        rounds.add(len(cases))
        for (i, q_from), c in zip(what, rounds.run(cases, _for_kind(task, "second-start", warm)), strict=True):
            first = points[i]
            out.append(SecondStart(first.medium, first.pressure_pa, first.flow_m3_per_h, first.case.status,
                                   first.case.message.splitlines()[0] if first.case.message else "", q_from,
                                   c.status, c.message.splitlines()[0] if c.message else ""))
            if c.status == "ok":
                pid = point_id(first.medium, first.pressure_pa, first.flow_m3_per_h)
                points[i] = EnvelopePoint(first.medium, first.pressure_pa, first.flow_m3_per_h, "grid", c)
                series[pid] = c.series()
                started_from[pid] = q_from


def headline_kinds(task) -> tuple[str, ...]:
    """The headlines of a task: constant and optimal, and robust with a robust stage."""
    return ("constant", "optimal", "robust") if getattr(task, "robust", None) is not None else ("constant", "optimal")


def _for_kind(task, kind: str, warm):
    """The task of a round: the grid (everything), or the bisection of one headline (only what it needs)."""
    changes: dict[str, Any] = {"warm": warm, "constant_only": kind == "constant"}
    if getattr(task, "robust", None) is not None:
        changes["robust_stage"] = kind in ("grid", "second-start", "robust")
    if kind == "second-start":
        changes["second_start"] = True
    return replace(task, **changes)


def _optimal_time(pt: EnvelopePoint) -> float:
    # only a verified optimum counts for the headline
    return pt.measuring_time_s if pt.case.status == "ok" else 0.0


def _robust_p5(pt: EnvelopePoint) -> float:
    # only a verified nominal optimum with a verified robust profile counts: its p5 by position
    if pt.case.status != "ok" or pt.case.figure("robust_status", "") != "ok":
        return 0.0
    v = pt.case.figure("robust_p5_s")
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else 0.0


_VALUE: dict[str, Callable[[EnvelopePoint], float]] = {
    "constant": lambda pt: pt.constant_time_s, "optimal": _optimal_time, "robust": _robust_p5}


def _bracket(chain_pts: Sequence[EnvelopePoint], kind: str, t_req: float):
    """(highest grid point meeting T_req, the next one not) of a chain; None where missing.

    The highest point meeting T_req above which the grid does not: (None, first) if the lowest
    flow already misses it, (last, None) if every point meets it.
    """
    value = _VALUE[kind]
    good = [value(pt) >= t_req for pt in chain_pts]
    if not any(good):
        return None, chain_pts[0]
    k = max(i for i, g in enumerate(good) if g)
    return chain_pts[k], (chain_pts[k + 1] if k + 1 < len(chain_pts) else None)


def _gaps(kind: str, lo: EnvelopePoint | None, points: Sequence[EnvelopePoint], t_req: float) -> list[EnvelopePoint]:
    """The chain's points below the headline's max flow that do not give ``t_req``, by flow.

    The headline is the highest flow that gives T_req; an optimisation that failed (or a point
    short of T_req) below it is a hole in that range, and a metrologist must not read over it.
    """
    if lo is None:
        return []
    value = _VALUE[kind]
    own = ("grid", f"bisection-{kind}")
    return sorted((pt for pt in points if pt.medium == lo.medium and pt.pressure_pa == lo.pressure_pa
                   and pt.kind in own and pt.flow_m3_per_h < lo.flow_m3_per_h and not value(pt) >= t_req),
                  key=lambda pt: pt.flow_m3_per_h)


def _limit(kind: str, hi: EnvelopePoint | None, plan: EnvelopePlan, points: Sequence[EnvelopePoint],
           gaps: Sequence[EnvelopePoint] = ()) -> str:
    """What ends the usable range, read at the point just above it (and, if that is not a
    physical limit, the first physical one further up), and the holes below it (``gaps``)."""
    t_req = plan.required_time_s
    if hi is None and gaps:     # "every flow up to the top gives T_req" would read over the holes
        text = f"not reached: the top of the grid, {plan.flows_m3_per_h[-1]:g} m3/h, gives >= {t_req:g} s"
    else:
        text = _limit_at(kind, hi, plan, points)
    if hi is not None and not text.startswith("physical"):
        above = sorted((pt for pt in points if pt.medium == hi.medium and pt.pressure_pa == hi.pressure_pa
                        and pt.flow_m3_per_h > hi.flow_m3_per_h and pt.case.status == "infeasible"
                        and "physical" in pt.case.message), key=lambda pt: pt.flow_m3_per_h)
        if above:
            text += f"; the motor cannot follow the gas from {above[0].flow_m3_per_h:.4g} m3/h on (physical)"
    if gaps:
        text += ("; below it " + ", ".join(f"{pt.flow_m3_per_h:.4g} m3/h ({pt.case.status})" for pt in gaps)
                 + f" did not give >= {t_req:g} s")
    return text


def _limit_at(kind: str, hi: EnvelopePoint | None, plan: EnvelopePlan, points: Sequence[EnvelopePoint]) -> str:
    t_req = plan.required_time_s
    if hi is None:
        return f"not reached: every flow up to {plan.flows_m3_per_h[-1]:g} m3/h gives >= {t_req:g} s"
    q = hi.flow_m3_per_h
    # the optimisation's figures at (or next to) the failing flow
    ref = hi
    if kind == "constant" or hi.case.status not in ("ok", "unverified", "infeasible"):
        near = [pt for pt in points if pt.medium == hi.medium and pt.pressure_pa == hi.pressure_pa
                and not pt.kind.startswith("bisection-constant") and pt.flow_m3_per_h >= q]
        if near:
            ref = min(near, key=lambda pt: pt.flow_m3_per_h)
    bound = float(ref.case.figure("kinematic_bound_s"))
    where = f"at {q:.4g} m3/h"
    if ref.case.status == "infeasible" and "physical" in ref.case.message:
        return ref.case.message.split(": infeasible: ", 1)[-1].splitlines()[0][:400] + f" ({where})"
    if math.isfinite(bound) and 0 < bound < t_req:
        return (f"physical (motor thrust and stroke) {where}: even full thrust from release reaches the gas velocity "
                f"so late that only {bound:.3f} s of stroke remain (kinematic bound < {t_req:g} s)")
    if kind == "robust":
        return _robust_limit(hi, where)
    if kind == "optimal":
        if hi.case.status == "infeasible":
            return f"infeasible {where}: {hi.case.message.splitlines()[0][:400]}"
        if hi.case.status in ("unverified", "failed"):
            return f"{hi.case.status} {where}: {hi.case.message.splitlines()[0][:300]}"
        reason = str(hi.case.figure("window_end_reason", ""))
        if reason == "end of measurement position":
            return (f"stroke and start-up {where}: the optimised window runs to the end of the measuring stroke "
                    f"({hi.measuring_time_s:.3f} s); settling the gas columns in the band after the start-up takes "
                    f"stroke that full thrust alone would not (kinematic bound {bound:.3f} s)")
        return (f"dp band {where}: the optimum holds {hi.measuring_time_s:.3f} s (window ended by: {reason}) while "
                f"the kinematic bound allows {bound:.3f} s: the gas dynamics, not thrust or stroke, limit")
    if not math.isfinite(hi.constant_time_s):     # a case that failed before it had any figures
        first = hi.case.message.splitlines()[0][:300] if hi.case.message else "no figures stored"
        return f"{hi.case.status} {where}: {first}"
    t_opt = ref.measuring_time_s if ref.kind != "bisection-constant" else float("nan")
    extra = (f"; the optimised profile gives {t_opt:.3f} s at {ref.flow_m3_per_h:.4g} m3/h"
             if math.isfinite(t_opt) else "")
    return (f"constant voltage {where}: the best constant voltage holds {hi.constant_time_s:.3f} s "
            f"(kinematic bound {bound:.3f} s){extra}: the profile, not the rig, limits")


def _robust_limit(hi: EnvelopePoint, where: str) -> str:
    if hi.case.status != "ok":
        return f"nominal optimum {hi.case.status} {where}: {hi.case.message.splitlines()[0][:300] if hi.case.message else ''}"
    status = str(hi.case.figure("robust_status", ""))
    if status != "ok":
        msg = str(hi.case.figure("robust_message", "")).splitlines()
        return f"robust profile {status or 'not computed'} {where}: {msg[0][:300] if msg else ''}"

    def num(name: str) -> str:
        v = hi.case.figure(name)
        return f"{v:.3f} s" if isinstance(v, (int, float)) and math.isfinite(v) else "-"

    return (f"spread of the rig {where}: the robust profile keeps {num('robust_p5_s')} at the 5th percentile of the "
            f"drawn rigs ({num('robust_measuring_time_s')} on the nominal rig; the nominal optimum's p5 "
            f"{num('nominal_p5_s')}, the best constant voltage's {num('best_constant_p5_s')})")


__all__ = ["BISECTION_STEPS", "EnvelopePlan", "EnvelopePoint", "EnvelopePointTask", "EnvelopeResult", "Headline",
           "SECOND_START_STATUSES", "SecondStart",
           "make_plan", "point_case", "point_id", "read_envelope", "run_envelope", "write_envelope"]
