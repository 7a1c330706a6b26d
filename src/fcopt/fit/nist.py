"""NIST StRD nonlinear-regression datasets: reader, the 27 models as CasADi laws, digits.

The Statistical Reference Datasets (https://www.itl.nist.gov/div898/strd/) certify
parameter values and standard errors to 11 significant digits for 27 problems of graded
difficulty, with two starting points each. They validate :mod:`fcopt.fit.core`; this
module knows nothing about the Flow Comparator.
"""

from __future__ import annotations

import math
import re
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from fcopt.errors import DataFileError, InputError
from fcopt.fit.core import FitResult, curve_fit

__all__ = [
    "NIST_MODELS",
    "NistDataset",
    "NistModel",
    "fit_nist",
    "matching_digits",
    "read_strd",
]

# NIST writes Roszman1's pi to 31 digits; math.pi is the double nearest to it.
_PI = math.pi


@dataclass(frozen=True, eq=False)
class NistDataset:
    """One StRD nonlinear-regression file.

    Attributes
    ----------
    name : str
        Dataset name (file stem), e.g. ``"MGH09"``.
    x : numpy.ndarray
        Predictors, shape (n,) or (n, k).
    y : numpy.ndarray
        Responses, shape (n,).
    starts : tuple of two mappings
        NIST's start 1 and start 2, parameter name (``b1``...) -> value.
    certified_values, certified_stderr : mapping of str to float
        Certified parameter values and their standard deviations.
    residual_sum_of_squares, residual_sd : float
        Certified residual sum of squares and residual standard deviation.
    dof : int
        Degrees of freedom (observations minus parameters).
    model : str
        The model formula as NIST writes it.
    """

    name: str
    x: np.ndarray
    y: np.ndarray
    starts: tuple[Mapping[str, float], Mapping[str, float]]
    certified_values: Mapping[str, float]
    certified_stderr: Mapping[str, float]
    residual_sum_of_squares: float
    residual_sd: float
    dof: int
    model: str


def _header_number(text: str, label: str, path: Path) -> str:
    match = re.search(rf"^\s*{re.escape(label)}:?\s+(\S+)\s*$", text, flags=re.MULTILINE)
    if match is None:
        raise DataFileError(f"{path}: no '{label}' line")
    return match.group(1)


