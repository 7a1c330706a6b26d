"""Monte Carlo over the rig: draws from ``[uncertainty]``, schedules simulated through the engine.

Each draw is a rig: every uncertain key at ``nominal + u (L z)`` with z independent standard
normals from ``numpy.random.default_rng(seed)`` and L the Cholesky factor of each group of
correlated keys (:mod:`fcopt.studies.uncertainty`), clipped to the key's valid range. The
same seed gives the same draws. Every schedule is simulated on every draw on the problem's
grid by the studies engine (cases stored, reused on a rerun); a run that fails measures
nothing (T = 0).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from fcopt.problem import Problem
from fcopt.studies.cases import Case
from fcopt.studies.engine import StudyEngine
from fcopt.studies.tasks import FunctionTask, SimulateTask, simulation_figures
from fcopt.studies.uncertainty import UncertainInputs, uncertain_inputs


@dataclass(frozen=True)
class Draws:
    """The drawn rigs.

    Attributes
    ----------
    seed : the seed.
    inputs : the uncertain keys and their distribution.
    z : independent standard normals (rows: draws).
    values : the keys' values (rows: draws), clipped to each key's range.
    cases : one case per draw.
    clipped : per key, how many draws were clipped.
    """

    seed: int
    inputs: UncertainInputs
    z: np.ndarray
    values: np.ndarray
    cases: tuple[Case, ...]
    clipped: dict


def draw_rigs(problem: Problem, n: int, seed: int, keys: Sequence[str] | None = None) -> Draws:
    """``n`` rigs drawn from the problem's uncertainty (reproducible from ``seed``)."""
    from fcopt.design.robust import clipped_values
    from fcopt.errors import OptionError

    if n < 1:
        raise OptionError(f"--draws {n}: expected at least 1")
    inputs = uncertain_inputs(problem, keys)
    z = np.random.default_rng(seed).standard_normal((n, len(inputs.keys)))
    raw = inputs.values(z)
    values = clipped_values(problem, inputs, z)
    clipped = {k: int(np.sum(values[:, j] != raw[:, j])) for j, k in enumerate(inputs.keys)
               if np.any(values[:, j] != raw[:, j])}
    cases = tuple(Case.of({k: float(v) for k, v in zip(inputs.keys, row, strict=True)}, draw=i)
                  for i, row in enumerate(values))
    return Draws(seed, inputs, z, values, cases, clipped)


@dataclass(frozen=True)
class Distribution:
    """The measuring times of one schedule over the draws.

    Attributes
    ----------
    label : the schedule's name in the report.
    describe : what the schedule is.
    measuring_time_s : one value per draw (0 where the run failed).
    n_failed : runs that failed.
    required_s : the measuring time a calibration point needs.
    limited_by : per draw, the condition of the valid window that bounds its window
        (``MeasuringWindow.window_limited_by``; "run failed" where the run failed; empty if not
        recorded).
    """

    label: str
    describe: str
    measuring_time_s: np.ndarray
    n_failed: int
    required_s: float
    limited_by: tuple[str, ...] = ()

    def percentile(self, q: float) -> float:
        """The q-th percentile (linear interpolation between order statistics)."""
        return float(np.percentile(self.measuring_time_s, q))

    @property
    def p5(self) -> float:
        return self.percentile(5.0)

    def percentile_interval(self, q: float = 5.0, level: float = 0.95) -> tuple[float, float, float]:
        """Distribution-free confidence interval of the q-th percentile: (low, high, coverage).

        Order statistics X_(r) <= X_(s) (1-based) with r, s from the binomial distribution of
        the number of draws below the percentile, B ~ Bin(n, q/100): the interval holds the
        true percentile with probability P(r <= B < s) (``coverage``, at least ``level`` unless
        the draws are too few, then the sample's extremes and their own coverage).
        """
        from scipy.stats import binom

        t = np.sort(self.measuring_time_s)
        n, prob, alpha = t.size, q / 100.0, 1.0 - level
        r = max(1, int(binom.ppf(alpha / 2.0, n, prob)))
        s = min(n, int(binom.ppf(1.0 - alpha / 2.0, n, prob)) + 1)
        coverage = float(binom.cdf(s - 1, n, prob) - binom.cdf(r - 1, n, prob))
        return float(t[r - 1]), float(t[s - 1]), coverage

    @property
    def p50(self) -> float:
        return self.percentile(50.0)

    @property
    def p95(self) -> float:
        return self.percentile(95.0)

    @property
    def share_required(self) -> float:
        """Share of the draws that keep at least the required measuring time."""
        return float(np.mean(self.measuring_time_s >= self.required_s))

    @property
    def short_limited_by(self) -> dict[str, int]:
        """What bounds the windows shorter than the required time: condition -> number of draws,
        most frequent first (what a metrologist would change to lift the low percentiles)."""
        if not self.limited_by:
            return {}
        short = [why for why, t in zip(self.limited_by, self.measuring_time_s, strict=True) if t < self.required_s]
        return dict(Counter(short).most_common())

    def to_dict(self) -> dict:
        """JSON-safe figures."""
        t = self.measuring_time_s
        lo, hi, coverage = self.percentile_interval()
        return {"label": self.label, "schedule": self.describe, "n": int(t.size), "n_failed": self.n_failed,
                "p5_s": self.p5, "p50_s": self.p50, "p95_s": self.p95, "mean_s": float(np.mean(t)),
                "min_s": float(np.min(t)), "max_s": float(np.max(t)), "required_s": self.required_s,
                "share_at_least_required": self.share_required, "short_windows_limited_by": self.short_limited_by,
                "p5_interval_s": [lo, hi], "p5_interval_coverage": coverage}


