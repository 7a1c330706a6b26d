"""Dynamic estimation: rig coefficients from run logs through the full plant model.

Any subset of the plant's parameters (motor-law coefficients, rolling resistance, cable drag,
leakage, ...) is fitted so that the plant reproduces the logged piston position, dp and,
if logged, velocity over one or several runs; the rest stay at their problem-file values.

Method (docs/fit.md, "Dynamic estimation"):

* **Single shooting with CVODES forward sensitivities.** Each run is integrated from its
  initial state with the same plant Function the simulator uses, and the Jacobian of the
  weighted residuals comes from forward sensitivities (exact derivatives of the integrated
  model). The piston is strongly damped by the steep force-velocity law of the motor
  (time constant m_P U / (alpha (I - I_S)) ~ 0.12 s) and the gas modes decay, so the runs
  are stable and single shooting is well conditioned; multiple shooting would add 63 states
  per node as unknowns, and collocation of this model is the slow part of the design
  (``fcopt optimize``).
* **The check valve switches at fitted times.** The simulator switches it with exact
  hysteresis by events, which is not differentiable; ``plant.f_smooth`` replaces the
  hysteresis by its closing branch, which reopens the valve whenever dp climbs back above
  ``close_dp_pa`` and keeps it ~1 % open inside the band (measured on prototype-116 against
  the simulator: 3 Pa off at 4 s, 16 Pa at 4.5 s, 62 Pa at 5.5 s). Here the run is first
  simulated with the exact hysteresis at the start values, which gives the switchings; each
  switching time is then a nuisance parameter of the fit (within 0.1 s of its start value),
  integrated with ``plant.f`` and a valve target that steps at those times. The logged dp
  cannot locate them: the valve closes at a minimum of dp (closing dams the gas and dp
  rises again), so a sampled trace may not dip below the threshold, and a crossing taken
  from it 3.5 ms late left up to 11 Pa of model error in dp. Fitting the times also allows
  for a rig whose valve does not switch exactly at its nominal pressures.
  ``valve="smooth"`` uses ``plant.f_smooth`` instead.
* **Initial state**: the steady state of the held piston (as :func:`fcopt.plant.steady_initial_state`
  finds it), here written as a CasADi root finder of the plant's right-hand side so that it
  follows the fitted parameters (leakage changes it) with exact derivatives. The start
  position can be estimated per run.
* **Tolerances.** Residuals are integrated at rtol 1e-8 / atol 1e-7: an integration error
  adds coherently over thousands of samples, so it must stay far below sigma/sqrt(n).
* **Sensitivity seeds are scaled** to a 0.1 % change of each parameter (``sensitivity_seed``)
  and integrated at 1e-8 / 1e-6: CasADi integrates forward sensitivities as extra states under
  the same error control, and unit seeds (a 270 % change of v_S) make their acoustic content
  so large that CVODES took 17 000 instead of 500 steps (40 s per Jacobian instead of 1 s);
  the scaled Jacobian is within 0.1-0.25 % of a 1e-10/1e-8 reference.
* **Noise levels** are estimated: a first fit with nominal sensor standard deviations, then
  the standard deviation of each channel is set to its residual RMS and the fit repeated.
"""

from __future__ import annotations

import math
import time
import types
from dataclasses import dataclass
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from fcopt.errors import DataFileError, InputError
from fcopt.fit.core import least_squares
from fcopt.fit.parameters import propagate, schema_bounds, schema_field, schema_unit
from fcopt.fit.logs import Log
from fcopt.problem import Problem, parse_override, with_values

from fcopt.fit.dynamic_result import (CHANNELS, DEFAULT_CHANNELS, DEFAULT_PARAMETERS, RESISTANCE_KEYS, SWITCH_RANGE_S,
                                      SWITCH_WIDTH_S, SWITCH_WINDOW_S, DynamicFit, DynamicOptions, RunFit,
                                      ValveSwitch)

#: Plant parameters fixed when the model is built (not symbolic, cannot be fitted or set per run).
_NOT_SYMBOLIC = ("upstream.pipe_roughness_m", "cylinder.roughness_m")


