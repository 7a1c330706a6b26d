"""Which coefficients the measuring time depends on: sensitivities run on the studies engine.

* :func:`local_sensitivity` - of a fixed profile (the rig differs from the model, the profile
  does not): the measuring time with each coefficient at +-1, 2, 3 standard uncertainties,
  one at a time, and each coefficient's tolerance - the smallest relative change, each way,
  that costs ``loss`` (10 %) of the nominal measuring time - found by a scan outwards from
  the multiples of u and a bisection, all coefficients and directions in lockstep rounds of
  the engine.
* :func:`global_sensitivity` - Sobol' (first and total order) or Morris indices with SALib over
  the joint distribution of the ``[uncertainty]`` (or a fit's covariance); groups of correlated
  keys are sampled jointly and get one index per group.

The sensitivity of the optimum itself (dT*/dp from the NLP's parametric sensitivity by the
envelope theorem, the profile re-optimised for every rig) is
:func:`fcopt.studies.optimum.optimum_sensitivity`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from fcopt.errors import InfeasibleError, OptionError, ProblemFileError
from fcopt.problem import Problem
from fcopt.studies.cases import Case
from fcopt.studies.engine import StudyEngine, StudyResult
from fcopt.studies.tasks import SimulateTask, schedule_spec
from fcopt.studies.uncertainty import UncertainInputs, uncertain_inputs

#: Default multiples of the standard uncertainty.
MULTIPLES = (1.0, 2.0, 3.0)
#: Rounds of a tolerance search: doubling from 3 u to the limit and bisecting to 2 % take
#: fewer than 30 even for u = 1e-4 of the value; the bound only guards against a bad bracket.
_MAX_ROUNDS = 60
GLOBAL_METHODS = ("sobol", "morris")


@dataclass(frozen=True)
class Tolerance:
    """The smallest change of one coefficient, one way, that costs the given share of T.

    Attributes
    ----------
    direction : -1 (down) or +1 (up).
    change : the change found (absolute, in the key's unit; nan if none within the limit).
    relative_change : ``change / |nominal|`` (nan for a zero nominal value).
    multiple_of_u : ``change / u``.
    censored : True if no change up to ``limit`` cost that much (the tolerance is larger).
    limit : the largest change tried (the search's bound or the key's valid range).
    limit_relative, limit_multiple_of_u : the limit relative to the value and in units of u.
    limit_reason : why the search stopped there.
    bracket : (largest change that keeps T, smallest that loses it) at the end of the bisection.
    evaluations : simulations of this search (scan and bisection, the multiples of u included).
    """

    direction: int
    change: float
    relative_change: float
    multiple_of_u: float
    censored: bool
    limit: float
    limit_relative: float
    limit_multiple_of_u: float
    limit_reason: str
    bracket: tuple[float, float]
    evaluations: int


@dataclass(frozen=True)
class KeySensitivity:
    """The measuring time's dependence on one coefficient (others at their nominal values).

    Attributes
    ----------
    key : the problem key.
    nominal : its value.
    standard_uncertainty : u (absolute).
    reason : where u comes from.
    multiples : the multiples of u simulated (negative: down).
    measuring_times_s : T at each multiple (nan for a failed or invalid case).
    statuses : the status of each case.
    down, up : the tolerances each way.
    elasticity : (T(+u) - T(-u)) / (2u) * nominal / T0 - relative change of T per relative
        change of the coefficient (nan if either case failed).
    """

    key: str
    nominal: float
    standard_uncertainty: float
    reason: str
    multiples: tuple[float, ...]
    measuring_times_s: tuple[float, ...]
    statuses: tuple[str, ...]
    down: Tolerance
    up: Tolerance
    elasticity: float

    @property
    def tolerance(self) -> Tolerance:
        """The tighter of the two tolerances (by relative change, else by multiples of u)."""
        return self.down if _tolerance_size(self.down) <= _tolerance_size(self.up) else self.up

    def at(self, multiple: float) -> float:
        """T at a multiple of u (nan if not simulated or failed)."""
        for m, t in zip(self.multiples, self.measuring_times_s, strict=True):
            if m == multiple:
                return t
        return float("nan")


def _tolerance_size(t: Tolerance) -> float:
    if t.censored:
        return math.inf
    v = t.relative_change if math.isfinite(t.relative_change) else t.multiple_of_u
    return v if math.isfinite(v) else math.inf


@dataclass(frozen=True)
class LocalSensitivity:
    """Sensitivities of a fixed profile's measuring time.

    Attributes
    ----------
    problem : the nominal problem.
    schedule : description of the voltage schedule.
    nominal_measuring_time_s : T0.
    loss : the share of T0 that defines a tolerance.
    keys : one :class:`KeySensitivity` per coefficient, in the order asked.
    studies : the engine's results of every round (for exports).
    n_simulations : cases of all rounds (reused ones included).
    wall_time_s : the whole analysis.
    """

    problem: Problem
    schedule: dict
    nominal_measuring_time_s: float
    loss: float
    keys: tuple[KeySensitivity, ...]
    studies: tuple[StudyResult, ...]
    n_simulations: int
    wall_time_s: float

    def by_tolerance(self) -> tuple[KeySensitivity, ...]:
        """Coefficients from the tightest tolerance to the loosest."""
        return tuple(sorted(self.keys, key=lambda k: (_tolerance_size(k.tolerance), k.key)))

    def table(self) -> list[dict]:
        """One row per coefficient, sorted by tolerance."""
        rows = []
        for k in self.by_tolerance():
            row = {"key": k.key, "nominal": k.nominal, "standard_uncertainty": k.standard_uncertainty,
                   "relative_uncertainty": k.standard_uncertainty / abs(k.nominal) if k.nominal else None,
                   "elasticity": k.elasticity}
            for m, t in zip(k.multiples, k.measuring_times_s, strict=True):
                row[f"T_at_{m:+g}u_s"] = t
            for name, tol in (("down", k.down), ("up", k.up)):
                row[f"tolerance_{name}_relative"] = tol.relative_change
                row[f"tolerance_{name}_multiple_of_u"] = tol.multiple_of_u
                row[f"tolerance_{name}_censored"] = tol.censored
            rows.append(row)
        return rows

    def summary(self) -> dict:
        """JSON-safe summary."""
        return {"schedule": self.schedule, "nominal_measuring_time_s": self.nominal_measuring_time_s,
                "loss": self.loss, "n_simulations": self.n_simulations, "wall_time_s": self.wall_time_s,
                "keys": [dataclasses.asdict(k) for k in self.by_tolerance()]}

    def markdown(self) -> str:
        """The table sorted by tolerance, as Markdown."""
        mults = self.keys[0].multiples if self.keys else ()
        head = (["key", "u", "u / value"] + [f"T({m:+g}u) / s" for m in mults] +
                ["elasticity", f"tolerance down (−{100 * self.loss:g} % T)", f"tolerance up (−{100 * self.loss:g} % T)"])
        lines = [f"Nominal measuring time T0 = {self.nominal_measuring_time_s:.4f} s "
                 f"({_describe(self.schedule)}); {self.n_simulations} simulations.", "",
                 "| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
        for k in self.by_tolerance():
            rel = f"{100 * k.standard_uncertainty / abs(k.nominal):.3g} %" if k.nominal else "–"
            cells = [f"`{k.key}`", f"{k.standard_uncertainty:.3g}", rel]
            cells += [_fmt_t(t) for t in k.measuring_times_s]
            cells += [_fmt_num(k.elasticity), format_tolerance(k.down), format_tolerance(k.up)]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", "Tolerance: the smallest change one way (relative to the value, and in units of u) that "
                      f"lowers T below {100 * (1 - self.loss):g} % of T0, the other coefficients nominal; "
                      "'>' marks a search that reached its limit without that loss."]
        return "\n".join(lines) + "\n"


def _describe(schedule: dict) -> str:
    kind = schedule.get("kind")
    if kind == "baseline":
        return "the baseline voltage"
    if kind == "constant":
        return f"constant {schedule['voltage_v']:g} V"
    return f"{kind}, {len(schedule.get('knots', []))} points"


def _fmt_t(t: float) -> str:
    return "failed" if not math.isfinite(t) else f"{t:.3f}"


def _fmt_num(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{v:+.3g}"


def format_tolerance(t: Tolerance, *, reason: bool = True) -> str:
    """A tolerance for tables: "−3.26 % (6.52 u)"; "> +100 % (5 u)" when the search reached its
    limit without the loss (with the limit's reason unless ``reason=False``)."""
    sign = "−" if t.direction < 0 else "+"
    rel, mult = (t.limit_relative, t.limit_multiple_of_u) if t.censored else (t.relative_change, t.multiple_of_u)
    text = f"{sign}{100 * rel:.3g} % ({mult:.3g} u)" if math.isfinite(rel) else f"{sign}{mult:.3g} u"
    if t.censored:
        text = "> " + text + (f", {t.limit_reason}" if reason else "")
    return text


# ---- the local analysis ---------------------------------------------------------------------

def _key_range(problem: Problem, key: str) -> tuple[float, float]:
    """Allowed (lo, hi) of a key from the schema (open ends as +-inf; exclusive minimum nudged)."""
    section, name = key.split(".")
    f = next(f for f in dataclasses.fields(getattr(problem, section)) if f.name == name)
    lo = f.metadata.get("minimum")
    hi = f.metadata.get("maximum")
    lo = -math.inf if lo is None else float(lo)
    hi = math.inf if hi is None else float(hi)
    return lo, hi


@dataclass
class _Search:
    """State of one tolerance search (one key, one direction)."""

    key: str
    direction: int
    nominal: float
    u: float
    max_change: float
    range_limit: float      # distance to the end of the key's valid range
    evaluated: dict         # change -> (T, status)
    lo: float = 0.0
    hi: float = math.nan
    hi_invalid: bool = False
    done: bool = False
    censored: bool = False
    limit: float = math.nan
    limit_reason: str = ""

    def value(self, change: float) -> float:
        return self.nominal + self.direction * change


def _fails(t: float, status: str, threshold: float) -> bool:
    return status in ("failed", "error", "crashed", "infeasible") or not (t >= threshold)


def local_sensitivity(problem: Problem, engine: StudyEngine, *, schedule=None, keys: Sequence[str] | None = None,
                      multiples: Sequence[float] = MULTIPLES, loss: float = 0.1, max_relative_change: float = 1.0,
                      relative_precision: float = 0.02, command: str = "",
                      stage: Callable[[str], None] | None = None) -> LocalSensitivity:
    """Measuring time at +-multiples of u and each coefficient's tolerance, for one schedule.

    Parameters
    ----------
    problem : the nominal problem; its ``[uncertainty]`` gives u.
    engine : the studies engine (cluster and store).
    schedule : the voltage schedule (default: the baseline constant voltage).
    keys : the coefficients (default: every key of ``[uncertainty]``).
    multiples : multiples of u, each simulated both ways.
    loss : share of the nominal measuring time that defines the tolerance.
    max_relative_change : the search's limit, relative to the value (for a zero value: 100 u).
    relative_precision : the bisection stops when the bracket is narrower than this share of
        its upper end.
    command : the command line (the store's record).
    stage : called with the name of each round before it runs (for progress displays).
    """
    if not 0 < loss < 1:
        raise OptionError(f"--loss {loss}: expected a share of the measuring time in (0, 1)")
    t_start = time.perf_counter()
    inputs = uncertain_inputs(problem, keys)
    task = SimulateTask(schedule=schedule, series_step_s=0.0)
    studies: list[StudyResult] = []
    n_sim = 0

    say = stage or (lambda name: None)

    def run(cases: list[Case], name: str) -> StudyResult:
        nonlocal n_sim
        say(name)
        result = engine.run(problem, cases, task, command=command, definition={"sensitivity": name})
        studies.append(result)
        n_sim += len(cases)
        return result

    nominal = run([Case.of(stage="nominal")], "nominal").cases[0]
    t0 = nominal.figure("measuring_time_s")
    if not nominal.ok or not t0 > 0:
        raise InfeasibleError(f"the nominal measuring time is {t0:g} s ({nominal.status} {nominal.message}): "
                              f"there is nothing to lose; choose a profile that measures")
    threshold = (1.0 - loss) * t0
    mults = sorted({float(abs(m)) for m in multiples if m})
    signed = [-m for m in reversed(mults)] + mults
    searches: list[_Search] = []
    for i, key in enumerate(inputs.keys):
        p0, u = float(inputs.nominal[i]), float(inputs.standard[i])
        lo, hi = _key_range(problem, key)
        for d in (-1, 1):
            room = (p0 - lo) if d < 0 else (hi - p0)
            searches.append(_Search(key, d, p0, u, max_relative_change * (abs(p0) if p0 else 100 * u), room, {}))
    # round 0: the multiples of u, both ways
    cases = [Case.of({s.key: s.value(m * s.u)}, key=s.key, multiple=s.direction * m)
             for s in searches for m in mults]
    res = run(cases, "multiples")
    k = 0
    for s in searches:
        for m in mults:
            c = res.cases[k]
            k += 1
            s.evaluated[m * s.u] = (c.figure("measuring_time_s"), c.status)
    for s in searches:
        _advance(s, threshold, relative_precision)
    # scan outwards and bisect, all searches in lockstep
    for round_no in range(1, _MAX_ROUNDS + 1):
        active = [s for s in searches if not s.done]
        if not active:
            break
        proposals = [(s, _next_change(s, relative_precision)) for s in active]
        cases = [Case.of({s.key: s.value(h)}, key=s.key, change=s.direction * h) for s, h in proposals]
        res = run(cases, f"tolerance round {round_no}")
        for (s, h), c in zip(proposals, res.cases, strict=True):
            s.evaluated[h] = (c.figure("measuring_time_s"), c.status)
            _advance(s, threshold, relative_precision)
    out = []
    for i, key in enumerate(inputs.keys):
        down, up = (s for s in searches if s.key == key)
        times, statuses = [], []
        for m in signed:
            s = down if m < 0 else up
            t, st = s.evaluated.get(abs(m) * s.u, (math.nan, "missing"))
            times.append(t if st in ("ok", "unverified") else math.nan)
            statuses.append(st)
        u = float(inputs.standard[i])
        p0 = float(inputs.nominal[i])
        t_up, t_dn = up.evaluated.get(u, (math.nan, ""))[0], down.evaluated.get(u, (math.nan, ""))[0]
        elasticity = (t_up - t_dn) / (2 * u) * p0 / t0 if 1.0 in mults and p0 else math.nan
        unc = problem.uncertainty.get(key)
        out.append(KeySensitivity(key=key, nominal=p0, standard_uncertainty=u, reason=unc.reason,
                                  multiples=tuple(signed), measuring_times_s=tuple(times), statuses=tuple(statuses),
                                  down=_tolerance(down), up=_tolerance(up), elasticity=float(elasticity)))
    return LocalSensitivity(problem=problem, schedule=schedule_spec(schedule), nominal_measuring_time_s=float(t0),
                            loss=loss, keys=tuple(out), studies=tuple(studies), n_simulations=n_sim,
                            wall_time_s=time.perf_counter() - t_start)


def _advance(s: _Search, threshold: float, precision: float = 0.02) -> None:
    """Update the bracket of a search from its evaluations; mark it done when narrow enough.

    The bracket's upper end is the smallest change that loses T - or that leaves the key's
    valid range (an invalid case, e.g. a cross-check); the latter ends the search censored at
    the largest valid change.
    """
    s.lo, s.hi, s.hi_invalid = 0.0, math.nan, False
    for h in sorted(s.evaluated):
        t, status = s.evaluated[h]
        if status == "invalid" or _fails(t, status, threshold):
            s.hi, s.hi_invalid = h, status == "invalid"
            break
        s.lo = h
    if math.isfinite(s.hi):
        if s.hi - s.lo <= precision * s.hi:
            s.done = True
            if s.hi_invalid:
                s.censored, s.limit, s.limit_reason = True, s.lo, "end of the key's valid range"
        return
    limit = _search_limit(s)
    if s.lo >= limit * (1 - 1e-6):
        s.done, s.censored, s.limit = True, True, s.lo
        s.limit_reason = "limit of the search" if s.max_change <= s.range_limit else "end of the key's valid range"


def _search_limit(s: _Search) -> float:
    """The largest change the search tries: its bound, or just inside the key's valid range."""
    return s.max_change if s.max_change <= s.range_limit else s.range_limit * (1 - 1e-9)


def _next_change(s: _Search, precision: float) -> float:
    """The next change to simulate: doubling outwards until T is lost, then bisection."""
    if math.isfinite(s.hi):
        return 0.5 * (s.lo + s.hi)
    return min(max(2.0 * s.lo, s.lo + s.u), _search_limit(s))


def _tolerance(s: _Search) -> Tolerance:
    n = len(s.evaluated)

    def relative(h: float) -> float:
        return h / abs(s.nominal) if s.nominal else math.nan

    if s.censored or not math.isfinite(s.hi):
        lim = s.limit
        return Tolerance(s.direction, math.nan, math.nan, math.nan, True, lim, relative(lim), lim / s.u,
                         s.limit_reason or "not found", (s.lo, math.nan), n)
    # the change is the middle of the final bracket: within relative_precision of the crossing
    h = 0.5 * (s.lo + s.hi)
    return Tolerance(s.direction, h, relative(h), h / s.u, False, s.max_change, relative(s.max_change),
                     s.max_change / s.u, "", (s.lo, s.hi), n)


# ---- the global analysis --------------------------------------------------------------------

@dataclass(frozen=True)
class GlobalSensitivity:
    """Variance-based (Sobol') or screening (Morris) indices of the measuring time.

    Attributes
    ----------
    method : "sobol" or "morris".
    groups : names of the inputs (a key, or correlated keys joined by ' + ').
    indices : per group: Sobol' ``S1``, ``S1_conf``, ``ST``, ``ST_conf``; Morris ``mu_star_s``,
        ``mu_star_conf_s``, ``sigma_s``, ``mu_s`` (elementary effects over +-3 u, in s of T per u).
    n_base : N of the design (Sobol' base samples, Morris trajectories).
    seed : the seed of the design and of the bootstrap.
    n_cases : simulations.
    n_failed : cases that failed (their T counted as 0: the run measured nothing).
    nominal_measuring_time_s : T at the nominal values.
    mean_measuring_time_s, sd_measuring_time_s : over the design's cases.
    inputs : the distribution sampled.
    study : the engine's result.
    clipped : per key, the draws clipped to the end of its valid range.
    """

    method: str
    groups: tuple[str, ...]
    indices: dict
    n_base: int
    seed: int | None
    n_cases: int
    n_failed: int
    nominal_measuring_time_s: float
    mean_measuring_time_s: float
    sd_measuring_time_s: float
    inputs: UncertainInputs
    study: StudyResult
    clipped: dict = dataclasses.field(default_factory=dict)

    def ranking(self) -> tuple[str, ...]:
        """Groups from the most influential (total index, or mu*) down."""
        score = "ST" if self.method == "sobol" else "mu_star_s"
        return tuple(sorted(self.groups, key=lambda g: -np.nan_to_num(self.indices[g][score], nan=-np.inf)))

    def summary(self) -> dict:
        """JSON-safe summary."""
        return {"method": self.method, "n_base": self.n_base, "seed": self.seed, "n_cases": self.n_cases,
                "n_failed": self.n_failed, "nominal_measuring_time_s": self.nominal_measuring_time_s,
                "mean_measuring_time_s": self.mean_measuring_time_s, "sd_measuring_time_s": self.sd_measuring_time_s,
                "clipped": dict(self.clipped),
                "indices": {g: self.indices[g] for g in self.ranking()},
                "inputs": {"keys": list(self.inputs.keys), "nominal": self.inputs.nominal.tolist(),
                           "standard": self.inputs.standard.tolist(),
                           "correlation": self.inputs.correlation.tolist(), "groups": list(self.groups)}}

    def markdown(self) -> str:
        """The indices as Markdown, most influential first."""
        if self.method == "sobol":
            head = ["input", "S1", "±95 %", "ST", "±95 %"]
            cols = [("S1", ".3f"), ("S1_conf", ".3f"), ("ST", ".3f"), ("ST_conf", ".3f")]
        else:
            head = ["input", "μ* / (s per u)", "±95 %", "σ / (s per u)", "μ / (s per u)"]
            cols = [("mu_star_s", ".3g"), ("mu_star_conf_s", ".2g"), ("sigma_s", ".3g"), ("mu_s", "+.3g")]
        lines = [f"{self.method.capitalize()} indices of the measuring time over {self.n_cases} simulations "
                 f"(N = {self.n_base}, seed {self.seed}); T = {self.mean_measuring_time_s:.3f} ± "
                 f"{self.sd_measuring_time_s:.3f} s over the design, {self.nominal_measuring_time_s:.3f} s nominal"
                 + (f"; {self.n_failed} failed runs counted as T = 0" if self.n_failed else "")
                 + ("; draws clipped to the end of a key's valid range: " + ", ".join(
                     f"{k} {v}" for k, v in self.clipped.items()) if self.clipped else "") + ".", "",
                 "| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
        for g in self.ranking():
            idx = self.indices[g]
            lines.append("| " + " | ".join([f"`{g}`"] + [format(idx[c], f) if math.isfinite(idx[c]) else "–"
                                                         for c, f in cols]) + " |")
        return "\n".join(lines) + "\n"


#: Morris: inputs on +-MORRIS_RANGE standard uncertainties, four levels (-3, -1, 1, 3 u).
MORRIS_RANGE = 3.0
MORRIS_LEVELS = 4


def global_design(inputs: UncertainInputs, method: str, n: int, seed: int | None) -> tuple[dict, np.ndarray]:
    """The SALib problem and its sample of independent standard normals (rows: cases)."""
    if method not in GLOBAL_METHODS:
        raise OptionError(f"--global {method!r}: expected one of {', '.join(GLOBAL_METHODS)}")
    if len(inputs.groups) < 2:
        raise OptionError(f"--global {method}: {', '.join(inputs.keys)} form a single input (one key, or keys "
                          f"correlated with each other); global indices need at least two independent inputs")
    d = len(inputs.keys)
    names = list(inputs.keys)
    group_of = {}
    for name, g in zip(inputs.group_names, inputs.groups, strict=True):
        for i in g:
            group_of[i] = name
    salib: dict[str, Any] = {"num_vars": d, "names": names}
    if any(len(g) > 1 for g in inputs.groups):
        salib["groups"] = [group_of[i] for i in range(d)]
    if method == "sobol":
        from SALib.sample import sobol as sobol_sample

        if n < 2 or 2 ** int(round(math.log2(n))) != n:
            raise OptionError(f"--samples {n} (--global sobol): expected a power of 2 (Saltelli's design on "
                              f"Sobol' points needs it), e.g. 64")
        salib["bounds"] = [[0.0, 1.0]] * d
        salib["dists"] = ["norm"] * d
        z = sobol_sample.sample(salib, n, calc_second_order=False, scramble=True, seed=seed)
    else:
        from SALib.sample import morris as morris_sample

        if n < 2:
            raise OptionError(f"--samples {n} (--global morris): expected at least 2 trajectories")
        salib["bounds"] = [[-MORRIS_RANGE, MORRIS_RANGE]] * d
        z = morris_sample.sample(salib, n, num_levels=MORRIS_LEVELS, seed=seed)
    return salib, np.asarray(z, dtype=float)


@dataclass(frozen=True)
class GlobalCases:
    """The cases of a global design, checked before any simulation.

    Attributes
    ----------
    salib : the SALib problem.
    z : the design in independent standard normals (rows: cases).
    cases : one case per row, its keys' values ``nominal + u L z`` clipped to each key's range.
    clipped : per key, the draws clipped to the end of its valid range.
    """

    salib: dict
    z: np.ndarray
    cases: tuple[Case, ...]
    clipped: dict


def global_cases(problem: Problem, inputs: UncertainInputs, method: str, n: int, seed: int | None) -> GlobalCases:
    """The design's cases; a draw outside a key's valid range is clipped to it (a normal
    distribution of a positive coefficient is an approximation that ends there), and a draw that
    still breaks a cross-check is an error, raised before any work."""
    salib, z = global_design(inputs, method, n, seed)
    values = inputs.values(z)
    clipped = {}
    for j, key in enumerate(inputs.keys):
        lo, hi = _key_range(problem, key)
        if _exclusive_minimum(problem, key):
            lo = lo + 1e-6 * inputs.standard[j]
        col = np.clip(values[:, j], lo, hi)
        count = int(np.sum(col != values[:, j]))
        if count:
            clipped[key] = count
        values[:, j] = col
    cases = tuple(Case.of({k: float(v) for k, v in zip(inputs.keys, row, strict=True)}, index=i) for i, row in enumerate(values))
    for case in cases:
        try:
            case.resolve(problem)
        except ProblemFileError as exc:
            bad = sum(1 for c in cases if not _valid(c, problem))
            raise OptionError(f"[uncertainty]: {bad} of {len(cases)} draws of the {method} design break a "
                              f"cross-check of the problem ({exc}); lower the standard uncertainty of the keys "
                              f"named") from None
    return GlobalCases(salib, z, cases, clipped)


def _valid(case: Case, problem: Problem) -> bool:
    try:
        case.resolve(problem)
        return True
    except ProblemFileError:
        return False


def _exclusive_minimum(problem: Problem, key: str) -> bool:
    section, name = key.split(".")
    f = next(f for f in dataclasses.fields(getattr(problem, section)) if f.name == name)
    return bool(f.metadata.get("exclusive_minimum"))


def global_sensitivity(problem: Problem, engine: StudyEngine, *, method: str = "morris", n: int = 10,
                       seed: int | None = 0, schedule=None, keys: Sequence[str] | None = None,
                       command: str = "", stage: Callable[[str], None] | None = None) -> GlobalSensitivity:
    """Sobol' or Morris indices of the measuring time of one schedule over the uncertainty.

    Parameters
    ----------
    problem : the nominal problem; ``[uncertainty]`` (or a fit merged into it) is sampled.
    engine : the studies engine.
    method : "sobol" (Saltelli's design, N (G + 2) cases for G groups, N a power of 2) or
        "morris" (N trajectories, N (G + 1) cases).
    n : N.
    seed : seed of the design and of the bootstrap confidence intervals.
    schedule : the voltage schedule (default: the baseline voltage).
    keys : the uncertain keys (default: all of ``[uncertainty]``).
    command : the command line (the store's record).
    stage : called with the name of each stage before it runs.
    """
    from SALib.analyze import morris as morris_analyze
    from SALib.analyze import sobol as sobol_analyze

    inputs = uncertain_inputs(problem, keys)
    design = global_cases(problem, inputs, method, n, seed)
    salib, z, cases = design.salib, design.z, list(design.cases)
    task = SimulateTask(schedule=schedule, series_step_s=0.0)
    say = stage or (lambda name: None)
    say("global: nominal")
    nominal = engine.run(problem, [Case.of(stage="nominal")], task, command=command,
                         definition={"sensitivity": "global nominal"}).cases[0]
    say(f"global {method}, {len(cases)} draws")
    study = engine.run(problem, cases, task, command=command,
                       definition={"sensitivity": f"global {method}", "n": n, "seed": seed})
    y = study.figure("measuring_time_s")
    bad = [c for c in study.cases if not c.ok]
    # a run that fails measures nothing: T = 0 (the analysis needs every case)
    y = np.where(np.isfinite(y), y, 0.0)
    group_names = list(dict.fromkeys(salib.get("groups", salib["names"])))
    if method == "sobol":
        res = sobol_analyze.analyze(salib, y, calc_second_order=False, seed=seed)
        indices = {g: {"S1": float(res["S1"][i]), "S1_conf": float(res["S1_conf"][i]), "ST": float(res["ST"][i]),
                       "ST_conf": float(res["ST_conf"][i])} for i, g in enumerate(group_names)}
    else:
        res = morris_analyze.analyze(salib, z, y, num_levels=MORRIS_LEVELS, seed=seed)
        width = 2 * MORRIS_RANGE     # SALib's effects are per unit of the [-3 u, 3 u] range
        names = list(res["names"])
        indices = {g: {"mu_star_s": float(res["mu_star"][names.index(g)]) / width,
                       "mu_star_conf_s": float(res["mu_star_conf"][names.index(g)]) / width,
                       "sigma_s": float(res["sigma"][names.index(g)]) / width,
                       "mu_s": float(res["mu"][names.index(g)]) / width} for g in group_names}
    return GlobalSensitivity(method=method, groups=tuple(group_names), indices=indices, n_base=n, seed=seed,
                             n_cases=len(cases), n_failed=len(bad), nominal_measuring_time_s=nominal.figure(
                                 "measuring_time_s"), mean_measuring_time_s=float(np.mean(y)),
                             sd_measuring_time_s=float(np.std(y, ddof=1)), inputs=inputs, study=study,
                             clipped=dict(design.clipped))


__all__ = ["GLOBAL_METHODS", "GlobalSensitivity", "KeySensitivity", "LocalSensitivity", "MORRIS_LEVELS",
           "MORRIS_RANGE", "MULTIPLES", "GlobalCases", "Tolerance", "format_tolerance", "global_cases",
           "global_design", "global_sensitivity", "local_sensitivity"]
