"""Sensitivity of the optimum: dT*/dp of the optimal measuring time for the rig coefficients.

The measuring-time NLP (:class:`~fcopt.design.collocation.MeasuringTimeOCP`) takes the rig
coefficients and the initial state as its parameter vector ``p``, so its optimum is a function
``T*(p)`` whose derivative needs no re-optimisation:

1. The verified optimum (:func:`~fcopt.design.optimize.optimize_problem`) is solved again on
   its own mesh to a tight tolerance (:data:`TIGHT_IPOPT`), warm-started from itself.
2. :func:`fcopt.ocp.sensitivity.parametric_sensitivity` gives ``dJ*/dp`` by the envelope
   theorem (the multipliers of the parameters) and the primal sensitivity ``dw*/dp`` of the
   KKT system, with strict complementarity and LICQ checked. The objective is ``J = -T + W``,
   ``W = dp_weight_s x`` the integral of ``(dp/dp_max)^2`` over the window, so

       dT*/dp = -dJ*/dp + dW*/dp

   with ``dJ*/dp`` from the envelope theorem (exact for the NLP) and the penalty's ``dW*/dp``
   (``W* ~ 3e-4 s`` on prototype-116) from the primal sensitivity. The primal sensitivity alone
   (``dT_dp_kkt``) is reported too: where weakly active inequalities and a dependent active row
   leave the active set of the KKT system uncertain, its ``dw*/dp`` errs along directions that
   change T and J alike; the penalty's small gradient makes that error small in ``dW*/dp``
   (on prototype-116, nine keys checked, the pure primal dT*/dp is off by up to 12 % of the
   central differences, the combination by at most 0.5 %).
3. A problem key reaches ``p`` directly (its own entry) and through the initial state, the
   steady state of the held piston, which depends on most coefficients: ``dp/dkey`` is a
   central difference of that map (:data:`MAP_STEP`, a root solve per side, no
   optimisation), and ``dT*/dkey = dT*/dp . dp/dkey``.
4. For the keys with the largest elasticities, central differences of warm-started
   re-optimisations check both derivatives (:data:`FD_STEP`, agreement within
   :data:`AGREEMENT`, or the reason why not).

Only keys that enter the NLP through ``p`` alone are NLP parameters (:func:`nlp_parameter_keys`):
not the build's reference state, and keys that also set variable bounds only where those bounds
are inactive at the optimum; the others are listed with the reason. The derivatives are of the NLP's T* on its coarse optimisation grid; the verified
measuring time (simulation on the problem's grid) differs from it by the verification's spread.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from fcopt.errors import InputError, ProblemFileError, SolverError
from fcopt.problem import Problem

#: IPOPT options of the tight re-solves: tol 1e-9 resolves T* to ~1e-8 s (the default 1e-6 leaves
#: ~2e-4 of T, the size of a 1e-3 step's effect); a small initial barrier parameter and bound push
#: keep the warm start. The barrier starts at the tolerance itself: from mu 1e-7 the monotone
#: barrier first converges its own subproblem and then, at mu 1e-10, wanders for 200 iterations to
#: the same optimum (prototype-116: 231 iterations, 42 s; from 1e-9: 50 iterations, 9.4 s, the same
#: J* to 1e-9).
TIGHT_IPOPT = {"tol": 1e-9, "mu_init": 1e-9, "bound_push": 1e-8, "bound_frac": 1e-8}
#: Relative step of the central differences of the parameter map (initial state): the steady
#: state is solved to 1e-11 (scaled), so the difference quotient is good to ~1e-6.
MAP_STEP = 1e-5
#: Relative step of the finite-difference check by re-optimisation. On prototype-116 with
#: TIGHT_IPOPT, central differences at 1e-2 and 1e-3 agree to 0.1 %, forward and backward ones
#: at 1e-3 to 0.7 %.
FD_STEP = 1e-3
#: Keys checked by finite differences (the largest elasticities).
FD_KEYS = 5
#: Agreement asked of the derivatives with the central differences.
AGREEMENT = 0.05
#: Steps of T below this fraction of T* are at the solver's resolution.
RESOLUTION = 1e-7


def nlp_parameter_keys(problem: Problem | None = None) -> tuple[tuple[str, ...], dict[str, str]]:
    """The rig coefficients that are NLP parameters, and the other parameter keys with why not.

    A key is an NLP parameter when a change of it changes only the NLP's parameter vector (its
    own entry and the initial state): the plant build must not read it as a constant
    (:data:`fcopt.studies.tasks.BUILD_REFERENCE_KEYS`) and neither may the measuring-time NLP
    (:attr:`MeasuringTimeOCP.PROBLEM_CONSTANT_KEYS
    <fcopt.design.collocation.MeasuringTimeOCP.PROBLEM_CONSTANT_KEYS>`). Keys that also set
    variable bounds (:attr:`~fcopt.design.collocation.MeasuringTimeOCP.BOUND_KEYS`) are listed
    here; :func:`optimum_sensitivity` keeps them only where those bounds are inactive.
    """
    from fcopt.design.collocation import MeasuringTimeOCP
    from fcopt.plant import PARAMETER_KEYS
    from fcopt.studies.tasks import BUILD_REFERENCE_KEYS

    keys, excluded = [], {}
    for k in PARAMETER_KEYS:
        if k in BUILD_REFERENCE_KEYS:
            excluded[k] = ("the plant build also reads it (the scaling of the states, the real-gas start and the "
                           "nozzle throat are set at the nominal supply state and flow)")
        elif k in MeasuringTimeOCP.PROBLEM_CONSTANT_KEYS:
            excluded[k] = "the measuring-time NLP also reads it as a constant"
        else:
            keys.append(k)
    return tuple(keys), excluded


def _active_bound(sol, kind: str, name: str) -> str:
    """Why the bounds of the variables (kind, name) are not inactive at ``sol`` ("" if they are)."""
    from fcopt.ocp.sensitivity import DEGENERACY_RATIO

    v = sol.variables
    sel = (v.name == kind) & (v.component == name) & (v.lower < v.upper)
    x, lam = sol.x[sel], sol.lam_x[sel]
    slack = np.minimum(x - v.lower[sel], v.upper[sel] - x)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r = np.where(np.isfinite(slack), np.abs(lam) / np.maximum(slack, np.finfo(float).tiny), 0.0)
    n = int(np.sum(r > 1.0 / DEGENERACY_RATIO))
    if n == 0:
        return ""
    return (f"it also sets the bounds of {kind} {name}, active or weakly active at {n} node(s) of the optimum "
            f"(a change of the bound moves T* too)")


@dataclass(frozen=True)
class DifferenceCheck:
    """Central differences of warm-started re-optimisations for one key.

    Attributes
    ----------
    step : absolute step h (``FD_STEP x |value|``).
    measuring_time_s : T* at value - h and value + h.
    objective : J* at value - h and value + h.
    status : IPOPT's status of each re-solve; ``iterations`` their iterations.
    dT_dp_central, dT_dp_forward, dT_dp_backward : difference quotients of T* (per key unit).
    dJ_dp_central : central difference of J*.
    error_T, error_J : relative differences of the reported dT*/dp and of the envelope-theorem
        dJ*/dp from the central differences; ``error_T_kkt`` of the primal sensitivity alone.
    agrees : ``error_T <= AGREEMENT`` and ``error_J <= AGREEMENT``.
    note : why not (empty when it agrees).
    wall_time_s : both re-solves.
    """

    step: float
    measuring_time_s: tuple[float, float]
    objective: tuple[float, float]
    status: tuple[str, str]
    iterations: tuple[int, int]
    dT_dp_central: float
    dT_dp_forward: float
    dT_dp_backward: float
    dJ_dp_central: float
    error_T: float
    error_J: float
    error_T_kkt: float
    agrees: bool
    note: str
    wall_time_s: float

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class OptimumKeySensitivity:
    """dT*/dp of one rig coefficient.

    Attributes
    ----------
    key, value : the problem key and its value.
    dT_dp : dT*/dp of the NLP's measuring time (s per key unit): ``-dJ_dp + dW_dp``.
    dJ_dp : dJ*/dp of the NLP objective, by the envelope theorem (lam_p).
    dW_dp : dW*/dp of the penalty through the primal sensitivity (``dJ_dp_kkt + dT_dp_kkt``).
    dT_dp_kkt, dJ_dp_kkt : dT*/dp and dJ*/dp through the primal sensitivity alone.
    elasticity : ``value / T* x dT_dp`` (relative change of T* per relative change of the key).
    elasticity_envelope : ``-value / T* x dJ_dp``.
    via_initial_state : share of ``dT_dp`` that comes through the initial state.
    standard_uncertainty : u of the key from ``[uncertainty]`` (nan without one);
        ``dT_per_u_s = dT_dp x u``.
    check : finite-difference check (None: not among the checked keys).
    """

    key: str
    value: float
    dT_dp: float
    dJ_dp: float
    dW_dp: float
    dT_dp_kkt: float
    dJ_dp_kkt: float
    elasticity: float
    elasticity_envelope: float
    via_initial_state: float
    standard_uncertainty: float
    dT_per_u_s: float
    check: DifferenceCheck | None

    def to_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k != "check"}
        d["check"] = None if self.check is None else self.check.to_dict()
        return d


@dataclass(frozen=True)
class OptimumSensitivity:
    """The sensitivity of the optimal measuring time to the rig coefficients.

    Attributes
    ----------
    problem : the problem.
    verified_measuring_time_s, verified : the optimum as :func:`optimize_problem` reports it
        (simulation on the problem grid).
    nlp_measuring_time_s, nlp_objective, penalty_s : T*, J* and W* = J* + T* of the tight NLP
        solve the derivatives are of; ``nlp_measuring_time_default_tol_s`` is T* of the optimum.
    conditions : :class:`~fcopt.ocp.sensitivity.SensitivityConditions` at that solve.
    keys : one :class:`OptimumKeySensitivity` per NLP-parameter key, largest |elasticity| first.
    excluded : the other parameter keys and why they are not NLP parameters.
    nlp_gradient : dT*/dp and dJ*/dp by NLP parameter name (the initial state included).
    optimum : the optimisation's summary (``DesignResult.summary()``).
    settings : steps, tolerances, IPOPT options; ``timing`` in s.
    optimize_result : the :class:`~fcopt.design.optimize.DesignResult` itself.
    """

    problem: Problem
    verified_measuring_time_s: float
    verified: bool
    nlp_measuring_time_s: float
    nlp_measuring_time_default_tol_s: float
    nlp_objective: float
    penalty_s: float
    conditions: object
    keys: tuple[OptimumKeySensitivity, ...]
    excluded: dict
    nlp_gradient: dict
    optimum: dict
    settings: dict
    timing: dict
    optimize_result: object = None

    @property
    def checked(self) -> tuple[OptimumKeySensitivity, ...]:
        """The keys with a finite-difference check."""
        return tuple(k for k in self.keys if k.check is not None)

    @property
    def all_agree(self) -> bool:
        """Every checked key agrees within :data:`AGREEMENT`."""
        return all(k.check.agrees for k in self.checked)

    def summary(self) -> dict:
        """JSON-safe figures (``sensitivity.json``); provenance is added by the caller."""
        return {
            "kind": "optimum",
            "problem": self.problem.name,
            "verified_measuring_time_s": self.verified_measuring_time_s,
            "verified": self.verified,
            "nlp_measuring_time_s": self.nlp_measuring_time_s,
            "nlp_measuring_time_default_tol_s": self.nlp_measuring_time_default_tol_s,
            "nlp_objective": self.nlp_objective,
            "penalty_s": self.penalty_s,
            "conditions": self.conditions.to_dict(),
            "checks_agree": self.all_agree,
            "n_checked": len(self.checked),
            "keys": [k.to_dict() for k in self.keys],
            "excluded": dict(self.excluded),
            "nlp_gradient": self.nlp_gradient,
            "settings": self.settings,
            "timing_s": self.timing,
            "optimum": self.optimum,
        }

    def table(self) -> list[dict]:
        """One row per key (``sensitivity.csv``)."""
        rows = []
        for k in self.keys:
            c = k.check
            rows.append({"key": k.key, "value": k.value, "dT_dp": k.dT_dp, "elasticity": k.elasticity,
                         "dJ_dp_envelope": k.dJ_dp, "elasticity_envelope": k.elasticity_envelope,
                         "dW_dp": k.dW_dp, "dT_dp_kkt": k.dT_dp_kkt, "via_initial_state": k.via_initial_state,
                         "standard_uncertainty": k.standard_uncertainty, "dT_per_u_s": k.dT_per_u_s,
                         "fd_dT_dp": None if c is None else c.dT_dp_central,
                         "fd_dJ_dp": None if c is None else c.dJ_dp_central,
                         "fd_error_T": None if c is None else c.error_T,
                         "fd_error_J": None if c is None else c.error_J,
                         "fd_error_T_kkt": None if c is None else c.error_T_kkt,
                         "fd_agrees": None if c is None else c.agrees, "fd_note": None if c is None else c.note})
        return rows

    def markdown(self) -> str:
        """The report's tables (``sensitivity.md``)."""
        c = self.conditions
        lines = [
            f"Optimum of {self.problem.name}: T = {self.verified_measuring_time_s:.4f} s verified by simulation "
            f"({'verified' if self.verified else 'NOT VERIFIED'}); the derivatives are of the NLP's "
            f"T* = {self.nlp_measuring_time_s:.6f} s on its optimisation grid (tight re-solve; "
            f"{self.nlp_measuring_time_default_tol_s:.6f} s at the optimiser's tolerance), objective "
            f"J* = {self.nlp_objective:.6f} = -T* + W*, penalty W* = {self.penalty_s:.3g} s.",
            "",
            "| key | value | dT*/dp | elasticity p/T·dT/dp | envelope −p/T·dJ/dp | via x0 | dT per u / s | "
            "FD check |",
            "|---|---:|---:|---:|---:|---:|---:|---|",
        ]
        for k in self.keys:
            ch = k.check
            fd = ("–" if ch is None else
                  f"{'✓' if ch.agrees else '✗'} dT {100 * ch.error_T:.2f} %, dJ {100 * ch.error_J:.2f} % "
                  f"(KKT alone: dT {100 * ch.error_T_kkt:.1f} %)"
                  + (f" ({ch.note})" if ch.note else ""))
            per_u = f"{k.dT_per_u_s:.4g}" if math.isfinite(k.dT_per_u_s) else "–"
            lines.append(f"| {k.key} | {k.value:.6g} | {k.dT_dp:.5g} | {k.elasticity:.4g} | "
                         f"{k.elasticity_envelope:.4g} | {round(100 * k.via_initial_state) + 0} % | {per_u} | {fd} |")
        lines += ["", "Conditions at the solution:", "",
                  f"- strict complementarity: {'holds' if c.strict_complementarity else 'fails'} "
                  f"({c.n_active} of {c.n_inequality} inequalities active, {c.n_weakly_active} weakly active; "
                  f"smallest active multiplier {c.smallest_active_multiplier:.3g}, smallest inactive slack "
                  f"{c.smallest_inactive_slack:.3g}, scaled)",
                  f"- LICQ: {'holds' if c.licq else 'fails'} ({c.n_active_rows} active rows over "
                  f"{c.n_free_variables} free variables; singular values {c.sigma_min:.3g} .. {c.sigma_max:.3g}, "
                  f"{c.rank_deficiency} below {1e-8:g} of the largest)",
                  f"- KKT sensitivity solve: residual {c.kkt_residual:.2g}; envelope theorem and primal sensitivity "
                  f"differ by {100 * c.envelope_mismatch:.2g} % of the largest dJ*/dp"]
        for r in c.weakly_active:
            lines.append(f"  - weakly active: {r.label}: slack {r.slack:.3g}, multiplier {r.multiplier:.3g}")
        if self.excluded:
            lines += ["", "Not NLP parameters (use `fcopt sensitivity --profile` or `fcopt sweep --task optimize`):", ""]
            lines += [f"- {k}: {why}" for k, why in self.excluded.items()]
        return "\n".join(lines)