# --------------------------------------------------------------------------------------
# Valve schedule and voltage from the log
# --------------------------------------------------------------------------------------


def _voltage_schedule(t: np.ndarray, u: np.ndarray):
    """The logged voltage as a schedule: constant, or piecewise linear through its corners."""
    from fcopt.simulate.profiles import ConstantVoltage, VoltageProfile

    if np.all(u == u[0]):
        return ConstantVoltage(float(u[0]))
    keep = [0]
    for i in range(1, t.size - 1):
        # drop samples on the line through their neighbours (exact set-point logs)
        j = keep[-1]
        pred = u[j] + (u[i + 1] - u[j]) * (t[i] - t[j]) / (t[i + 1] - t[j])
        if abs(pred - u[i]) > 1e-9 * max(1.0, abs(u[i])):
            keep.append(i)
    keep.append(t.size - 1)
    return VoltageProfile(by="time", knots=tuple(float(t[i]) for i in keep),
                          voltages_v=tuple(float(u[i]) for i in keep))


# --------------------------------------------------------------------------------------
# The estimator
# --------------------------------------------------------------------------------------


@dataclass
class _Run:
    log: Log
    problem: Problem
    p: np.ndarray
    s0: float
    t: np.ndarray
    data: dict
    channels: tuple
    valve0: float
    switches: tuple
    schedule: object
    x_guess: np.ndarray
    rows: np.ndarray


def _model_switches(plant, problem: Problem, schedule, p: np.ndarray, init, t_end: float) -> tuple[ValveSwitch, ...]:
    """Valve switchings of the run simulated (exact hysteresis, events) at the start values.

    They fix which switchings the fit has and start their times. The logged dp is no good
    for this: the valve closes at a minimum of dp (closing dams the gas and dp rises again),
    so a sampled, noisy trace may not dip below the threshold at all.
    """
    from fcopt.simulate import SimulationOptions, Simulator

    options = SimulationOptions.from_problem(problem, duration_s=t_end, output_step_s=min(0.01, t_end / 10.0))
    traj = Simulator(plant, schedule, options).run(p, init.x, init.valve_open, schedule.values())
    target = traj["valve_target"]
    # the simulator records the state before and after a switch at the same instant
    flips = np.flatnonzero((np.diff(target) != 0.0) & (traj.t_s[1:] > 0.0))
    return tuple(ValveSwitch(float(traj.t_s[i + 1]), bool(target[i + 1] >= 0.5)) for i in flips)


def _run_problem(problem: Problem, log: Log, fit_names: Sequence[str], plant) -> Problem:
    if not log.overrides:
        return problem
    values = {}
    for text in log.overrides:
        key, value = parse_override(text)
        if key in fit_names:
            raise DataFileError(f"{log.path}: '# set: {key}' fixes a parameter that is being fitted; remove the "
                                f"line or do not fit {key}")
        if key != "cylinder.start_position_m" and (key not in plant.parameter_names or key in _NOT_SYMBOLIC):
            raise DataFileError(f"{log.path}: '# set: {key}': a run log may set plant parameters (e.g. "
                                f"flow.flow_m3_per_h) and cylinder.start_position_m only")
        values[key] = value
    return with_values(problem, values, origin=f"{log.path} (# set:)")


