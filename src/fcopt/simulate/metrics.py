"""The valid measuring window of a run and the figures a metrologist quotes with it.

A calibration compares the gas that passed the meter with the volume the piston swept. That
holds only while

* |dp| <= ``dp_max_pa`` (the paper's band),
* the check valve is shut: its flow <= ``max_valve_flow_fraction`` of the nominal mass flow
  (no gas bypasses the piston),
* the piston moves forward, has passed ``start_position_m`` and is before the
  end-of-measurement position,

sample by sample, and, over the window as a whole,

* the meter sees a steady flow: max |Q - mean Q| <= ``meter_flow_tolerance`` x mean Q,
* the leak past the piston stays a small correction: |leaked volume| <= ``max_leak_fraction`` x
  the volume the piston swept.

The window is the longest interval that meets all of them. Edges set by a sample-wise condition
are located by linear interpolation between output samples; edges set by a condition on the
whole window lie on output samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

#: Sample-wise conditions, as (name, kind): the indicator must be >= 0, or > 0 for "strict".
_POINTWISE = (
    ("dp above band", "ge"),
    ("dp below band", "ge"),
    ("end of measurement position", "ge"),
    ("piston stopped", "gt"),
    ("check valve open", "ge"),
    ("before start position", "ge"),
)

#: Above this many candidate starts in one run of valid samples, starts are searched on a
#: decimated set first and then at full resolution around the best one; the longest window is
#: then found to within one decimation step of its start wherever else it could begin.
_FULL_SEARCH_SAMPLES = 300


@dataclass(frozen=True)
class WindowCriteria:
    """What makes a sample, and a window, valid for a calibration (``[limits]`` of a problem).

    Attributes
    ----------
    dp_max_pa : band half-width.
    end_position_m : the end-of-measurement position.
    start_position_m : the trigger position the piston must have passed (0: none).
    max_valve_flow_fraction : largest check-valve flow over the nominal mass flow.
    meter_flow_tolerance : largest relative deviation of the meter flow from its window mean.
    max_leak_fraction : largest |leaked volume| over the swept volume.
    nominal_mass_flow_kg_per_s : the nominal mass flow (scales the valve flow).
    piston_area_m2 : bore area (swept volume = area x travel).
    """

    dp_max_pa: float
    end_position_m: float
    start_position_m: float = 0.0
    max_valve_flow_fraction: float = 1.0
    meter_flow_tolerance: float = 1.0
    max_leak_fraction: float = 1.0
    nominal_mass_flow_kg_per_s: float = 1.0
    piston_area_m2: float = 1.0

    @classmethod
    def from_problem(cls, problem, nominal_mass_flow_kg_per_s: float) -> "WindowCriteria":
        """The criteria of a problem's ``[limits]`` and geometry."""
        lim = problem.limits
        return cls(dp_max_pa=lim.dp_max_pa, end_position_m=problem.cylinder.end_of_measurement_m,
                   start_position_m=lim.start_position_m, max_valve_flow_fraction=lim.max_valve_flow_fraction,
                   meter_flow_tolerance=lim.meter_flow_tolerance, max_leak_fraction=lim.max_leak_fraction,
                   nominal_mass_flow_kg_per_s=float(nominal_mass_flow_kg_per_s),
                   piston_area_m2=math.pi / 4.0 * problem.cylinder.diameter_m ** 2)

    @property
    def is_bare_band(self) -> bool:
        """True when only the dp band and the positions count (the loosest keys)."""
        return (self.max_valve_flow_fraction >= 1.0 and self.meter_flow_tolerance >= 1.0
                and self.max_leak_fraction >= 1.0)