def _resolve_keys(problem: Problem, keys: Sequence[str] | None) -> tuple[list[str], dict[str, str]]:
    allowed, excluded = nlp_parameter_keys(problem)
    if not keys:
        return list(allowed), excluded
    out = []
    for k in keys:
        problem.get(k)   # unknown section or key: a ProblemFileError naming it
        if k in excluded:
            raise InputError(f"--keys {k}: not an NLP parameter: {excluded[k]}")
        if k not in allowed:
            raise InputError(f"--keys {k}: not a coefficient of the plant model (NLP parameters: "
                             f"{', '.join(allowed)})")
        out.append(k)
    return out, {k: v for k, v in excluded.items()}


class _ParameterMap:
    """Problem key value -> the NLP's parameter vector (the entry and the steady initial state)."""

    def __init__(self, problem: Problem, mt):
        self.problem, self.mt = problem, mt
        self.plant = mt.plant

    def vector(self, key: str | None = None, value: float | None = None) -> tuple[dict, np.ndarray]:
        from fcopt.plant import steady_initial_state

        prob = self.problem if key is None else self.problem.replace(**{key: value})
        pv = self.plant.parameters(prob)
        x0 = steady_initial_state(self.plant, pv, s0_m=prob.cylinder.start_position_m).x
        return dict(zip(self.plant.parameter_names, (float(v) for v in pv), strict=True)), x0

    def full(self, key: str | None = None, value: float | None = None) -> np.ndarray:
        params, x0 = self.vector(key, value)
        return self.mt.nlp.parameter_vector(params, x0)

    def derivative(self, key: str, value: float) -> np.ndarray:
        """dp/dkey by central differences (one-sided at the end of the key's valid range)."""
        h = MAP_STEP * abs(value) if value != 0 else MAP_STEP
        sides = []
        for s in (+1, -1):
            try:
                sides.append((value + s * h, self.full(key, value + s * h)))
            except ProblemFileError:
                sides.append((value, self.full()))
        (v_hi, p_hi), (v_lo, p_lo) = sides
        if v_hi == v_lo:
            raise InputError(f"{key}: no valid value within {h:g} of {value:g} either way")
        return (p_hi - p_lo) / (v_hi - v_lo)


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b) if b != 0 else (0.0 if a == 0 else math.inf)


