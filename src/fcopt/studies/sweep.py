"""Parameter sweeps: full grids and space-filling samples of problem keys, run on the engine.

An axis is ``KEY=V1,V2,...`` (values as TOML literals: numbers or quoted strings; a bare word
is a string) or ``KEY=START:STOP:N`` (N values evenly spaced, both ends included). A grid is
the product of its axes, the first varying slowest. A sample (``design="lhs"`` or
``"sobol"``, :mod:`scipy.stats.qmc`) draws N points in the box of axes given as
``KEY=START:STOP``; scrambled and reproducible from ``seed``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from fcopt.errors import OptionError
from fcopt.problem import Problem
from fcopt.studies.cases import Case
from fcopt.studies.engine import StudyResult

DESIGNS = ("grid", "lhs", "sobol")


@dataclass(frozen=True)
class Axis:
    """One varied key.

    Attributes
    ----------
    key : the problem key.
    values : the grid values (empty for a sampled range).
    bounds : (start, stop) of a range (None for a list of values).
    text : the option as given.
    """

    key: str
    values: tuple[Any, ...]
    bounds: tuple[float, float] | None
    text: str

    @property
    def numeric(self) -> bool:
        """All values are numbers."""
        return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in self.values)


def _field_type(problem: Problem, key: str) -> str:
    problem.get(key)    # validates the key with the schema's message
    section, name = key.split(".")
    f = next(f for f in dataclasses.fields(getattr(problem, section)) if f.name == name)
    return f.type if isinstance(f.type, str) else f.type.__name__


def _literal(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _number(text: str, where: str) -> float:
    value = _literal(text.strip())
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise OptionError(f"{where}: expected a number, got {text.strip()!r}")
    return float(value)


def parse_axis(text: str, problem: Problem, *, sampled: bool = False) -> Axis:
    """Parse one ``--vary`` option against the problem's schema.

    Raises :class:`OptionError` (or :class:`fcopt.errors.ProblemFileError` for an unknown key)
    naming the option.
    """
    where = f"--vary {text}"
    if "=" not in text:
        raise OptionError(f"{where}: expected KEY=V1,V2,... or KEY=START:STOP:N")
    key, spec = (part.strip() for part in text.split("=", 1))
    kind = _field_type(problem, key)
    if not spec:
        raise OptionError(f"{where}: no values after '='")
    if ":" in spec and not spec.startswith('"'):
        parts = spec.split(":")
        if kind == "str":
            raise OptionError(f"{where}: {key} is a text key; list its values: {key}=A,B")
        if sampled:
            if len(parts) != 2:
                raise OptionError(f"{where}: with --sample an axis is a range KEY=START:STOP")
            lo, hi = (_number(p, where) for p in parts)
            if not lo < hi:
                raise OptionError(f"{where}: expected START < STOP")
            if kind == "int":
                raise OptionError(f"{where}: {key} is an integer key; sample only float keys (or use a grid)")
            return Axis(key, (), (lo, hi), text)
        if len(parts) != 3:
            raise OptionError(f"{where}: expected START:STOP:N")
        lo, hi = _number(parts[0], where), _number(parts[1], where)
        n = _number(parts[2], where)
        if not n.is_integer() or n < 1:
            raise OptionError(f"{where}: N must be a whole number >= 1, got {parts[2]!r}")
        values = np.linspace(lo, hi, int(n)) if n > 1 else np.array([lo])
        if kind == "int":
            if not np.allclose(values, np.round(values)):
                raise OptionError(f"{where}: {key} is an integer key and START:STOP:N gives non-integers")
            out = tuple(int(round(v)) for v in values)
        else:
            out = tuple(float(v) for v in values)
        return Axis(key, out, None, text)
    if sampled:
        raise OptionError(f"{where}: with --sample an axis is a range KEY=START:STOP")
    values = tuple(_literal(v.strip()) for v in spec.split(",") if v.strip())
    if not values:
        raise OptionError(f"{where}: no values after '='")
    if kind in ("float", "int"):
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise OptionError(f"{where}: {key} is a number; got {v!r}")
    if len(set(values)) != len(values):
        raise OptionError(f"{where}: a value is listed twice")
    return Axis(key, values, None, text)


@dataclass(frozen=True)
class SweepDesign:
    """The cases of a sweep.

    Attributes
    ----------
    axes : the varied keys.
    design : "grid", "lhs" or "sobol".
    n_samples : points of a sample (0 for a grid).
    seed : seed of a sample.
    cases : one case per grid point or sample, each labelled with its index.
    """

    axes: tuple[Axis, ...]
    design: str
    n_samples: int
    seed: int | None
    cases: tuple[Case, ...]

    @property
    def shape(self) -> tuple[int, ...]:
        """Grid shape (one entry per axis); ``(n,)`` for a sample."""
        if self.design == "grid":
            return tuple(len(a.values) for a in self.axes)
        return (self.n_samples,)

    def to_dict(self) -> dict:
        """JSON-safe definition (for summaries and the store's record)."""
        return {"design": self.design, "n_samples": self.n_samples, "seed": self.seed,
                "axes": [{"key": a.key, "values": list(a.values), "bounds": a.bounds, "option": a.text}
                         for a in self.axes]}


def grid_design(axes: Sequence[Axis]) -> SweepDesign:
    """The full grid of the axes (the first axis varies slowest)."""
    if not axes:
        raise OptionError("--vary: give at least one KEY=VALUES")
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        raise OptionError(f"--vary: {next(k for k in keys if keys.count(k) > 1)} is varied twice")
    cases = tuple(Case.of(dict(zip(keys, point, strict=True)), index=i, point=tuple(point))
                  for i, point in enumerate(itertools.product(*(a.values for a in axes))))
    return SweepDesign(tuple(axes), "grid", 0, None, cases)


def _engine(cls, d: int, rng, **kwargs):
    """A scipy QMC engine seeded by ``rng`` (``rng=`` since scipy 1.15, ``seed=`` before)."""
    try:
        return cls(d=d, rng=rng, **kwargs)
    except TypeError:  # pragma: no cover - scipy < 1.15
        return cls(d=d, seed=rng, **kwargs)


def sample_design(axes: Sequence[Axis], n: int, design: str, seed: int | None) -> SweepDesign:
    """A space-filling sample of ``n`` points in the box of the axes' ranges.

    ``lhs``: Latin hypercube (points placed at random within their strata); ``sobol``: scrambled Sobol'
    points, ``n`` a power of 2 (their balance needs it).
    """
    from scipy.stats import qmc

    if not axes:
        raise OptionError("--vary: give at least one KEY=START:STOP to sample")
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        raise OptionError(f"--vary: {next(k for k in keys if keys.count(k) > 1)} is varied twice")
    if n < 2:
        raise OptionError(f"--sample {n}: expected at least 2 points")
    rng = np.random.default_rng(seed)
    d = len(axes)
    if design == "lhs":
        unit = _engine(qmc.LatinHypercube, d, rng).random(n)
    elif design == "sobol":
        m = int(round(math.log2(n)))
        if 2 ** m != n:
            raise OptionError(f"--sample {n} --design sobol: expected a power of 2 (e.g. {2 ** max(1, m)})")
        unit = _engine(qmc.Sobol, d, rng, scramble=True).random_base2(m)
    else:
        raise OptionError(f"--design {design!r}: expected lhs or sobol")
    lo = np.array([a.bounds[0] for a in axes])
    hi = np.array([a.bounds[1] for a in axes])
    points = qmc.scale(unit, lo, hi)
    cases = tuple(Case.of({k: float(v) for k, v in zip(keys, row, strict=True)}, index=i, point=tuple(map(float, row)))
                  for i, row in enumerate(points))
    return SweepDesign(tuple(axes), design, n, seed, cases)


def make_design(vary: Sequence[str], problem: Problem, *, sample: int | None = None, design: str = "lhs",
                seed: int | None = None) -> SweepDesign:
    """Parse ``--vary`` options into a grid (no ``sample``) or a sample of ``sample`` points."""
    if sample is None:
        return grid_design([parse_axis(v, problem) for v in vary])
    return sample_design([parse_axis(v, problem, sampled=True) for v in vary], sample, design, seed)


def check_cases(problem: Problem, design: SweepDesign) -> None:
    """Resolve every case before any work, so a bad value is a clear error (exit code 2)."""
    for case in design.cases:
        case.resolve(problem, origin=f"--vary ({case.label()})")


#: Figures a sweep's report shows by task (all figures are in the exported table).
REPORT_FIGURES = {
    "simulate": ("measuring_time_s", "window_end_reason", "peak_velocity_m_per_s", "end_velocity_m_per_s",
                 "max_acceleration_m_per_s2", "min_dp_pa", "max_dp_pa"),
    "optimize": ("measuring_time_s", "verified", "best_constant_measuring_time_s", "gain_vs_best_constant",
                 "kinematic_bound_s", "fraction_of_kinematic_bound"),
}


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep.

    Attributes
    ----------
    problem : the base problem.
    design : the cases and how they were made.
    study : the engine's result, one :class:`fcopt.studies.engine.CaseResult` per case.
    """

    problem: Problem
    design: SweepDesign
    study: StudyResult

    @property
    def task_name(self) -> str:
        """The task's name."""
        return str(self.study.task.get("task", ""))

    def values(self, key: str) -> list:
        """The varied key's value in each case."""
        return [dict(c.case.overrides).get(key) for c in self.study.cases]

    def figure(self, name: str) -> np.ndarray:
        """A figure over the cases (nan where a case has none)."""
        return self.study.figure(name)

    def grid(self, name: str) -> np.ndarray:
        """A figure on the grid (shape :attr:`SweepDesign.shape`); grids only."""
        if self.design.design != "grid":
            raise ValueError("grid(): the sweep is a sample, not a grid")
        return self.figure(name).reshape(self.design.shape)

    def report_figures(self) -> tuple[str, ...]:
        """The figures shown in reports (those the cases have)."""
        names = REPORT_FIGURES.get(self.task_name) or tuple(
            k for k in (self.study.cases[0].figures if self.study.cases else {}))[:6]
        present = set().union(*(c.figures for c in self.study.cases)) if self.study.cases else set()
        return tuple(n for n in names if n in present)

    def summary(self) -> dict:
        """JSON-safe summary with provenance (``summary.json``)."""
        from fcopt.results import provenance

        s = self.study
        prov = provenance(self.problem, wall_time_s=s.wall_time_s)
        prov["dask_workers"] = s.workers
        ok = self.figure("measuring_time_s")
        best = int(np.nanargmax(ok)) if np.isfinite(ok).any() else None
        return {
            "command": "sweep",
            "problem": self.problem.name,
            "task": dict(s.task),
            "design": self.design.to_dict(),
            "n_cases": len(s.cases),
            "n_computed": s.n_computed,
            "n_reused": s.n_reused,
            "statuses": s.statuses(),
            "best_case": None if best is None else {
                "case": best, "overrides": dict(s.cases[best].case.overrides),
                "measuring_time_s": float(ok[best])},
            "failures": [{"case": i, "overrides": dict(c.case.overrides), "status": c.status, "message": c.message}
                         for i, c in enumerate(s.cases) if not c.ok],
            "store": s.store.name,
            "provenance": prov,
        }

    def markdown(self) -> str:
        """The results as a Markdown table (``summary.md``)."""
        keys = [a.key for a in self.design.axes]
        figs = [f for f in self.report_figures() if f not in keys]
        lines = [f"# fcopt sweep {self.problem.name}: {self.task_name}, {self.design.design}, "
                 f"{len(self.study.cases)} cases", "",
                 "| " + " | ".join(keys + figs + ["status"]) + " |",
                 "| " + " | ".join("---" for _ in keys + figs + ["status"]) + " |"]
        for c in self.study.cases:
            over = dict(c.case.overrides)
            cells = [_fmt(over.get(k)) for k in keys] + [_fmt(c.figures.get(f)) for f in figs]
            status = c.status if not c.message else f"{c.status}: {c.message.splitlines()[0][:80]}"
            lines.append("| " + " | ".join(cells + [status.replace("|", "/")]) + " |")
        st = self.study.statuses()
        lines += ["", "Statuses: " + ", ".join(f"{k} {v}" for k, v in st.items()) + "."]
        return "\n".join(lines) + "\n"


def _fmt(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return "nan" if not math.isfinite(value) else f"{value:.4g}"
    return str(value)


def run_sweep(problem: Problem, design: SweepDesign, task, engine, *, command: str = "",
              series: bool = True) -> SweepResult:
    """Run the cases of ``design`` with ``task`` on ``engine`` (:class:`fcopt.studies.engine.StudyEngine`);
    ``series=False`` leaves the cases' time series in the store."""
    study = engine.run(problem, design.cases, task, command=command, definition={"sweep": design.to_dict()},
                       series=series)
    return SweepResult(problem=problem, design=design, study=study)


__all__ = ["Axis", "DESIGNS", "REPORT_FIGURES", "SweepDesign", "SweepResult", "check_cases", "grid_design",
           "make_design", "parse_axis", "run_sweep", "sample_design"]