@dataclass(frozen=True)
class MeasuringWindow:
    """The longest interval in which a calibration is valid, and how it is won.

    Attributes
    ----------
    duration_s : the measuring time (0 if no sample is valid).
    start_s, end_s : its edges (nan if empty).
    start_position_m, end_position_m : piston positions at the edges.
    start_reason : the condition that opened it (the last to become true, or a whole-window
        condition that moved the start).
    end_reason : the condition that ended it: "dp above band", "dp below band",
        "end of measurement position", "piston stopped", "check valve open", "meter flow swing",
        "leak budget" or "end of run".
    window_limited_by : the condition that bounds the window's length: a whole-window
        condition when one is active, else ``end_reason``.
    max_abs_dp_pa : largest |dp| on the output samples inside the window.
    mean_dp_window_pa, rms_dp_window_pa : time-weighted mean and rms of dp over the window.
    mean_velocity_m_per_s : swept length over duration.
    start_velocity_ratio : piston velocity over the gas velocity at the window start.
    leak_fraction_window : leaked volume (signed, volume 1 -> 2 positive) over swept volume.
    max_valve_flow_fraction_window : largest check-valve flow over the nominal mass flow.
    meter_flow_swing_window : max |Q_meter - mean| / mean over the window.
    mean_meter_flow_m3_per_h : the meter's mean volume flow over the window.
    """

    duration_s: float
    start_s: float
    end_s: float
    start_position_m: float
    end_position_m: float
    start_reason: str
    end_reason: str
    window_limited_by: str
    max_abs_dp_pa: float
    mean_dp_window_pa: float
    rms_dp_window_pa: float
    mean_velocity_m_per_s: float
    start_velocity_ratio: float
    leak_fraction_window: float
    max_valve_flow_fraction_window: float
    meter_flow_swing_window: float
    mean_meter_flow_m3_per_h: float

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in self.__dict__.items()}

    def validity(self) -> dict:
        """The figures that show how the window is won (also at the top level of summaries)."""
        keys = ("leak_fraction_window", "max_valve_flow_fraction_window", "meter_flow_swing_window",
                "mean_dp_window_pa", "rms_dp_window_pa", "start_velocity_ratio", "window_limited_by")
        d = self.to_dict()
        return {k: d[k] for k in keys}

    def describe(self) -> str:
        """The window's validity figures in one line."""
        if self.duration_s <= 0:
            return f"no valid window ({self.end_reason})"
        return (f"leak {100 * self.leak_fraction_window:+.3f} %, valve {self.max_valve_flow_fraction_window:.1e}, "
                f"meter swing {100 * self.meter_flow_swing_window:.2f} %, dp mean {self.mean_dp_window_pa:+.1f} Pa "
                f"rms {self.rms_dp_window_pa:.1f} Pa, start v/v_gas {self.start_velocity_ratio:.3f}, "
                f"limited by {self.window_limited_by}")


_EMPTY_FLOATS = dict(start_s=float("nan"), end_s=float("nan"), start_position_m=float("nan"),
                     end_position_m=float("nan"), max_abs_dp_pa=float("nan"), mean_dp_window_pa=float("nan"),
                     rms_dp_window_pa=float("nan"), mean_velocity_m_per_s=float("nan"),
                     start_velocity_ratio=float("nan"), leak_fraction_window=float("nan"),
                     max_valve_flow_fraction_window=float("nan"), meter_flow_swing_window=float("nan"),
                     mean_meter_flow_m3_per_h=float("nan"))


def _crossing(t0, t1, g0, g1) -> float:
    """Zero of the linear interpolant of g between (t0, g0) and (t1, g1)."""
    if g1 == g0:
        return float(t1)
    return float(t0 + (t1 - t0) * g0 / (g0 - g1))


def _series(samples: Mapping[str, np.ndarray], name: str, n: int, needed: bool, default: float) -> np.ndarray:
    if name in samples:
        values = np.asarray(samples[name], dtype=float)
        if values.shape != (n,):
            raise ValueError(f"measuring_window: series {name!r} has shape {values.shape}, expected ({n},)")
        return values
    if needed:
        raise ValueError(f"measuring_window: the criteria need the series {name!r}")
    return np.full(n, default)