def _check(mt, pmap: _ParameterMap, sol, key: str, value: float, dT: float, dJ: float, dT_kkt: float,
           t0: float, conditions) -> DifferenceCheck:
    """Central differences of T* and J* by re-optimisation from ``sol`` at value -+ h."""
    h = FD_STEP * abs(value) if value != 0 else FD_STEP
    start = time.perf_counter()
    res = []
    for s in (-1, +1):
        try:
            params, x0 = pmap.vector(key, value + s * h)
        except ProblemFileError as exc:   # the end of the key's valid range or a cross-check
            nan = math.nan
            return DifferenceCheck(step=h, measuring_time_s=(nan, nan), objective=(nan, nan), status=("", ""),
                                   iterations=(0, 0), dT_dp_central=nan, dT_dp_forward=nan, dT_dp_backward=nan,
                                   dJ_dp_central=nan, error_T=nan, error_J=nan, error_T_kkt=nan, agrees=False,
                                   note=f"no central difference: {exc}", wall_time_s=time.perf_counter() - start)
        res.append(mt.nlp.solve(params=params, x0=x0, guess=sol))
    lo, hi = res
    t_lo, t_hi = lo.durations[-1], hi.durations[-1]
    central = (t_hi - t_lo) / (2 * h)
    fwd, bwd = (t_hi - t0) / h, (t0 - t_lo) / h
    dj = (hi.objective - lo.objective) / (2 * h)
    err_t, err_j = _rel(dT, central), _rel(dJ, dj)
    ok = lo.stats.success and hi.stats.success and err_t <= AGREEMENT and err_j <= AGREEMENT
    note = ""
    if not (lo.stats.success and hi.stats.success):
        note = f"a re-solve failed ({lo.stats.status}, {hi.stats.status})"
    elif not ok:
        if abs(t_hi - t_lo) < RESOLUTION * t0:
            note = (f"T* changes by {abs(t_hi - t_lo):.2g} s over ±h, at the solver's resolution "
                    f"({RESOLUTION:g} of T*)")
        elif _rel(fwd, bwd) > AGREEMENT:
            note = (f"forward and backward differences differ ({fwd:.4g}, {bwd:.4g}): the active set changes "
                    f"within ±h, T* has a kink")
        elif not (conditions.strict_complementarity and conditions.licq):
            note = "the sensitivity conditions fail at the solution (see the conditions)"
        else:
            note = "differs although the conditions hold and the differences are consistent"
    return DifferenceCheck(
        step=h, measuring_time_s=(t_lo, t_hi), objective=(lo.objective, hi.objective),
        status=(lo.stats.status, hi.stats.status), iterations=(lo.stats.iterations, hi.stats.iterations),
        dT_dp_central=central, dT_dp_forward=fwd, dT_dp_backward=bwd, dJ_dp_central=dj, error_T=err_t,
        error_J=err_j, error_T_kkt=_rel(dT_kkt, central), agrees=bool(ok), note=note,
        wall_time_s=time.perf_counter() - start)


