"""Scenarios of a robust design: rigs chosen from the ``[uncertainty]`` section along the directions
that move the measuring time most (a screening by simulation), and their scaled families."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

from fcopt.design.collocation import CollocationSettings
from fcopt.design.runs import RigSimulations
from fcopt.errors import InfeasibleError, OptionError, SolverError
from fcopt.problem import Problem, with_values
from fcopt.simulate import SimulationOptions
from fcopt.studies.uncertainty import UncertainInputs, uncertain_inputs

Progress = Callable[[str, dict], None]



@dataclass(frozen=True)
class Scenario:
    """One rig of the scenario set.

    Attributes
    ----------
    name : short label ("nominal", "+2u motor.sync_velocity_m_per_s_v", "worst corner").
    z : the scenario in independent standard normals of the uncertain keys (the draws'
        coordinates: correlated keys move together through their Cholesky factor).
    overrides : the rig coefficients that differ from the problem's.
    reason : why it is in the set.
    screened_measuring_time_s : the reference profile's measuring time on this rig (coarse
        grid), from the screening.
    """

    name: str
    z: tuple[float, ...]
    overrides: dict
    reason: str
    screened_measuring_time_s: float = float("nan")

    def problem(self, base: Problem) -> Problem:
        """The scenario's problem."""
        return with_values(base, self.overrides, origin=f"scenario {self.name}") if self.overrides else base

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return {"name": self.name, "z": list(self.z), "overrides": dict(self.overrides), "reason": self.reason,
                "screened_measuring_time_s": self.screened_measuring_time_s}


@dataclass(frozen=True)
class ScenarioSet:
    """The scenarios and the screening they were chosen by.

    Attributes
    ----------
    scenarios : nominal first.
    spread : distance of the off-nominal scenarios in standard uncertainties.
    screening : per uncertain key, the reference profile's measuring time at -spread u and
        +spread u (coarse grid), sorted by the loss (worst first).
    reference : the profile the screening simulated.
    reference_measuring_time_s : its measuring time on the nominal rig (coarse grid).
    """

    scenarios: tuple[Scenario, ...]
    spread: float
    screening: tuple[dict, ...]
    reference: str
    reference_measuring_time_s: float

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return {"spread": self.spread, "reference": self.reference,
                "reference_measuring_time_s": self.reference_measuring_time_s,
                "scenarios": [s.to_dict() for s in self.scenarios], "screening": list(self.screening)}


def clipped_values(problem: Problem, inputs: UncertainInputs, z: np.ndarray) -> np.ndarray:
    """Key values for standard normals ``z`` (rows), clipped to each key's valid range: a
    normal distribution of a positive coefficient is an approximation that ends there."""
    from fcopt.studies.sensitivity import _exclusive_minimum, _key_range

    values = inputs.values(z)
    for j, key in enumerate(inputs.keys):
        lo, hi = _key_range(problem, key)
        if _exclusive_minimum(problem, key):
            lo = lo + 1e-6 * inputs.standard[j]
        values[:, j] = np.clip(values[:, j], lo, hi)
    return values


def _overrides(problem: Problem, inputs: UncertainInputs, z: np.ndarray) -> dict:
    row = clipped_values(problem, inputs, z[None, :])[0]
    return {k: float(v) for k, v, zz in zip(inputs.keys, row, inputs.values(z[None, :])[0] - inputs.nominal,
                                          strict=True) if zz != 0.0}


def coarse_simulations(problem: Problem, settings: CollocationSettings) -> RigSimulations:
    return RigSimulations(problem, cells_per_volume=settings.cells_per_volume, cells_pipe=settings.cells_pipe,
                   options=SimulationOptions.from_problem(problem))


def _measuring_time(runs: RigSimulations, schedule) -> float:
    try:
        return runs.run(schedule).measuring_time_s
    except SolverError:
        return 0.0


