"""Initial guesses: a previous solution, a trajectory, or defaults from the declarations."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from fcopt.errors import InputError
from fcopt.ocp.grid import PhaseGrid
from fcopt.ocp.rows import phase_bounds
from fcopt.ocp.solution import Solution

if TYPE_CHECKING:  # pragma: no cover
    from fcopt.ocp.transcription import Transcription


@dataclass(frozen=True)
class Guess:
    """An initial guess.

    Parameters
    ----------
    trajectory
        Callable ``t -> (x, u)`` of global time (arrays of n_x and n_u values).
    durations
        Phase durations to assume (default: each :class:`Duration` guess).
    parameters
        Static-parameter guesses by name.
    """

    trajectory: Callable[[float], tuple[Any, Any]] | None = None
    durations: Sequence[float] | None = None
    parameters: Mapping[str, float] | None = None


GuessLike = Solution | Guess | Callable[[float], tuple[Any, Any]] | None


def initial_guess(tr: Transcription, guess: GuessLike, p: np.ndarray) -> np.ndarray:
    """The scaled NLP start vector of ``tr`` for ``guess`` and runtime values ``p``.

    ``guess`` may be a previous :class:`Solution` (interpolated onto this mesh in each
    phase's normalised time), a :class:`Guess`, a callable ``t -> (x, u)``, or None (see
    :func:`default_profiles`).
    """
    o = tr.ocp
    w = np.zeros(tr.n_variables)
    if guess is not None and not isinstance(guess, (Solution, Guess)) and callable(guess):
        guess = Guess(trajectory=guess)
    if guess is not None and not isinstance(guess, (Solution, Guess)):
        raise InputError("guess must be a Solution, a Guess, a callable t -> (x, u) or None")
    if isinstance(guess, Solution) and len(guess.phases) != len(o.phases):
        raise InputError(f"guess has {len(guess.phases)} phases, the problem {len(o.phases)}")
    durations = _durations(tr, guess)
    x0_vals = tr.runtime_initial_values(p)
    linear = o.control_form == "linear"
    x_ref0, x_scale, u_ref0, u_scale = tr.state_ref0, tr.state_scale, tr.control_ref0, tr.control_scale
    t0 = 0.0
    end: np.ndarray | None = None  # the previous phase's guessed final state
    for g, dur in zip(tr.grid.phases, durations, strict=True):
        fx = g.node_fraction
        fu = g.control_fraction(linear)
        if isinstance(guess, Solution):
            old = guess.phases[g.index]
            X = old.state(old.t0 + fx * old.duration)
            U = old.control(old.t0 + fu * old.duration)
        elif isinstance(guess, Guess) and guess.trajectory is not None:
            X, U = _sample(guess.trajectory, t0 + fx * dur, t0 + fu * dur, tr.n_x, tr.n_u)
        else:
            X, U = default_profiles(tr, g, x0_vals.get(g.index, {}), end)
        end = X[-1]
        Xs = (X.T - x_ref0[:, None]) / x_scale[:, None]
        Us = (U.T - u_ref0[:, None]) / u_scale[:, None] if tr.n_u else np.zeros((0, fu.size))
        w[g.offset_x:g.offset_x + Xs.size] = Xs.ravel(order="F")
        w[g.offset_u:g.offset_u + Us.size] = Us.ravel(order="F")
        w[g.offset_t:g.offset_t + g.n_durations] = dur / o.phases[g.index].duration.ref
        t0 += dur
    static = o.static_parameters
    pg: dict[str, float] = {}
    if isinstance(guess, Solution):
        pg = dict(guess.parameters)
    elif isinstance(guess, Guess) and guess.parameters:
        pg = dict(guess.parameters)
        unknown = set(pg) - {prm.name for prm in static}
        if unknown:
            raise InputError(f"guess parameters: unknown static parameters {sorted(unknown)}")
    off = tr.grid.offset_parameters
    for k, prm in enumerate(static):
        v = pg.get(prm.name, prm.default_guess())
        w[off + k] = (v - prm.ref0) / prm.scale
    if not np.all(np.isfinite(w)):
        raise InputError("initial guess has non-finite values")
    return w


def _durations(tr: Transcription, guess: GuessLike) -> list[float]:
    phases = tr.ocp.phases
    if isinstance(guess, Solution):
        return [float(ph.duration) for ph in guess.phases]
    if isinstance(guess, Guess) and guess.durations is not None:
        durs = [float(v) for v in guess.durations]
        if len(durs) != len(phases) or any(not (v > 0 and math.isfinite(v)) for v in durs):
            raise InputError(f"guess durations must be {len(phases)} positive numbers")
        return durs
    return [ph.duration.guess for ph in phases]


def _sample(fn: Callable, tx: np.ndarray, tu: np.ndarray, nx: int, nu: int) -> tuple[np.ndarray, np.ndarray]:
    X = np.empty((tx.size, nx))
    U = np.empty((tu.size, nu))
    try:
        for i, t in enumerate(tx):
            X[i] = np.asarray(fn(float(t))[0], dtype=float).ravel()
        for i, t in enumerate(tu):
            U[i] = np.asarray(fn(float(t))[1], dtype=float).ravel() if nu else np.zeros(0)
    except (ValueError, TypeError, IndexError) as exc:
        raise InputError(f"guess trajectory must return (x[{nx}], u[{nu}]): {exc}") from exc
    return X, U


def default_profiles(
    tr: Transcription, g: PhaseGrid, x0: Mapping[int, float], previous_end: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """State and control values at the nodes of phase ``g`` without a guess.

    Each state runs linearly from its initial value to its final value. Initial: the
    runtime x0, else the phase's ``initial`` spec (its midpoint for a range), else the
    previous phase's guessed end for a linked state, else the declared guess clipped into
    the bounds. Final: the ``final`` spec, else the middle of the phase's bounds if both
    are finite, else the initial value. Controls hold their declared guesses, clipped into
    the phase's bounds.
    """
    ph = tr.ocp.phases[g.index]
    fx = g.node_fraction
    fu = g.control_fraction(tr.ocp.control_form == "linear")
    X = np.empty((fx.size, tr.n_x))
    lo, hi = phase_bounds(tr.ocp.states, ph)
    linked = ph.link_states if previous_end is not None else False
    for j, s in enumerate(tr.ocp.states):
        a = x0.get(j, point(ph.initial.get(s.name)))
        if a is None and (linked is True or (linked is not False and s.name in linked)):
            a = float(previous_end[j])
        a = min(max(s.default_guess(), lo[j]), hi[j]) if a is None else a
        b = point(ph.final.get(s.name))
        if b is None:
            b = 0.5 * (lo[j] + hi[j]) if np.isfinite(lo[j]) and np.isfinite(hi[j]) else a
        X[:, j] = a + (b - a) * fx
    U = np.empty((fu.size, tr.n_u))
    lo, hi = phase_bounds(tr.ocp.controls, ph)
    for j, c in enumerate(tr.ocp.controls):
        U[:, j] = min(max(c.default_guess(), lo[j]), hi[j])
    return X, U


def point(spec: Any) -> float | None:
    """A point value from an initial/final spec, the midpoint of finite bounds, else None."""
    if spec is None:
        return None
    if isinstance(spec, tuple):
        lo, hi = spec
        if lo is not None and hi is not None:
            return 0.5 * (float(lo) + float(hi))
        return float(lo) if lo is not None else (float(hi) if hi is not None else None)
    return float(spec)
