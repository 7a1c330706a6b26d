"""Comparison of output series between runs, on event-aware grids, and model-free figures of one run.

A run records each valve event twice (the state just before the switch, then just after it).
Interpolation never crosses an event: each piece between events is interpolated on its own,
and at an event time the value after it is taken. Every function takes trajectory-likes:
objects with ``t_s`` and ``[name]`` (:class:`fcopt.simulate.Trajectory`, a replay run, or
any small stand-in).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SeriesDifference:
    """Difference of one output between a run and its reference, on the reference's samples.

    Attributes
    ----------
    max_abs : largest absolute difference.
    rms : root mean square difference.
    time_of_max_s : where the largest difference occurs.
    """

    max_abs: float
    rms: float
    time_of_max_s: float


def unique_samples(t: np.ndarray) -> np.ndarray:
    """Mask keeping the last of repeated times (the state just after an event)."""
    return np.r_[np.diff(t) > 0, True]


def on_grid(tr, name: str, t_grid: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``tr[name]`` on ``t_grid``, never across an event."""
    t = np.asarray(tr.t_s, dtype=float)
    y = np.asarray(tr[name], dtype=float)
    events = np.nonzero(np.diff(t) == 0)[0]
    starts, ends = np.r_[0, events + 1], np.r_[events, t.size - 1]
    out = np.empty(t_grid.size)
    for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
        mask = np.ones(t_grid.size, dtype=bool)
        if i > 0:
            mask &= t_grid >= t[a]
        if i < starts.size - 1:
            mask &= t_grid < t[b]
        if mask.any():
            out[mask] = np.interp(t_grid[mask], t[a:b + 1], y[a:b + 1])
    return out


def _common_grid(ref, other, t_from_s: float, t_to_s: float) -> np.ndarray:
    t = np.asarray(ref.t_s, dtype=float)
    t = t[unique_samples(t)]
    t_end = min(float(ref.t_s[-1]), float(other.t_s[-1]), t_to_s)
    return t[(t >= t_from_s) & (t <= t_end)]


def difference_series(ref, other, name: str, *, t_from_s: float = 0.0,
                      t_to_s: float = float("inf")) -> tuple[np.ndarray, np.ndarray]:
    """(t, |other - ref|) of output ``name`` of two trajectory-likes.

    Both are interpolated linearly onto the reference's output times from ``t_from_s`` to
    ``t_to_s`` or the end of the shorter run; at repeated event times the state after the event
    is used.
    """
    t = _common_grid(ref, other, t_from_s, t_to_s)
    return t, np.abs(on_grid(other, name, t) - on_grid(ref, name, t))


def series_difference(ref, other, name: str, *, t_from_s: float = 0.0,
                      t_to_s: float = float("inf")) -> SeriesDifference:
    """Largest and rms difference of output ``name`` on ``ref``'s samples (see :func:`difference_series`)."""
    t, d = difference_series(ref, other, name, t_from_s=t_from_s, t_to_s=t_to_s)
    if t.size == 0:
        return SeriesDifference(float("nan"), float("nan"), float("nan"))
    k = int(np.argmax(d))
    return SeriesDifference(float(d[k]), float(np.sqrt(np.mean(d ** 2))), float(t[k]))


def settling_time(ref, other, name: str, bound: float) -> float:
    """Earliest time after which |other - ref| stays below ``bound`` (nan if it never does)."""
    t, d = difference_series(ref, other, name)
    above = np.nonzero(d >= bound)[0]
    if above.size == 0:
        return float(t[0])
    if above[-1] == t.size - 1:
        return float("nan")
    return float(t[above[-1] + 1])


def max_acceleration(tr) -> float:
    """Largest piston acceleration, by differences of v between output samples (model-free)."""
    t = np.asarray(tr.t_s, dtype=float)
    v = np.asarray(tr["v_m_per_s"], dtype=float)
    dt = np.diff(t)
    ok = dt > 0
    return float(np.max(np.diff(v)[ok] / dt[ok])) if ok.any() else float("nan")


def mean_over(tr, name: str, window_s: tuple[float, float]) -> float:
    """Mean of ``tr[name]`` over the samples inside ``window_s`` (nan if there are none)."""
    t = np.asarray(tr.t_s, dtype=float)
    keep = unique_samples(t) & (t >= window_s[0]) & (t <= window_s[1])
    return float(np.mean(np.asarray(tr[name])[keep])) if keep.any() else float("nan")


def time_to_reach(tr, fraction: float) -> float:
    """Time at which the piston first reaches ``fraction`` of the gas velocity (nan if never).

    Linear interpolation between the two output samples around the crossing; the gas velocity
    is the run's first value (the nozzle's volume flow over the bore area at release).
    """
    v = np.asarray(tr["v_m_per_s"], dtype=float)
    target = fraction * float(tr["gas_velocity_m_per_s"][0])
    k = np.nonzero(v >= target)[0]
    if k.size == 0 or k[0] == 0:
        return float("nan")
    i = int(k[0])
    t = np.asarray(tr.t_s, dtype=float)
    return float(t[i - 1] + (t[i] - t[i - 1]) * (target - v[i - 1]) / (v[i] - v[i - 1]))


def event_segments(tr) -> tuple[tuple[float, float, float], ...]:
    """(t_start, t_end, valve_target) of the intervals between the valve events of a run."""
    t = np.asarray(tr.t_s, dtype=float)
    target = np.asarray(tr["valve_target"], dtype=float)
    switches = np.nonzero(np.diff(target) != 0)[0]
    bounds = [t[0]] + [t[k + 1] for k in switches] + [t[-1]]
    targets = [target[0]] + [target[k + 1] for k in switches]
    return tuple((float(a), float(b), float(g)) for a, b, g in zip(bounds[:-1], bounds[1:], targets, strict=True) if b > a)


__all__ = ["SeriesDifference", "difference_series", "event_segments", "max_acceleration", "mean_over", "on_grid",
           "series_difference", "settling_time", "time_to_reach", "unique_samples"]