@dataclass(frozen=True)
class MonteCarloResult:
    """Every schedule's distribution over the same draws."""

    draws: Draws
    distributions: tuple[Distribution, ...]
    wall_time_s: float

    def get(self, label: str) -> Distribution:
        """The distribution of ``label``."""
        for d in self.distributions:
            if d.label == label:
                return d
        raise KeyError(label)

    def table(self) -> dict[str, np.ndarray]:
        """Columns of ``montecarlo.csv``: draw, the keys' values, T of each schedule."""
        cols: dict[str, np.ndarray] = {"draw": np.arange(len(self.draws.cases))}
        for j, k in enumerate(self.draws.inputs.keys):
            cols[k] = self.draws.values[:, j]
        for d in self.distributions:
            cols[f"T_{d.label}_s"] = d.measuring_time_s
            if d.limited_by:
                cols[f"limited_by_{d.label}"] = np.asarray(d.limited_by, dtype=object)
        return cols

    def summary(self) -> dict:
        """JSON-safe summary."""
        return {"n_draws": len(self.draws.cases), "seed": self.draws.seed, "keys": list(self.draws.inputs.keys),
                "standard_uncertainties": dict(zip(self.draws.inputs.keys, self.draws.inputs.standard.tolist(),
                                                   strict=True)),
                "clipped": self.draws.clipped, "distributions": [d.to_dict() for d in self.distributions],
                "wall_time_s": self.wall_time_s}


def feedback_case(problem: Problem, *, schedule, kp_v_per_pa: float, ki_v_per_pa_s: float, start_position_m: float,
                  seed: int):
    """One closed-loop run (a study task function: module level, sent to workers by name)."""
    from fcopt.simulate.feedback import FeedbackGains, simulate_feedback

    return simulate_feedback(problem, schedule, FeedbackGains(kp_v_per_pa, ki_v_per_pa_s),
                             start_position_m=start_position_m, seed=seed)


def feedback_task(schedule, gains, start_position_m: float, seed: int) -> FunctionTask:
    """The study task of the dp loop on ``schedule``."""
    return FunctionTask("feedback", feedback_case, simulation_figures,
                        {"schedule": schedule, "kp_v_per_pa": float(gains.kp_v_per_pa),
                         "ki_v_per_pa_s": float(gains.ki_v_per_pa_s), "start_position_m": float(start_position_m),
                         "seed": int(seed)})


def monte_carlo(problem: Problem, engine: StudyEngine, tasks: Mapping[str, tuple[str, Any]], draws: Draws, *,
                command: str = "", stage: Callable[[str], None] | None = None) -> MonteCarloResult:
    """Every task on every draw.

    Parameters
    ----------
    problem : the nominal problem.
    engine : the studies engine.
    tasks : label -> (description, schedule or task): a schedule is simulated open loop
        (:class:`SimulateTask`), a task runs as given.
    draws : from :func:`draw_rigs`.
    command : the command line, for the store.
    stage : called with each label before its runs.
    """
    t0 = time.perf_counter()
    say = stage or (lambda label: None)
    out = []
    for label, (describe, what) in tasks.items():
        task = what if hasattr(what, "spec") else SimulateTask(schedule=what, series_step_s=0.0)
        say(label)
        study = engine.run(problem, list(draws.cases), task, command=command, series=False,
                           definition={"montecarlo": label, "n": len(draws.cases), "seed": draws.seed})
        t = np.asarray(study.figure("measuring_time_s"), dtype=float)
        failed = ~np.isfinite(t)
        why = tuple("run failed" if bad else str(c.figure("window_limited_by", "")) for c, bad in
                    zip(study.cases, failed, strict=True))
        out.append(Distribution(label, describe, np.where(failed, 0.0, t), int(np.sum(failed)),
                                problem.robust.required_measuring_time_s, why))
    return MonteCarloResult(draws, tuple(out), time.perf_counter() - t0)


__all__ = ["Distribution", "Draws", "MonteCarloResult", "draw_rigs", "feedback_case", "feedback_task",
           "monte_carlo"]