def read_strd(path: str | Path) -> NistDataset:
    """Read a NIST StRD nonlinear-regression ``.dat`` file.

    Parameters
    ----------
    path : str or Path
        The ``.dat`` file.

    Returns
    -------
    NistDataset

    Raises
    ------
    DataFileError
        If the file does not follow the StRD layout.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii")
    except OSError as exc:
        raise DataFileError(f"{path}: cannot read ({exc.strerror})") from None
    lines = text.splitlines()
    span = re.search(r"Data\s+\(lines\s+(\d+)\s+to\s+(\d+)\)", text)
    if span is None:
        raise DataFileError(f"{path}: no 'Data (lines a to b)' entry in the header")
    first, last = int(span.group(1)), int(span.group(2))
    try:
        rows = [[float(tok) for tok in line.split()] for line in lines[first - 1 : last]]
        data = np.array(rows, dtype=float)
    except ValueError:
        raise DataFileError(f"{path}: non-numeric or ragged data in lines {first} to {last}") from None
    if data.ndim != 2 or data.shape[0] != last - first + 1 or data.shape[1] < 2:
        raise DataFileError(f"{path}: expected columns 'y x...' in lines {first} to {last}")

    starts: tuple[dict[str, float], dict[str, float]] = ({}, {})
    cert_values: dict[str, float] = {}
    cert_stderr: dict[str, float] = {}
    number = r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
    param_line = re.compile(rf"^\s*(b\d+)\s*=\s*{number}\s+{number}\s+{number}\s+{number}\s*$")
    for line in lines[: first - 1]:
        match = param_line.match(line)
        if match:
            name = match.group(1)
            starts[0][name] = float(match.group(2))
            starts[1][name] = float(match.group(3))
            cert_values[name] = float(match.group(4))
            cert_stderr[name] = float(match.group(5))
    if not cert_values:
        raise DataFileError(f"{path}: no parameter lines 'bN = start1 start2 value stderr'")

    model_block = re.search(r"^Model:(.*?)^\s*Starting [Vv]alues", text, flags=re.MULTILINE | re.DOTALL)
    model = ""
    if model_block is not None:
        formula = [ln.strip() for ln in model_block.group(1).splitlines()[2:] if ln.strip()]
        model = " ".join(formula)
    try:
        rss = float(_header_number(text, "Residual Sum of Squares", path))
        rsd = float(_header_number(text, "Residual Standard Deviation", path))
        dof = int(_header_number(text, "Degrees of Freedom", path))
    except ValueError:
        raise DataFileError(f"{path}: malformed certified statistics") from None
    x = data[:, 1] if data.shape[1] == 2 else data[:, 1:]
    frozen = types.MappingProxyType
    return NistDataset(
        name=path.stem,
        x=x,
        y=data[:, 0],
        starts=(frozen(starts[0]), frozen(starts[1])),
        certified_values=frozen(cert_values),
        certified_stderr=frozen(cert_stderr),
        residual_sum_of_squares=rss,
        residual_sd=rsd,
        dof=dof,
        model=model,
    )


@dataclass(frozen=True)
class NistModel:
    """A StRD model as a CasADi law, with the transform NIST applies to the response.

    Attributes
    ----------
    law : callable
        ``law(x, p)`` as :func:`fcopt.fit.curve_fit` expects it.
    response : callable or None
        Applied to y before fitting (Nelson's model is written for log y).
    """

    law: Callable[[Any, Mapping[str, Any]], Any]
    response: Callable[[np.ndarray], np.ndarray] | None = None


def _exp3(x: Any, p: Mapping[str, Any]) -> Any:  # Lanczos1-3
    return p["b1"] * ca.exp(-p["b2"] * x) + p["b3"] * ca.exp(-p["b4"] * x) + p["b5"] * ca.exp(-p["b6"] * x)


def _gauss(x: Any, p: Mapping[str, Any]) -> Any:  # Gauss1-3
    return (
        p["b1"] * ca.exp(-p["b2"] * x)
        + p["b3"] * ca.exp(-((x - p["b4"]) ** 2) / p["b5"] ** 2)
        + p["b6"] * ca.exp(-((x - p["b7"]) ** 2) / p["b8"] ** 2)
    )


def _cubic_cubic(x: Any, p: Mapping[str, Any]) -> Any:  # Hahn1, Thurber
    num = p["b1"] + p["b2"] * x + p["b3"] * x**2 + p["b4"] * x**3
    return num / (1 + p["b5"] * x + p["b6"] * x**2 + p["b7"] * x**3)


def _chwirut(x: Any, p: Mapping[str, Any]) -> Any:  # Chwirut1-2
    return ca.exp(-p["b1"] * x) / (p["b2"] + p["b3"] * x)


def _exp_rise(x: Any, p: Mapping[str, Any]) -> Any:  # BoxBOD, Misra1a
    return p["b1"] * (1 - ca.exp(-p["b2"] * x))


def _enso(x: Any, p: Mapping[str, Any]) -> Any:
    w = 2 * _PI * x
    return (
        p["b1"]
        + p["b2"] * ca.cos(w / 12)
        + p["b3"] * ca.sin(w / 12)
        + p["b5"] * ca.cos(w / p["b4"])
        + p["b6"] * ca.sin(w / p["b4"])
        + p["b8"] * ca.cos(w / p["b7"])
        + p["b9"] * ca.sin(w / p["b7"])
    )


#: The 27 StRD models, written once each with CasADi operations (formulas as in the files).
NIST_MODELS: Mapping[str, NistModel] = types.MappingProxyType(
    {
        "Bennett5": NistModel(lambda x, p: p["b1"] * (p["b2"] + x) ** (-1 / p["b3"])),
        "BoxBOD": NistModel(_exp_rise),
        "Chwirut1": NistModel(_chwirut),
        "Chwirut2": NistModel(_chwirut),
        "DanWood": NistModel(lambda x, p: p["b1"] * x ** p["b2"]),
        "ENSO": NistModel(_enso),
        "Eckerle4": NistModel(
            lambda x, p: (p["b1"] / p["b2"]) * ca.exp(-0.5 * ((x - p["b3"]) / p["b2"]) ** 2)
        ),
        "Gauss1": NistModel(_gauss),
        "Gauss2": NistModel(_gauss),
        "Gauss3": NistModel(_gauss),
        "Hahn1": NistModel(_cubic_cubic),
        "Kirby2": NistModel(
            lambda x, p: (p["b1"] + p["b2"] * x + p["b3"] * x**2) / (1 + p["b4"] * x + p["b5"] * x**2)
        ),
        "Lanczos1": NistModel(_exp3),
        "Lanczos2": NistModel(_exp3),
        "Lanczos3": NistModel(_exp3),
        "MGH09": NistModel(lambda x, p: p["b1"] * (x**2 + x * p["b2"]) / (x**2 + x * p["b3"] + p["b4"])),
        "MGH10": NistModel(lambda x, p: p["b1"] * ca.exp(p["b2"] / (x + p["b3"]))),
        "MGH17": NistModel(
            lambda x, p: p["b1"] + p["b2"] * ca.exp(-x * p["b4"]) + p["b3"] * ca.exp(-x * p["b5"])
        ),
        "Misra1a": NistModel(_exp_rise),
        "Misra1b": NistModel(lambda x, p: p["b1"] * (1 - (1 + p["b2"] * x / 2) ** (-2))),
        "Misra1c": NistModel(lambda x, p: p["b1"] * (1 - (1 + 2 * p["b2"] * x) ** (-0.5))),
        "Misra1d": NistModel(lambda x, p: p["b1"] * p["b2"] * x * ((1 + p["b2"] * x) ** (-1))),
        "Nelson": NistModel(
            lambda x, p: p["b1"] - p["b2"] * x[:, 0] * ca.exp(-p["b3"] * x[:, 1]), response=np.log
        ),
        "Rat42": NistModel(lambda x, p: p["b1"] / (1 + ca.exp(p["b2"] - p["b3"] * x))),
        "Rat43": NistModel(lambda x, p: p["b1"] / ((1 + ca.exp(p["b2"] - p["b3"] * x)) ** (1 / p["b4"]))),
        "Roszman1": NistModel(lambda x, p: p["b1"] - p["b2"] * x - ca.atan(p["b3"] / (x - p["b4"])) / _PI),
        "Thurber": NistModel(_cubic_cubic),
    }
)


def fit_nist(dataset: NistDataset, start: int, **options: Any) -> FitResult:
    """Fit a StRD dataset from NIST's start 1 or 2 with :func:`fcopt.fit.curve_fit`.

    Parameters
    ----------
    dataset : NistDataset
        As read by :func:`read_strd`; its name selects the model in NIST_MODELS.
    start : {1, 2}
        NIST's starting point.
    **options
        Passed to :func:`fcopt.fit.curve_fit` (e.g. ``polish=False``).

    Returns
    -------
    FitResult
    """
    if dataset.name not in NIST_MODELS:
        raise InputError(f"dataset: no StRD model named {dataset.name!r}")
    if start not in (1, 2):
        raise InputError(f"start: expected 1 or 2, got {start!r}")
    model = NIST_MODELS[dataset.name]
    y = dataset.y if model.response is None else model.response(dataset.y)
    return curve_fit(model.law, dataset.x, y, dict(dataset.starts[start - 1]), **options)


def matching_digits(value: float, certified: float, *, cap: float = 15.0) -> float:
    """Number of matching significant digits, ``-log10(|value - certified| / |certified|)``.

    As in lmfit's ``tests/test_NIST_Strd.py`` but signed (a wrong sign counts as 0 digits
    or fewer) and not rounded; capped at ``cap`` (the resolution of doubles), nan if
    ``value`` is not finite.

    Parameters
    ----------
    value, certified : float
        Computed and certified numbers (certified non-zero).
    cap : float
        Upper limit, reached when the two agree exactly.
    """
    if certified == 0.0:
        raise InputError("certified: must be non-zero to count relative digits")
    if not math.isfinite(value):
        return math.nan
    error = abs(value - certified)
    if error == 0.0:
        return cap
    return min(cap, -math.log10(error / abs(certified)))