class _Estimator:
    """Builds the residual and Jacobian Functions of a set of runs (single shooting)."""

    def __init__(self, problem: Problem, logs: Sequence[Log], names: Sequence[str], options: DynamicOptions,
                 plant=None, start: Mapping[str, float] | None = None):
        from fcopt.plant import build_plant, steady_initial_state

        t0 = time.perf_counter()
        self.problem = problem
        self.options = options
        self.plant = plant or build_plant(problem)
        self.names = tuple(names)
        pl = self.plant
        self.runs: list[_Run] = []
        for log in logs:
            if log.kind != "run":
                raise DataFileError(f"{log.path}: expected a run log (t_s,u_v,s_m,dp_pa), got a {log.kind} log")
            prob = _run_problem(problem, log, self.names, pl)
            p = pl.parameters(prob)
            p_start = pl.parameters(prob, **{k: v for k, v in (start or {}).items() if k in self.names})
            t_all = log["t_s"]
            mask = t_all >= 0.0
            if options.t_max_s is not None:
                mask &= t_all <= options.t_max_s
            if mask.sum() < 2:
                raise DataFileError(f"{log.path}: column t_s: fewer than two samples at t >= 0"
                                    + (f" and <= {options.t_max_s:g} s" if options.t_max_s is not None else ""))
            t = t_all[mask]
            wanted = options.channels or DEFAULT_CHANNELS
            channels = tuple(c for c in wanted if log.has(c))
            missing = [c for c in (options.channels or ()) if not log.has(c)]
            if missing:
                raise DataFileError(f"{log.path}: missing column {missing[0]!r} requested as a fit channel")
            data = {c: log[c][mask] for c in CHANNELS if log.has(c)}
            s0 = prob.cylinder.start_position_m
            init = steady_initial_state(pl, p_start, s0_m=s0)
            schedule = _voltage_schedule(t, log["u_v"][mask])
            switches = _model_switches(pl, prob, schedule, p_start, init, float(t[-1])) \
                if options.valve == "logged" else ()
            self.runs.append(_Run(log, prob, p, s0, t, data, channels, init.valve_open, switches, schedule, init.x,
                                  np.asarray(log.rows)[mask]))
        self._rootfinders: dict = {}
        self._build()
        self.build_time_s = time.perf_counter() - t0

    # -- pieces ------------------------------------------------------------------------
    def _rootfinder(self, valve0: float):
        """x0(p, s0): steady state of the held piston as a differentiable root finder."""
        key = (self.options.valve, valve0)
        if key in self._rootfinders:
            return self._rootfinders[key]
        pl = self.plant
        first = 3 if self.options.valve == "smooth" else 4   # smooth: the valve fraction is unknown too
        nz = pl.nx - first
        z = ca.SX.sym("z", nz)
        pp = ca.SX.sym("pp", pl.p_nominal.size + 1)
        p, s0 = pp[:-1], pp[-1]
        head = [0.0, s0, 0.0] + ([valve0] if first == 4 else [])
        x = ca.vertcat(*head, z)
        if self.options.valve == "smooth":
            xdot = pl.f_smooth(x, 1.0, p)
        else:
            xdot = pl.f(x, 1.0, p, valve0)
        g = ca.Function("steady_residual", [z, pp], [xdot[first:]])
        # the residual floor of the steady state is ~2e-10 (rounding of the scaled rates, in
        # scaled units per second); 1e-9 is as strict as that allows
        rf = ca.rootfinder("steady_state", "newton", g, {"abstol": 1e-9, "abstolStep": 1e-14, "max_iter": 50})
        self._rootfinders[key] = (rf, first)
        return rf, first

    def _dae(self, schedule, switches, valve0):
        """The plant ODE under the logged voltage, with the valve target a function of time.

        The target steps at each switching time ``t_k`` (a parameter); the step is a
        logistic of scale ``SWITCH_WIDTH_S`` so that ``t_k`` can be fitted. Against the
        valve's 50 ms time constant a 0.5 ms logistic differs from the exact step by
        ~(0.5/50)**2 of the valve's effect: < 0.01 Pa in dp.
        """
        from fcopt.components.smooth import logistic_step

        pl = self.plant
        xs = ca.SX.sym("x", pl.nx)
        ps = ca.SX.sym("p", pl.p_nominal.size)
        tsw = ca.SX.sym("t_switch", len(switches))
        u_expr, q = schedule.expression(xs[0], xs[1])
        if self.options.valve == "smooth":
            ode = pl.f_smooth(xs, u_expr, ps)
        else:
            target = valve0 + 0.0 * xs[0]
            state = valve0
            for k, sw in enumerate(switches):
                new = 1.0 if sw.opens else 0.0
                target = target + (new - state) * logistic_step(xs[0] - tsw[k], SWITCH_WIDTH_S)
                state = new
            ode = pl.f(xs, u_expr, ps, target)
        return {"x": xs, "p": ca.vertcat(ps, q, tsw), "ode": ode}

    def _integrator_options(self, fine: bool, rtol: float, atol: float):
        o = self.options
        opts = {"abstol": atol, "reltol": rtol, "max_order": o.max_order, "max_num_steps": o.max_num_steps,
                "disable_internal_warnings": True,
                # forward sensitivities: Newton on the augmented system with the plain
                # Jacobian per block (3-4x faster, same accuracy: it only changes Newton's rate)
                "second_order_correction": False}
        if fine:
            # around a valve switching, so that no step jumps over the logistic
            opts["max_step_size"] = SWITCH_WIDTH_S
        return opts

    def _build(self):
        n_fit = len(self.names)
        est_s0 = self.options.estimate_start_position
        # theta = [fitted keys, start positions (optional), valve switching times]
        self.nuisance: list[tuple[str, float, tuple[float, float]]] = []
        for i, run in enumerate(self.runs):
            if est_s0:
                self.nuisance.append((f"run{i + 1}.start_position_m", run.s0,
                                      (-0.5 * self.problem.cylinder.dead_length_m,
                                       self.problem.cylinder.end_of_measurement_m)))
        for i, run in enumerate(self.runs):
            for k, sw in enumerate(run.switches):
                lo = max(0.0, sw.time_s - SWITCH_RANGE_S)
                hi = min(float(run.t[-1]), sw.time_s + SWITCH_RANGE_S)
                self.nuisance.append((f"run{i + 1}.valve_switch{k + 1}_s", sw.time_s, (lo, hi)))
        theta = ca.MX.sym("theta", n_fit + len(self.nuisance))
        self.output_names = ("s_m", "v_m_per_s", "dp_pa", "p1_pa", "p2_pa", "sensor_v_m_per_s")
        o = self.options
        R, ymats = self._graph(theta, o.rtol, o.atol, "res")
        self.theta = theta
        self._R = ca.Function("dynamic_residual_raw", [theta], [R])
        self._Y = ca.Function("dynamic_outputs", [theta], ymats)
        # the Jacobian integrates the sensitivities at their own (looser) tolerances
        self._R_sens = self._graph(theta, o.sensitivity_rtol, o.sensitivity_atol, "sens")[0]
        self.ndata = int(R.numel())

    def _graph(self, theta, rtol: float, atol: float, tag: str):
        """Residuals (model - data, unweighted) and output matrices of every run at ``theta``."""
        pl = self.plant
        names_p = pl.parameter_names
        n_fit = len(self.names)
        est_s0 = self.options.estimate_start_position
        nuisance_names = [n for n, _, _ in self.nuisance]
        outputs = list(self.output_names)
        rows = [pl.output_index(o) for o in outputs]
        raw, ymats = [], []
        for r_i, run in enumerate(self.runs):
            entries = [theta[self.names.index(k)] if k in self.names else ca.MX(float(run.p[i]))
                       for i, k in enumerate(names_p)]
            p_expr = ca.vertcat(*entries)
            key_s0 = f"run{r_i + 1}.start_position_m"
            s0 = theta[n_fit + nuisance_names.index(key_s0)] if est_s0 else ca.MX(run.s0)
            tsw = [theta[n_fit + nuisance_names.index(f"run{r_i + 1}.valve_switch{k + 1}_s")]
                   for k in range(len(run.switches))]
            rf, first = self._rootfinder(run.valve0)
            z0 = rf(ca.DM(run.x_guess[first:]), ca.vertcat(p_expr, s0))
            head = [ca.MX(0.0), s0, ca.MX(0.0)] + ([ca.MX(run.valve0)] if first == 4 else [])
            x0 = ca.vertcat(*head, z0)
            dae = self._dae(run.schedule, run.switches, run.valve0)
            params = ca.vertcat(p_expr, ca.DM(run.schedule.values()), *tsw)
            # integrate in pieces: fine steps in a window around each switching (its time
            # stays inside by its bounds), ordinary steps elsewhere
            t_end = float(run.t[-1])
            marks: list[tuple[float, float]] = []
            for sw in run.switches:
                a, b = max(0.0, sw.time_s - SWITCH_WINDOW_S), min(t_end, sw.time_s + SWITCH_WINDOW_S)
                if marks and a <= marks[-1][1]:
                    marks[-1] = (marks[-1][0], b)
                else:
                    marks.append((a, b))
            pieces, t_prev = [], 0.0
            for a, b in marks:
                if a > t_prev:
                    pieces.append((t_prev, a, False))
                pieces.append((max(a, t_prev), b, True))
                t_prev = b
            if t_end > t_prev:
                pieces.append((t_prev, t_end, False))
            cols = [x0] if run.t[0] == 0.0 else []
            x_start = x0
            for k, (a, b, fine) in enumerate(pieces):
                if b <= a:
                    continue
                grid = list(run.t[(run.t > a) & (run.t <= b)])
                extra_end = not grid or grid[-1] < b
                if extra_end:
                    grid.append(b)
                integ = ca.integrator(f"fit_{tag}_run{r_i + 1}_piece{k}", "cvodes", dae, a, grid,
                                      self._integrator_options(fine, rtol, atol))
                X = integ(x0=x_start, p=params)["xf"]
                x_start = X[:, -1]
                n_keep = len(grid) - (1 if extra_end else 0)
                if n_keep:
                    cols.append(X[:, :n_keep])
            X_all = ca.horzcat(*cols)
            n = X_all.shape[1]
            if n != run.t.size:
                raise InputError(f"{run.log.path}: internal error: {n} model samples for {run.t.size} log samples")
            if hasattr(run.schedule, "voltage_at"):
                u_num = np.asarray(run.schedule.voltage_at(run.t, run.data["s_m"]), dtype=float)
            else:
                u_num = np.full(n, run.schedule.voltage_v)
            if self.options.valve == "smooth":
                Y = pl.outputs_smooth.map(n)(X_all, ca.DM(u_num).T, p_expr)
            else:
                # the outputs depend on the valve's open fraction (a state), not on its target
                Y = pl.outputs.map(n)(X_all, ca.DM(u_num).T, p_expr, 0.0)
            Ysel = ca.vertcat(*[Y[i, :] for i in rows])
            ymats.append(Ysel)
            for ch in run.channels:
                raw.append(ca.vec(Ysel[outputs.index(ch), :] - ca.DM(run.data[ch]).T))
        return ca.vertcat(*raw), ymats

    def jacobian_function(self, scale: np.ndarray) -> ca.Function:
        """dR/dtheta by forward sensitivities seeded with ``sensitivity_seed * scale``."""
        seeds = self.options.sensitivity_seed * np.asarray(scale, dtype=float)
        J = ca.jtimes(self._R_sens, self.theta, ca.DM(np.diag(seeds))) @ ca.DM(np.diag(1.0 / seeds))
        return ca.Function("dynamic_jacobian_raw", [self.theta], [J])

    def weights(self, sigma: Mapping[str, float]) -> np.ndarray:
        """1/sigma per residual, in the order of the residual vector."""
        w = []
        for run in self.runs:
            for ch in run.channels:
                w.append(np.full(run.t.size, 1.0 / sigma[ch]))
        return np.concatenate(w)

    def outputs(self, theta: np.ndarray) -> list[dict]:
        """Model outputs per run at ``theta``."""
        mats = self._Y(theta)
        mats = mats if isinstance(mats, (list, tuple)) else [mats]
        return [{name: np.array(m[i, :]).ravel() for i, name in enumerate(self.output_names)} for m in mats]