def optimum_sensitivity(problem: Problem, *, keys: Sequence[str] | None = None,
                        fd_keys: int | Sequence[str] = FD_KEYS, options: dict | None = None, progress: Callable[[str, dict], None] | None = None,
                        optimum=None) -> OptimumSensitivity:
    """dT*/dp of the verified optimum for every rig coefficient that is an NLP parameter.

    Parameters
    ----------
    problem : the problem.
    keys : the coefficients (default: every NLP parameter, :func:`nlp_parameter_keys`).
    fd_keys : how many of the largest |elasticities| to check by re-optimisation (0: none), or
        the keys to check.
    options : collocation options (as ``fcopt optimize``).
    progress : callback(stage, info), as :func:`optimize_problem`'s.
    optimum : an :class:`~fcopt.design.optimize.DesignResult` by collocation to reuse.
    """
    from fcopt.design.collocation import MeasuringTimeOCP
    from fcopt.design.optimize import optimize_problem
    from fcopt.ocp.sensitivity import parametric_sensitivity

    key_list, excluded = _resolve_keys(problem, keys)
    if not isinstance(fd_keys, int):
        unknown = [k for k in fd_keys if k not in key_list]
        if unknown:
            raise InputError(f"fd_keys: {unknown[0]} is not among the keys studied")
    say = progress or (lambda stage, info: None)
    t_start = time.perf_counter()
    res = optimum if optimum is not None else optimize_problem(problem, method="collocation", progress=say,
                                                               options=options)
    if res.session is None:
        raise InputError("optimum_sensitivity needs an optimum by collocation")
    t_opt = time.perf_counter() - t_start
    session = res.session
    base = session.mt
    say("sensitivity", {"message": "tight re-solve of the optimum"})
    mt = MeasuringTimeOCP(problem, base.settings, base.meshes, plant=base.plant, ipopt_options=TIGHT_IPOPT)
    pmap = _ParameterMap(problem, mt)
    params, x0 = pmap.vector()
    sol = mt.nlp.solve(params=params, x0=x0, guess=session.sol)
    if not sol.stats.success:
        raise SolverError(f"{problem.name}: the tight re-solve of the optimum (tol {TIGHT_IPOPT['tol']:g}) failed "
                          f"({sol.stats.status})")
    t_tight = time.perf_counter() - t_start - t_opt
    for key in [k for k in key_list if k in MeasuringTimeOCP.BOUND_KEYS]:
        why = _active_bound(sol, *MeasuringTimeOCP.BOUND_KEYS[key])
        if why:
            key_list.remove(key)
            excluded[key] = why
    if not isinstance(fd_keys, int):
        dropped = [k for k in fd_keys if k not in key_list]
        if dropped:
            raise InputError(f"fd_keys: {dropped[0]} is not an NLP parameter at this optimum: {excluded[dropped[0]]}")
    say("sensitivity", {"message": "parametric sensitivity (KKT system, active-set checks)"})
    ps = parametric_sensitivity(mt.nlp, sol, {"T": lambda s: s.duration("measure")})
    t0 = float(sol.durations[-1])
    g_t, g_j, g_jk = ps.gradients["T"], ps.objective_gradient, ps.objective_gradient_kkt
    n_plant = len(mt.plant.parameter_names)
    t_sens = time.perf_counter() - t_start - t_opt - t_tight

    say("sensitivity", {"message": "chain rule through the initial state"})
    rows = []
    for key in key_list:
        value = float(problem.get(key))
        dp = pmap.derivative(key, value)
        dTk, dJ, dJk = float(g_t @ dp), float(g_j @ dp), float(g_jk @ dp)
        dW = dJk + dTk
        dT = -dJ + dW
        via_x0 = float((g_jk[n_plant:] + g_t[n_plant:] - g_j[n_plant:]) @ dp[n_plant:])
        try:
            u = float(problem.uncertainty.get(key).value(problem))
        except KeyError:
            u = math.nan
        rows.append(dict(key=key, value=value, dT_dp=dT, dJ_dp=dJ, dW_dp=dW, dT_dp_kkt=dTk, dJ_dp_kkt=dJk,
                         elasticity=value / t0 * dT, elasticity_envelope=-value / t0 * dJ,
                         via_initial_state=via_x0 / dT if dT != 0 else 0.0, standard_uncertainty=u,
                         dT_per_u_s=dT * u))
    rows.sort(key=lambda r: -abs(r["elasticity"]))
    t_chain = time.perf_counter() - t_start - t_opt - t_tight - t_sens
    if isinstance(fd_keys, int):
        to_check = [r["key"] for r in rows if r["elasticity"] != 0][:fd_keys]
    else:
        to_check = list(fd_keys)
    out = []
    for r in rows:
        check = None
        if r["key"] in to_check:
            say("sensitivity", {"message": f"finite-difference check {to_check.index(r['key']) + 1}/{len(to_check)}: "
                                           f"{r['key']}"})
            check = _check(mt, pmap, sol, r["key"], r["value"], r["dT_dp"], r["dJ_dp"], r["dT_dp_kkt"], t0,
                           ps.conditions)
        out.append(OptimumKeySensitivity(**r, check=check))
    t_fd = time.perf_counter() - t_start - t_opt - t_tight - t_sens - t_chain
    settings = {"tight_ipopt": {**mt.ipopt_options}, "map_step": MAP_STEP, "fd_step": FD_STEP, "fd_keys": to_check,
                "agreement": AGREEMENT, "collocation": base.settings.to_dict(),
                "intervals": [ph.n_intervals for ph in mt.ocp.phases], "n_variables": mt.nlp.n_variables,
                "n_constraints": mt.nlp.n_constraints, "tight_iterations": sol.stats.iterations}
    return OptimumSensitivity(
        problem=problem, verified_measuring_time_s=res.measuring_time_s, verified=res.verified,
        nlp_measuring_time_s=t0, nlp_measuring_time_default_tol_s=float(session.sol.durations[-1]),
        nlp_objective=float(sol.objective), penalty_s=float(sol.objective) + t0, conditions=ps.conditions,
        keys=tuple(out), excluded=excluded,
        nlp_gradient={n: {"dT_dp": float(-b + c + a), "dJ_dp": float(b), "dT_dp_kkt": float(a), "dJ_dp_kkt": float(c)}
                      for n, a, b, c in zip(ps.names, g_t, g_j, g_jk, strict=True)},
        optimum=res.summary(), settings=settings,
        timing={"optimize": t_opt, "tight_resolve": t_tight, "kkt": t_sens, "chain_rule": t_chain,
                "fd_checks": t_fd, "total": time.perf_counter() - t_start},
        optimize_result=res)


__all__ = ["AGREEMENT", "FD_KEYS", "FD_STEP", "MAP_STEP", "TIGHT_IPOPT", "DifferenceCheck", "OptimumKeySensitivity",
           "OptimumSensitivity", "nlp_parameter_keys", "optimum_sensitivity"]