def _cumulative(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Trapezoidal running integral of y over t (repeated times add nothing)."""
    out = np.zeros_like(t)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


class _Run:
    """Prefix sums and the window conditions on one run of valid samples."""

    def __init__(self, t, s, meter, leak, crit: WindowCriteria):
        self.t, self.s, self.meter = t, s, meter
        self.crit = crit
        self.q_int = _cumulative(t, meter)
        self.leak_int = _cumulative(t, leak)

    def feasible_ends(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For a start at sample i: which ends j >= i are feasible, with swing and leak fraction."""
        t, crit = self.t, self.crit
        dt = t[i:] - t[i]
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(dt > 0, (self.q_int[i:] - self.q_int[i]) / dt, self.meter[i])
            q = self.meter[i:]
            hi = np.maximum.accumulate(q)
            lo = np.minimum.accumulate(q)
            swing = np.maximum(hi - mean, mean - lo) / np.abs(mean)
            swept = crit.piston_area_m2 * (self.s[i:] - self.s[i])
            leak = np.where(swept > 0, (self.leak_int[i:] - self.leak_int[i]) / swept, 0.0)
        ok = np.ones(dt.size, dtype=bool)
        if crit.meter_flow_tolerance < 1.0:
            ok &= swing <= crit.meter_flow_tolerance
        if crit.max_leak_fraction < 1.0:
            ok &= np.abs(leak) <= crit.max_leak_fraction
        return ok, swing, leak

    def longest_from(self, i: int) -> tuple[float, int]:
        """Duration and end sample of the longest feasible window starting at sample i."""
        ok, _, _ = self.feasible_ends(i)
        js = np.nonzero(ok)[0]
        if js.size == 0:
            return -1.0, i
        j = i + int(js[-1])
        return float(self.t[j] - self.t[i]), j


def measuring_window(samples: Mapping[str, np.ndarray], criteria: WindowCriteria) -> MeasuringWindow:
    """The longest valid measuring window of one run (see the module docstring).

    Parameters
    ----------
    samples : series of the run by output name: ``t_s`` (non-decreasing; repeated times at
        events are allowed), ``dp_pa``, ``s_m``, ``v_m_per_s``; and, when the criteria use them,
        ``valve_kg_per_s``, ``meter_flow_m3_per_h``, ``leak_m3_per_s``; ``gas_velocity_m_per_s``
        for the start-velocity ratio (optional).
    criteria : what counts as valid.
    """
    crit = criteria
    t = np.asarray(samples["t_s"], dtype=float)
    n = t.size
    dp = _series(samples, "dp_pa", n, True, 0.0)
    s = _series(samples, "s_m", n, True, 0.0)
    v = _series(samples, "v_m_per_s", n, True, 0.0)
    valve = _series(samples, "valve_kg_per_s", n, crit.max_valve_flow_fraction < 1.0, 0.0)
    meter = _series(samples, "meter_flow_m3_per_h", n, crit.meter_flow_tolerance < 1.0, 1.0)
    leak = _series(samples, "leak_m3_per_s", n, crit.max_leak_fraction < 1.0, 0.0)
    v_gas = _series(samples, "gas_velocity_m_per_s", n, False, float("nan"))
    valve_fraction = valve / crit.nominal_mass_flow_kg_per_s
    indicators = {
        "dp above band": crit.dp_max_pa - dp,
        "dp below band": dp + crit.dp_max_pa,
        "end of measurement position": crit.end_position_m - s,
        "piston stopped": v,
        "check valve open": (crit.max_valve_flow_fraction - valve_fraction if crit.max_valve_flow_fraction < 1.0
                             else np.ones(n)),
        "before start position": s - crit.start_position_m,
    }

    def holds(name, kind, idx):
        g = indicators[name][idx]
        return g > 0 if kind == "gt" else g >= 0

    ok = np.ones(n, dtype=bool)
    for name, kind in _POINTWISE:
        ok &= holds(name, kind, slice(None))
    if not ok.any():
        return MeasuringWindow(duration_s=0.0, start_reason="", end_reason="never valid", window_limited_by="never valid",
                               **_EMPTY_FLOATS)
    edges = np.diff(np.concatenate([[0], ok.astype(int), [0]]))
    starts = np.nonzero(edges == 1)[0]
    ends = np.nonzero(edges == -1)[0] - 1
    best = None
    for ka, kb in zip(starts, ends, strict=True):
        # interpolated edges of the run; the run's own samples lie between them
        if ka == 0:
            t_a, reason_a = t[0], "start of run"
        else:
            failing = [(_crossing(t[ka - 1], t[ka], indicators[nm][ka - 1], indicators[nm][ka]), nm)
                       for nm, kind in _POINTWISE if not holds(nm, kind, ka - 1)]
            t_a, reason_a = max(failing)
        if kb == n - 1:
            t_b, reason_b = t[-1], "end of run"
        else:
            failing = [(_crossing(t[kb], t[kb + 1], indicators[nm][kb], indicators[nm][kb + 1]), nm)
                       for nm, kind in _POINTWISE if not holds(nm, kind, kb + 1)]
            t_b, reason_b = min(failing)
        if best is not None and t_b - t_a <= best[0]:
            continue
        # the run with its interpolated edges as extra samples
        idx = np.arange(ka, kb + 1)
        tt = np.r_[t_a, t[idx], t_b]
        ss = np.r_[np.interp(t_a, t, s), s[idx], np.interp(t_b, t, s)]
        qq = np.r_[np.interp(t_a, t, meter), meter[idx], np.interp(t_b, t, meter)]
        ll = np.r_[np.interp(t_a, t, leak), leak[idx], np.interp(t_b, t, leak)]
        run = _Run(tt, ss, qq, ll, crit)
        m = tt.size
        if crit.meter_flow_tolerance >= 1.0 and crit.max_leak_fraction >= 1.0:
            i, j = 0, m - 1
        else:
            i, j = _longest_feasible(run, best[0] if best is not None else 0.0)
            if i < 0:
                continue
        duration = tt[j] - tt[i]
        if best is None or duration > best[0]:
            _, swing, lk = run.feasible_ends(i)
            start_reason = reason_a if i == 0 else _broken_by(run, i - 1, j, crit)
            end_reason = reason_b if j == m - 1 else _broken_by(run, i, j + 1, crit)
            best = (duration, i, j, run, start_reason, end_reason, float(swing[j - i]), float(lk[j - i]))
    if best is None:
        return MeasuringWindow(duration_s=0.0, start_reason="", end_reason="never valid",
                               window_limited_by="meter flow swing or leak budget", **_EMPTY_FLOATS)
    duration, i, j, run, start_reason, end_reason, swing, leak_frac = best
    t_start, t_end = float(run.t[i]), float(run.t[j])
    inside = (t >= t_start) & (t <= t_end)
    # time-weighted dp statistics on the window's own samples plus its edges
    tw = np.r_[t_start, t[inside], t_end]
    dpw = np.r_[np.interp(t_start, t, dp), dp[inside], np.interp(t_end, t, dp)]
    span = max(t_end - t_start, 1e-300)
    mean_dp = float(_cumulative(tw, dpw)[-1] / span) if duration > 0 else float(dpw[0])
    rms_dp = float(math.sqrt(max(_cumulative(tw, dpw ** 2)[-1] / span, 0.0))) if duration > 0 else abs(float(dpw[0]))
    mean_q = float((run.q_int[j] - run.q_int[i]) / span) if duration > 0 else float(run.meter[i])
    active = []
    if crit.meter_flow_tolerance < 1.0 and swing >= 0.999 * crit.meter_flow_tolerance:
        active.append("meter flow swing")
    if crit.max_leak_fraction < 1.0 and abs(leak_frac) >= 0.999 * crit.max_leak_fraction:
        active.append("leak budget")
    v_start = float(np.interp(t_start, t, v))
    vg = float(np.interp(t_start, t, v_gas)) if np.all(np.isfinite(v_gas)) else float("nan")
    s_start, s_end = float(run.s[i]), float(run.s[j])
    return MeasuringWindow(
        duration_s=float(duration), start_s=t_start, end_s=t_end, start_position_m=s_start, end_position_m=s_end,
        start_reason=start_reason, end_reason=end_reason,
        window_limited_by=", ".join(active) if active else end_reason,
        max_abs_dp_pa=float(np.max(np.abs(dpw))), mean_dp_window_pa=mean_dp, rms_dp_window_pa=rms_dp,
        mean_velocity_m_per_s=float((s_end - s_start) / duration) if duration > 0 else float("nan"),
        start_velocity_ratio=v_start / vg if np.isfinite(vg) and vg != 0 else float("nan"),
        leak_fraction_window=leak_frac,
        max_valve_flow_fraction_window=float(np.max(valve_fraction[inside])) if inside.any()
        else float(np.interp(t_start, t, valve_fraction)),
        meter_flow_swing_window=swing, mean_meter_flow_m3_per_h=mean_q)


def _longest_feasible(run: _Run, to_beat: float) -> tuple[int, int]:
    """Start and end samples of the run's longest window meeting the whole-window conditions.

    Starts are tried on a decimated set (at most ``_FULL_SEARCH_SAMPLES``), then at every
    sample around the best one; a start that cannot beat the best so far is skipped.
    """
    t = run.t
    m = t.size
    stride = max(1, m // _FULL_SEARCH_SAMPLES)
    best_i, best_j, best_d = -1, -1, max(to_beat, -1.0) if to_beat > 0 else -1.0

    def consider(indices):
        nonlocal best_i, best_j, best_d
        for i in indices:
            if t[-1] - t[i] <= best_d:
                continue
            d, j = run.longest_from(i)
            if d > best_d:
                best_i, best_j, best_d = i, j, d

    consider(range(0, m, stride))
    if stride > 1 and best_i >= 0:
        consider(range(max(0, best_i - stride), min(m, best_i + stride + 1)))
    return best_i, best_j


def _broken_by(run: _Run, i: int, j: int, crit: WindowCriteria) -> str:
    """The whole-window condition that the window from sample i to j (one sample more) breaks."""
    _, swing, leak = run.feasible_ends(i)
    k = j - i
    reasons = []
    if crit.meter_flow_tolerance < 1.0 and swing[k] > crit.meter_flow_tolerance:
        reasons.append("meter flow swing")
    if crit.max_leak_fraction < 1.0 and abs(leak[k]) > crit.max_leak_fraction:
        reasons.append("leak budget")
    return ", ".join(reasons) or "meter flow swing or leak budget"