def _screen(runs: RigSimulations, schedule, window: tuple[float, float]) -> tuple[float, float]:
    """(measuring time, largest |dp| over the time interval ``window``) of ``schedule``.

    The measuring time of a profile optimised to the band's edge drops to ~0 for most keys
    at a few u, so it ranks badly; the largest |dp| over the reference's nominal window keeps
    growing with the change and ranks the keys by how far they push the profile off the band.
    """
    try:
        res = runs.run(schedule)
    except SolverError:
        return 0.0, float("inf")
    tr = res.trajectory
    inside = (tr.t_s >= window[0]) & (tr.t_s <= window[1])
    dp = np.abs(tr["dp_pa"][inside]) if np.any(inside) else np.array([np.inf])
    return res.measuring_time_s, float(np.max(dp))


def choose_scenarios(problem: Problem, n_scenarios: int, reference, *, spread: float | None = None,
                     keys: Sequence[str] | None = None, settings: CollocationSettings | None = None,
                     progress: Progress | None = None) -> ScenarioSet:
    """The nominal rig and the rigs that cost ``reference`` most, ``n_scenarios`` in all.

    Screening: the reference profile (normally the nominal optimum by time) is simulated on the
    coarse grid with each uncertain key (in the independent coordinates of the draws) at
    -spread u and +spread u; keys are ranked by the largest |dp| the reference reaches over its
    nominal window on the worse side (see :func:`_screen`).
    The set is the nominal rig, then both sides of the m = (K - 1) // 2 most costly keys in rank
    order, and, when one place is left over, the "worst corner": every one of those keys on its
    worse side at spread / sqrt(m) u each (a point at the same distance spread from the nominal
    rig, in the direction where the losses add up). With m = 0 (K = 2) that is the top key's
    worse side; with m = 1 the place goes to the second key's worse side.
    """
    if n_scenarios < 1:
        raise OptionError(f"--scenarios {n_scenarios}: expected at least 1")
    settings = settings or CollocationSettings()
    spread = float(problem.robust.scenario_spread if spread is None else spread)
    if not spread > 0:
        raise OptionError(f"scenario spread {spread:g}: expected a value > 0")
    say = progress or (lambda stage, info: None)
    nominal_runs = coarse_simulations(problem, settings)
    ref_run = nominal_runs.run(reference)
    t_ref = ref_run.measuring_time_s
    window = (ref_run.window.start_s, ref_run.window.end_s) if t_ref > 0 else (0.0, problem.simulation.duration_s)
    nominal = Scenario("nominal", (), {}, "the problem's rig", t_ref)
    if n_scenarios == 1:
        return ScenarioSet((nominal,), spread, (), reference.describe(), t_ref)
    inputs = uncertain_inputs(problem, keys)
    d = len(inputs.keys)
    nominal = replace(nominal, z=tuple([0.0] * d))
    rows = []
    for j, key in enumerate(inputs.keys):
        say("screening", {"message": f"screening {key} ({j + 1}/{d})"})
        side = {}
        for sign in (-1.0, 1.0):
            z = np.zeros(d)
            z[j] = sign * spread
            over = _overrides(problem, inputs, z)
            try:
                side[sign] = _screen(coarse_simulations(Scenario("s", (), over, "").problem(problem), settings),
                                     reference, window)
            except InfeasibleError as exc:
                # a rig without a steady start (e.g. close_dp moved above the held piston's dp:
                # the valve chatters at rest) cannot be a scenario, and leaving it out would hide it
                value = ", ".join(f"{k} = {v:g}" for k, v in over.items())
                raise InfeasibleError(f"scenario screening: the rig at {'+' if sign > 0 else '-'}{spread:g}u {key} "
                                      f"({value}): {exc}; lower --spread (or that key's [uncertainty] "
                                      "standard)") from exc
        worse = -1.0 if side[-1.0][1] > side[1.0][1] else 1.0
        rows.append({"key": key, "index": j, "minus_s": side[-1.0][0], "plus_s": side[1.0][0],
                     "minus_max_abs_dp_pa": side[-1.0][1], "plus_max_abs_dp_pa": side[1.0][1], "worse_sign": worse,
                     "loss_s": t_ref - min(side[-1.0][0], side[1.0][0]),
                     "max_abs_dp_pa": max(side[-1.0][1], side[1.0][1])})
    rows.sort(key=lambda r: -r["max_abs_dp_pa"])
    scenarios = [nominal]
    m = (n_scenarios - 1) // 2
    for r in rows[:m]:
        for sign in (-1.0, 1.0):
            z = np.zeros(d)
            z[r["index"]] = sign * spread
            t = r["minus_s"] if sign < 0 else r["plus_s"]
            scenarios.append(Scenario(f"{'+' if sign > 0 else '-'}{spread:g}u {r['key']}", tuple(z.tolist()),
                                      _overrides(problem, inputs, z),
                                      f"rank {rows.index(r) + 1} of {d} in the screening: the reference reaches "
                                      f"max |dp| {r['max_abs_dp_pa']:.0f} Pa over its nominal window and keeps "
                                      f"{t:.3f} s here (nominal {t_ref:.3f} s)", t))
    if len(scenarios) < n_scenarios and m != 1:   # with one pair, the next key's worse side (below)
        top = rows[:max(m, 1)]
        z = np.zeros(d)
        for r in top:
            z[r["index"]] = r["worse_sign"] * spread / math.sqrt(len(top))
        over = _overrides(problem, inputs, z)
        t = _measuring_time(coarse_simulations(Scenario("c", (), over, "").problem(problem), settings), reference)
        if len(top) == 1:
            r = top[0]
            scenarios.append(Scenario(f"{'+' if r['worse_sign'] > 0 else '-'}{spread:g}u {r['key']}",
                                      tuple(z.tolist()), over, f"the worse side of the top-ranked key ({t:.3f} s)", t))
        else:
            scenarios.append(Scenario("worst corner", tuple(z.tolist()), over,
                                      f"the {len(top)} most costly keys together on their worse sides, at distance "
                                      f"{spread:g} from the nominal rig", t))
    # more places than two per key: the next keys' worse sides
    for r in rows[m:]:
        if len(scenarios) >= n_scenarios:
            break
        z = np.zeros(d)
        z[r["index"]] = r["worse_sign"] * spread
        t = r["minus_s"] if r["worse_sign"] < 0 else r["plus_s"]
        scenarios.append(Scenario(f"{'+' if r['worse_sign'] > 0 else '-'}{spread:g}u {r['key']}", tuple(z.tolist()),
                                  _overrides(problem, inputs, z), f"next key's worse side ({t:.3f} s)", t))
    return ScenarioSet(tuple(scenarios[:n_scenarios]), spread, tuple(rows), reference.describe(), t_ref)


