"""Uncertainty of rig coefficients for studies: from the problem's ``[uncertainty]`` or a fit.

``fcopt fit`` writes ``fitted.toml`` (values) beside ``fit.json`` (standard errors and, per fit,
the correlations of its free parameters). :func:`fit_uncertainty` reads the fit's covariance
from there; :func:`with_fit_uncertainty` puts it on top of a problem's ``[uncertainty]`` (the
fit's entries replace those of the keys it fitted). A ``[uncertainty]`` table inside a
``--params`` fragment is merged by :func:`fcopt.problem.load_problem` itself.

Draws use the Cholesky factor of each group of correlated keys (keys that no correlation
links form groups of one), so that groups are independent of each other: the variance-based
indices of :mod:`fcopt.studies.sensitivity` are defined per group.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from fcopt.errors import DataFileError, InputError
from fcopt.problem import Correlation, Problem, StandardUncertainty, UncertaintySection, check_uncertain_key


def fit_uncertainty(params_path: str | Path, problem: Problem) -> UncertaintySection | None:
    """The covariance of the fit whose ``fitted.toml`` is ``params_path`` (None without a
    ``fit.json`` beside it).

    Standard errors of every fitted problem key (a key without one is an error); correlations
    within each fit from its ``correl``; different fits are independent.
    """
    params_path = Path(params_path)
    fit_json = params_path.with_name("fit.json")
    if not fit_json.is_file():
        return None
    try:
        data = json.loads(fit_json.read_text(encoding="utf-8"))
        parameters = data["parameters"]
        fits = data.get("fits", [])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataFileError(f"{fit_json}: not a fit.json of fcopt fit ({exc})") from None
    where = f"{fit_json}: parameters"
    entries = []
    for key, p in parameters.items():
        if not isinstance(p, dict) or not p.get("in_problem", True):
            continue
        check_uncertain_key(key, where)
        stderr = p.get("stderr")
        if not isinstance(stderr, (int, float)) or not math.isfinite(stderr) or stderr <= 0:
            raise DataFileError(f"{where} {key}: the fit gives no standard error ({stderr!r}); it cannot be sampled")
        entries.append(StandardUncertainty(key, standard=float(stderr),
                                           reason=f"standard error of the {p.get('source', 'fit')} fit ({fit_json})"))
    known = {e.key for e in entries}
    correlations: dict[frozenset, Correlation] = {}
    for fit in fits:
        correl = (fit.get("result") or {}).get("correl") or {}
        for a, row in correl.items():
            for b, r in (row or {}).items():
                if a in known and b in known and a != b and r is not None:
                    pair = frozenset((a, b))
                    correlations.setdefault(pair, Correlation((a, b), float(r), f"{fit.get('law', 'fit')} fit"))
    section = UncertaintySection(tuple(entries), tuple(correlations.values()))
    _check_psd(section, str(fit_json))
    return section


def _check_psd(section: UncertaintySection, origin: str) -> None:
    if section.correlations:
        keys = sorted({k for c in section.correlations for k in c.keys})
        eig = np.linalg.eigvalsh(section.correlation_matrix(keys))
        if eig[0] < -1e-8:    # correlations written to 16 digits from a covariance
            raise DataFileError(f"{origin}: the correlations of {', '.join(keys)} are not positive semi-definite")


def with_fit_uncertainty(problem: Problem, params_files: Sequence[str | Path]) -> Problem:
    """``problem`` with the covariance of every fit among ``params_files`` on its ``[uncertainty]``."""
    section = problem.uncertainty
    for path in params_files:
        fit = fit_uncertainty(path, problem)
        if fit is not None:
            section = section.merged(fit)
    return dataclasses.replace(problem, uncertainty=section)


@dataclass(frozen=True)
class UncertainInputs:
    """The uncertain keys of a study with their distribution.

    Attributes
    ----------
    keys : the keys, in order.
    nominal : their values in the problem.
    standard : their absolute standard uncertainties.
    correlation : their correlation matrix.
    groups : indices of the keys in each group of correlated keys.
    """

    keys: tuple[str, ...]
    nominal: np.ndarray
    standard: np.ndarray
    correlation: np.ndarray
    groups: tuple[tuple[int, ...], ...]

    @property
    def group_names(self) -> tuple[str, ...]:
        """One name per group: its key, or its keys joined by ' + '."""
        return tuple(" + ".join(self.keys[i] for i in g) for g in self.groups)

    def values(self, z: np.ndarray) -> np.ndarray:
        """Key values from independent standard normals ``z`` (rows: draws; columns: keys)."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        x = np.empty_like(z)
        for g in self.groups:
            g = list(g)
            x[:, g] = z[:, g] @ _factor(self.correlation[np.ix_(g, g)]).T
        return self.nominal + self.standard * x


def _factor(r: np.ndarray) -> np.ndarray:
    """A factor L with L L^T = r (Cholesky, or the symmetric square root if r is singular)."""
    try:
        return np.linalg.cholesky(r)
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(r)
        return v * np.sqrt(np.clip(w, 0.0, None))


def uncertain_inputs(problem: Problem, keys: Sequence[str] | None = None) -> UncertainInputs:
    """The distribution of ``keys`` (default: every key of the problem's ``[uncertainty]``)."""
    unc = problem.uncertainty
    keys = tuple(unc.keys if not keys else keys)
    if not keys:
        raise InputError(f"{problem.source or problem.name}: [uncertainty] is empty; give standard uncertainties "
                         f"of the rig coefficients (docs/problem-files.md) or --params fitted.toml of a fit")
    missing = [k for k in keys if k not in unc.keys]
    if missing:
        raise InputError(f"--keys {missing[0]}: no standard uncertainty in [uncertainty] "
                         f"(known: {', '.join(unc.keys)})")
    r = unc.correlation_matrix(keys)
    n = len(keys)
    parent = list(range(n))

    def find(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            if r[i, j] != 0:
                parent[find(j)] = find(i)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    return UncertainInputs(keys=keys, nominal=np.array([float(problem.get(k)) for k in keys]),
                           standard=np.array([unc.get(k).value(problem) for k in keys]), correlation=r,
                           groups=tuple(tuple(g) for g in groups.values()))


__all__ = ["UncertainInputs", "fit_uncertainty", "uncertain_inputs", "with_fit_uncertainty"]
