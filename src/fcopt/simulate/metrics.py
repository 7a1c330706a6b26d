"""The measuring time of a run and the figures a metrologist quotes with it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MeasuringWindow:
    """The longest interval in which a calibration is valid.

    Valid means: |dp| <= dp_max, the piston moving forward (v > 0) and before the
    end-of-measurement position. Edges are located by linear interpolation of the condition
    that changes there between output samples.

    Attributes
    ----------
    duration_s : the measuring time (0 if the band is never held).
    start_s, end_s : its edges (nan if empty).
    start_position_m, end_position_m : piston positions at the edges.
    end_reason : which condition ended it: "dp above band", "dp below band",
        "end of measurement position", "piston stopped" or "end of run".
    max_abs_dp_pa : largest |dp| on the output samples inside the window.
    mean_velocity_m_per_s : swept length over duration.
    """

    duration_s: float
    start_s: float
    end_s: float
    start_position_m: float
    end_position_m: float
    end_reason: str
    max_abs_dp_pa: float
    mean_velocity_m_per_s: float

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in self.__dict__.items()}


def _crossing(t0, t1, g0, g1) -> float:
    """Zero of the linear interpolant of g between (t0, g0 > 0 or <= 0) and (t1, g1)."""
    if g1 == g0:
        return t1
    return float(t0 + (t1 - t0) * g0 / (g0 - g1))


def measuring_window(t_s, dp_pa, s_m, v_m_per_s, *, dp_max_pa: float, end_position_m: float) -> MeasuringWindow:
    """Longest interval with |dp| <= dp_max, v > 0 and s <= end_position_m.

    Parameters
    ----------
    t_s, dp_pa, s_m, v_m_per_s : samples of one run (t non-decreasing; repeated times at
        events are allowed).
    dp_max_pa : the band half-width.
    end_position_m : the end-of-measurement position.
    """
    t = np.asarray(t_s, dtype=float)
    conditions = {
        "dp above band": dp_max_pa - np.asarray(dp_pa, dtype=float),
        "dp below band": np.asarray(dp_pa, dtype=float) + dp_max_pa,
        "end of measurement position": end_position_m - np.asarray(s_m, dtype=float),
        "piston stopped": np.asarray(v_m_per_s, dtype=float),
    }
    ok = np.ones(t.size, dtype=bool)
    for name, g in conditions.items():
        ok &= (g >= 0) if name != "piston stopped" else (g > 0)
    empty = MeasuringWindow(0.0, float("nan"), float("nan"), float("nan"), float("nan"), "never in band",
                            float("nan"), float("nan"))
    if not ok.any():
        return empty
    # runs of consecutive valid samples
    edges = np.diff(np.concatenate([[0], ok.astype(int), [0]]))
    starts = np.nonzero(edges == 1)[0]
    ends = np.nonzero(edges == -1)[0] - 1
    best = None
    s = np.asarray(s_m, dtype=float)
    for ka, kb in zip(starts, ends):
        if ka == 0:
            t_start = t[0]
        else:
            t_start = max(_crossing(t[ka - 1], t[ka], g[ka - 1], g[ka]) for name, g in conditions.items()
                          if not (g[ka - 1] > 0 if name == "piston stopped" else g[ka - 1] >= 0))
        if kb == t.size - 1:
            t_end, reason = t[-1], "end of run"
        else:
            candidates = [(_crossing(t[kb], t[kb + 1], g[kb], g[kb + 1]), name) for name, g in conditions.items()
                          if not (g[kb + 1] > 0 if name == "piston stopped" else g[kb + 1] >= 0)]
            t_end, reason = min(candidates)
        duration = t_end - t_start
        if best is None or duration > best[0]:
            best = (duration, t_start, t_end, reason, ka, kb)
    duration, t_start, t_end, reason, ka, kb = best
    s_start = float(np.interp(t_start, t, s))
    s_end = float(np.interp(t_end, t, s))
    dp = np.asarray(dp_pa, dtype=float)
    return MeasuringWindow(
        duration_s=float(duration), start_s=float(t_start), end_s=float(t_end), start_position_m=s_start,
        end_position_m=s_end, end_reason=reason, max_abs_dp_pa=float(np.max(np.abs(dp[ka:kb + 1]))),
        mean_velocity_m_per_s=float((s_end - s_start) / duration) if duration > 0 else float("nan"))