def _check_names(names: Sequence[str], plant, options: DynamicOptions) -> tuple[str, ...]:
    names = tuple(names)
    if not names:
        raise InputError("parameters: give at least one parameter to fit")
    if len(set(names)) != len(names):
        raise InputError(f"parameters: a parameter is given twice: {', '.join(names)}")
    for n in names:
        if n not in plant.parameter_names:
            import difflib

            close = difflib.get_close_matches(n, plant.parameter_names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise InputError(f"parameter {n!r}: not a plant parameter{hint}")
        if n in _NOT_SYMBOLIC:
            raise InputError(f"parameter {n!r}: fixed when the plant is built; it cannot be fitted")
        if options.valve == "logged" and n in ("check_valve.open_dp_pa", "check_valve.close_dp_pa"):
            raise InputError(f"parameter {n!r}: the valve thresholds set the valve schedule taken from the logged dp "
                             f"and cannot be fitted with valve='logged'")
    return names


def fit_dynamic(problem: Problem, logs: Sequence[Log], parameters: Sequence[str] = DEFAULT_PARAMETERS, *,
                options: DynamicOptions | None = None, start: Mapping[str, float] | None = None,
                plant=None) -> DynamicFit:
    """Fit plant parameters so the model reproduces logged runs.

    Parameters
    ----------
    problem : the rig (held values, structure, start values).
    logs : run logs (see docs/logs.md); each may set its operating conditions with
        ``# set:`` lines (nozzle flow, start position).
    parameters : problem keys to fit (any plant parameter except the valve thresholds and
        the roughnesses); default :data:`DEFAULT_PARAMETERS`.
    options : :class:`DynamicOptions`.
    start : start values (default: the problem's).
    plant : a built plant of ``problem`` to reuse.

    Returns
    -------
    DynamicFit
        ``check_fit`` (in :mod:`fcopt.fit.laws`) raises for a failed or rank-deficient fit.
    """
    t_start = time.perf_counter()
    options = options or DynamicOptions()
    logs = tuple(logs)
    if not logs:
        raise InputError("logs: give at least one run log")
    from fcopt.plant import build_plant

    plant = plant or build_plant(problem)
    names = _check_names(parameters, plant, options)
    for k in (start or {}):
        if k not in names:
            raise InputError(f"start: {k!r} is not a fitted parameter")
    est = _Estimator(problem, logs, names, options, plant, start)
    p0 = {n: float((start or {}).get(n, problem.get(n))) for n in names}
    bounds = {n: schema_bounds(n) for n in names}
    for key, value, rng in est.nuisance:
        p0[key] = value
        bounds[key] = rng
    for n, (lo, hi) in bounds.items():
        if not lo <= p0[n] <= hi:
            raise InputError(f"start value {n} = {p0[n]:g} outside its range [{lo:g}, {hi:g}]")
    n_free = len(p0)
    if est.ndata < n_free:
        raise DataFileError(f"{logs[0].path}: {est.ndata} logged values are fewer than the {n_free} free parameters")
    scale = np.array([abs(v) if v != 0 else 1.0 for v in p0.values()])
    R, J = est._R, est.jacobian_function(scale)
    theta = est.theta

    def solve(sigma, p_start):
        w = ca.DM(est.weights(sigma))
        r_fun = ca.Function("dynamic_residual", [theta], [R(theta) * w])
        j_fun = ca.Function("dynamic_jacobian", [theta], [J(theta) * ca.repmat(w, 1, n_free)])
        return least_squares(r_fun, p_start, jac=j_fun, bounds=bounds, ftol=options.ftol, xtol=options.xtol,
                             gtol=options.gtol, max_nfev=options.max_nfev or 40 * n_free)

    channels = sorted({c for run in est.runs for c in run.channels}, key=list(CHANNELS).index)
    t_fit = time.perf_counter()
    first = None
    if options.sigma is None:
        sigma = {c: CHANNELS[c] for c in channels}
        first = solve(sigma, p0)
        theta1 = np.array([first.values[n] for n in p0])
        raw = np.array(R(theta1)).ravel()
        sigma, k = {}, 0
        pooled: dict[str, list] = {c: [] for c in channels}
        for run in est.runs:
            for ch in run.channels:
                pooled[ch].append(raw[k:k + run.t.size])
                k += run.t.size
        for ch in channels:
            rms = float(np.sqrt(np.mean(np.concatenate(pooled[ch]) ** 2)))
            # a perfect fit (noise-free twin) leaves only the integration error: floor it
            sigma[ch] = max(rms, 1e-6 * CHANNELS[ch])
        result = solve(sigma, dict(zip(p0, theta1, strict=True)))
    else:
        missing = [c for c in channels if c not in options.sigma]
        if missing:
            raise InputError(f"sigma: no standard deviation for the channel(s) {', '.join(missing)}")
        sigma = {c: float(options.sigma[c]) for c in channels}
        result = solve(sigma, p0)
    fit_time = time.perf_counter() - t_fit
    theta_hat = np.array([result.values[n] for n in p0])
    theta_0 = np.array(list(p0.values()))
    y_fit = est.outputs(theta_hat)
    y_start = est.outputs(theta_0)
    runs = []
    notes = []
    for i, run in enumerate(est.runs):
        rms = {ch: float(np.sqrt(np.mean((y_fit[i][ch] - run.data[ch]) ** 2))) for ch in run.channels}
        s0 = result.values[f"run{i + 1}.start_position_m"] if options.estimate_start_position else run.s0
        fitted_sw = tuple(ValveSwitch(result.values[f"run{i + 1}.valve_switch{k + 1}_s"], sw.opens)
                          for k, sw in enumerate(run.switches))
        for k, sw in enumerate(fitted_sw):
            key = f"run{i + 1}.valve_switch{k + 1}_s"
            if key in result.at_bounds:
                notes.append(f"{key} ended on its bound ({sw.time_s:.4f} s, start {run.switches[k].time_s:.4f} s): "
                             f"the logs do not show this valve switching where the model at the start values has it")
        runs.append(RunFit(log=run.log, t_s=run.t, data=types.MappingProxyType(run.data),
                           fitted=types.MappingProxyType(y_fit[i]), start=types.MappingProxyType(y_start[i]),
                           channels=run.channels, rms=types.MappingProxyType(rms), valve_open0=run.valve0,
                           switches=fitted_sw, switches_start=run.switches, start_position_m=float(s0),
                           rows=run.rows))
    exprs = {n: (lambda k: (lambda p: p[k]))(n) for n in p0}
    meta = {}
    for n in p0:
        if n in names:
            meta[n] = (schema_unit(n), schema_field(n).metadata["description"], True)
        elif n.endswith("start_position_m"):
            meta[n] = ("m", "start position of the run (nuisance parameter)", False)
        else:
            meta[n] = ("s", "time the check valve switches in this run (nuisance parameter)", False)
    fitted = propagate(result, exprs, meta, "dynamic")
    held = {k: float(problem.get(k)) for k in RESISTANCE_KEYS if k not in names}
    if "motor.alpha_n_s_v_per_m_a" in names and "motor.current_per_volt_a_per_v" in names:
        notes.append("alpha and current_per_volt enter the plant only as alpha*c and alpha*I_S: they cannot be "
                     "separated by run logs; hold one of them")
    if result.unidentifiable:
        notes.append(result.unidentifiable)
    elif result.identifiability.correlated_pairs:
        notes.append(result.identifiability.explanation)
    if result.at_bounds:
        notes.append(f"at a bound of the problem schema: {', '.join(result.at_bounds)}")
    dw = result.residual_stats.durbin_watson
    if math.isfinite(dw) and dw < 1.0:
        notes.append(f"residuals are serially correlated (Durbin-Watson {dw:.2f} < 1): the model misses some "
                     f"dynamics of the logs, and the standard errors are optimistic")
    nfev = result.nfev + (first.nfev if first else 0)
    njev = result.njev + (first.njev if first else 0)
    timings = {"build_s": est.build_time_s, "fit_s": fit_time, "total_s": time.perf_counter() - t_start,
               "nfev": nfev, "njev": njev, "passes": 2 if first else 1}
    return DynamicFit(problem=problem, result=result, parameters=tuple(p for p in fitted if p.in_problem),
                      extra=tuple(p for p in fitted if not p.in_problem), held=types.MappingProxyType(held),
                      sigma=types.MappingProxyType(sigma), sigma_estimated=options.sigma is None,
                      runs=tuple(runs), notes=tuple(notes), timings=types.MappingProxyType(timings), options=options,
                      first_pass=first)