def scaled_set(problem: Problem, scenarios: ScenarioSet, factor: float,
               keys: Sequence[str] | None = None) -> ScenarioSet:
    """The scenario set with every rig moved ``factor`` times as far (same directions, names
    and screening): the robustness levels of a continuation and of the frontier."""
    inputs = None
    out = []
    spread = factor * scenarios.spread
    for s in scenarios.scenarios:
        if not any(s.z):
            out.append(s)
            continue
        inputs = inputs or uncertain_inputs(problem, keys)
        z = factor * np.asarray(s.z, dtype=float)
        name = re.sub(r"^([+-])[0-9.e+-]+u ", lambda m: f"{m.group(1)}{spread:g}u ", s.name)
        out.append(Scenario(name, tuple(z.tolist()), _overrides(problem, inputs, z),
                            f"{s.reason} (moved {factor:g} x as far)"))
    return replace(scenarios, scenarios=tuple(out), spread=spread)


def scaled_scenarios(problem: Problem, scenarios: ScenarioSet, factor: float,
                     keys: Sequence[str] | None = None) -> list[Problem]:
    """The scenarios' rigs moved ``factor`` times as far from the nominal rig (same directions)."""
    out = []
    inputs = None
    for s in scenarios.scenarios:
        if not any(s.z):
            out.append(s.problem(problem))
            continue
        inputs = inputs or uncertain_inputs(problem, keys)
        z = factor * np.asarray(s.z, dtype=float)
        out.append(Scenario(s.name, tuple(z.tolist()), _overrides(problem, inputs, z), "").problem(problem))
    return out
