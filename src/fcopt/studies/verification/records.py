"""What a verification study records: the figures of each run, its verdicts, the study itself."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from fcopt.errors import InputError
from fcopt.results import json_safe
from fcopt.studies.verification.runner import RunOutcome
from fcopt.simulate.series import (max_acceleration, mean_over, series_difference, settling_time,
                                               time_to_reach)

#: The start-up is timed to this fraction of the gas velocity: reached while the inverter's
#: current limit still caps the thrust on the prototype at every voltage of Fig. 6.
START_UP_FRACTION = 0.5


@dataclass(frozen=True)
class RunFigures:
    """The figures of one simulation in a study (nan where a figure does not apply).

    Attributes
    ----------
    label : what was varied, readable ("rtol 1e-06", "16 cells", "1.95 V").
    value : the varied setting as a number (nan for named cases).
    measuring_time_s, window_start_s, window_end_s : the valid measuring window.
    window_limited_by : the condition that bounds the window (see
        :class:`fcopt.simulate.MeasuringWindow`); leak_fraction_window : leaked over swept volume.
    peak_velocity_m_per_s : largest piston velocity of the run.
    end_velocity_m_per_s : piston velocity at the end of the run (the end of the stroke, where
        every run of a study is at the same position, or the end of the simulated time).
    max_acceleration_m_per_s2 : largest dv/dt between output samples.
    start_up_time_s : time from release until the piston first reaches half the gas velocity.
    start_up_acceleration_m_per_s2 : the mean acceleration over that time (half the gas
        velocity, less the initial velocity, over ``start_up_time_s``).
    end_thrust_n : the motor's thrust at the end of the run.
    thrust_limited_at_end : the thrust at the end is within one smoothing width of the
        inverter's limit (eq. 16 asks for more than the inverter gives).
    thrust_limited_at_start_up : at the end of the start-up the thrust is the limit times the
        inverter's ramp (within one smoothing width): the start-up does not depend on the voltage.
    mean_dp_pa : mean dp over the study's dp window (flow study).
    stop_time_s, stop_reason : how the run ended.
    n_steps : integrator steps; wall_time_s : wall time of the simulation.
    measuring_time_change : (T - T_ref) / T_ref against the study's reference run.
    max_dv_m_per_s, rms_dv_m_per_s, max_ddp_pa, rms_ddp_pa : differences of the v and dp
        series to the reference run (over the study's comparison interval).
    max_ddp_transient_pa : largest dp difference to the reference over the start-up transient
        (grid study).
    settling_time_s : time after which |v - v_ref| stays below the study's bound.
    valve_opened : the check valve opened during the dp window (flow study).
    error : why the run failed ("" if it did not).
    """

    label: str
    value: float
    measuring_time_s: float = float("nan")
    window_start_s: float = float("nan")
    window_end_s: float = float("nan")
    window_limited_by: str = ""
    leak_fraction_window: float = float("nan")
    peak_velocity_m_per_s: float = float("nan")
    end_velocity_m_per_s: float = float("nan")
    max_acceleration_m_per_s2: float = float("nan")
    start_up_time_s: float = float("nan")
    start_up_acceleration_m_per_s2: float = float("nan")
    end_thrust_n: float = float("nan")
    thrust_limited_at_end: bool = False
    thrust_limited_at_start_up: bool = False
    mean_dp_pa: float = float("nan")
    stop_time_s: float = float("nan")
    stop_reason: str = ""
    n_steps: int = 0
    wall_time_s: float = float("nan")
    measuring_time_change: float = float("nan")
    max_dv_m_per_s: float = float("nan")
    rms_dv_m_per_s: float = float("nan")
    max_ddp_pa: float = float("nan")
    rms_ddp_pa: float = float("nan")
    max_ddp_transient_pa: float = float("nan")
    settling_time_s: float = float("nan")
    valve_opened: bool = False
    error: str = ""

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return json_safe(dict(self.__dict__))


def figures_of(run: RunOutcome, value: float, *, dp_window_s: tuple[float, float] | None = None,
               max_force_n: float = float("nan"), force_width_n: float = 0.0) -> RunFigures:
    """Figures of a run, or of a failure; ``max_force_n`` and ``force_width_n`` judge the end thrust."""
    if not run.ok:
        return RunFigures(label=run.label, value=value, error=run.error)
    tr = run.trajectory
    w = run.window
    mean_dp, opened = float("nan"), False
    if dp_window_s is not None:
        mean_dp = mean_over(tr, "dp_pa", dp_window_s)
        t = np.asarray(tr.t_s)
        inside = (t >= dp_window_s[0]) & (t <= dp_window_s[1])
        opened = bool(np.any(np.asarray(tr["valve_target"])[inside] > 0.5))
    v = np.asarray(tr["v_m_per_s"])
    t_up = time_to_reach(tr, START_UP_FRACTION)
    v_up = START_UP_FRACTION * float(tr["gas_velocity_m_per_s"][0])
    a_up = (v_up - float(v[0])) / t_up if math.isfinite(t_up) and t_up > 0 else float("nan")
    force = np.asarray(tr["motor_force_n"], dtype=float)
    thrust = float(force[-1])
    limited = math.isfinite(max_force_n) and abs(thrust) >= max_force_n - force_width_n
    limited_up = False
    if math.isfinite(max_force_n) and math.isfinite(t_up):
        t = np.asarray(tr.t_s, dtype=float)
        ramp = float(np.interp(t_up, t, np.asarray(tr["ramp_fraction"], dtype=float)))
        limited_up = abs(float(np.interp(t_up, t, force)) - ramp * max_force_n) <= force_width_n
    stats = tr.stats
    return RunFigures(label=run.label, value=float(value), measuring_time_s=w.duration_s, window_start_s=w.start_s,
                      window_end_s=w.end_s, window_limited_by=w.window_limited_by,
                      leak_fraction_window=w.leak_fraction_window, peak_velocity_m_per_s=float(np.max(v)),
                      end_velocity_m_per_s=float(v[-1]),
                      max_acceleration_m_per_s2=max_acceleration(tr), start_up_time_s=t_up,
                      start_up_acceleration_m_per_s2=a_up, end_thrust_n=thrust, thrust_limited_at_end=limited,
                      thrust_limited_at_start_up=limited_up,
                      mean_dp_pa=mean_dp, stop_time_s=float(tr.stop_time_s), stop_reason=tr.stop_reason,
                      n_steps=int(stats.get("n_steps", 0)), wall_time_s=float(stats.get("wall_time_s", np.nan)),
                      valve_opened=opened)


def compared(fig: RunFigures, run: RunOutcome, ref: RunOutcome, *, t_from_s: float = 0.0,
             settle_bound: float | None = None) -> RunFigures:
    """``fig`` with its differences to the reference run filled in (unchanged if either failed)."""
    if not run.ok or not ref.ok:
        return fig
    dv = series_difference(ref.trajectory, run.trajectory, "v_m_per_s", t_from_s=t_from_s)
    ddp = series_difference(ref.trajectory, run.trajectory, "dp_pa", t_from_s=t_from_s)
    t_ref = ref.window.duration_s
    change = (fig.measuring_time_s - t_ref) / t_ref if t_ref > 0 else float("nan")
    settle = (settling_time(ref.trajectory, run.trajectory, "v_m_per_s", settle_bound)
              if settle_bound is not None else float("nan"))
    return replace(fig, measuring_time_change=change, max_dv_m_per_s=dv.max_abs, rms_dv_m_per_s=dv.rms,
                   max_ddp_pa=ddp.max_abs, rms_ddp_pa=ddp.rms, settling_time_s=settle)


@dataclass(frozen=True)
class Check:
    """One verdict: ``value`` compared with ``limit`` as the statement says.

    Attributes
    ----------
    study : key of the study it belongs to.
    name : short name, printed when it fails ("tolerance: rtol 1e-06 vs 1e-09").
    statement : the criterion in words, with its justification.
    value, limit : the measured figure and the bound it is held to.
    passed : whether it holds (a failed run makes every check that needs it fail).
    """

    study: str
    name: str
    statement: str
    value: float
    limit: float
    passed: bool

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return json_safe(dict(self.__dict__))


def make_check(study: str, name: str, statement: str, value: float, limit: float, holds: bool) -> Check:
    """A :class:`Check`; it fails whenever ``value`` is not finite (a failed run, a missing figure)."""
    return Check(study=study, name=f"{study}: {name}", statement=statement, value=float(value), limit=float(limit),
                 passed=bool(holds) and math.isfinite(value))


@dataclass(frozen=True)
class Study:
    """The runs of one study and its verdicts.

    Attributes
    ----------
    key : identifier ("tolerance", "grid", ...); title : heading for reports.
    parameter : what was varied, with its unit.
    runs : figures of every run, in the order of the varied values.
    reference : label of the run the others are compared with ("" if none).
    checks : the verdicts (empty for a purely informative study).
    notes : definitions and settings, one sentence each.
    outcomes : the runs themselves (trajectories for plots), in the order of ``runs``.
    """

    key: str
    title: str
    parameter: str
    runs: tuple[RunFigures, ...]
    reference: str
    checks: tuple[Check, ...]
    notes: tuple[str, ...] = ()
    outcomes: tuple[RunOutcome, ...] = field(default=(), repr=False, compare=False)

    @property
    def passed(self) -> bool:
        """True if every check holds."""
        return all(c.passed for c in self.checks)

    def run(self, label: str) -> RunFigures:
        """Figures of the run with this label."""
        for r in self.runs:
            if r.label == label:
                return r
        raise InputError(f"study {self.key}: no run labelled {label!r}; runs: {', '.join(r.label for r in self.runs)}")

    def outcome(self, label: str) -> RunOutcome:
        """The run with this label."""
        for o in self.outcomes:
            if o.label == label:
                return o
        raise InputError(f"study {self.key}: no run labelled {label!r}")

    def to_dict(self) -> dict:
        """JSON-safe summary (without the trajectories)."""
        return {"key": self.key, "title": self.title, "parameter": self.parameter, "reference": self.reference,
                "passed": self.passed, "notes": list(self.notes), "runs": [r.to_dict() for r in self.runs],
                "checks": [c.to_dict() for c in self.checks]}


__all__ = ["Check", "RunFigures", "START_UP_FRACTION", "Study", "compared", "figures_of", "make_check"]
