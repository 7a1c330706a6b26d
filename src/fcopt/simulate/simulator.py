"""Forward simulation of the plant with SUNDIALS CVODES (through CasADi), with events.

The check valve's hysteresis is exact: its target (open or closed) is a parameter of each
integrator call, toggled at zero crossings of dp - close_dp (when open) or open_dp - dp (when
closed), located to 1e-9 s. The end of the stroke (or a piston running back into the inlet's
dead volume) is a terminal event that ends the run at its exact time. The same plant Function
as the optimiser's is integrated.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fcopt import interrupt
from fcopt.errors import InputError, SolverError
from fcopt.plant.model import DP_SCALE_PA, OUTPUT_NAMES, Plant


@dataclass(frozen=True)
class SimulationOptions:
    """Integrator settings.

    Attributes
    ----------
    rtol, atol : CVODES tolerances (atol on the scaled states, 1 ~ 100 Pa, 1 K, nominal flow).
    duration_s : end of the output grid.
    output_step_s : spacing of the output grid.
    max_order : largest BDF order (2 damps the acoustic modes best).
    max_num_steps : CVODES steps allowed per output interval.
    max_valve_switches : end the run (reason "valve chatters") once the check valve has switched
        this often (None: never); for scans, where a chattering valve already rules the voltage out.
    stop_position_m : terminal event where the piston reaches this position (end of stroke).
    min_position_m : terminal event where it runs back below this position.
    """

    rtol: float = 1e-6
    atol: float = 1e-6
    duration_s: float = 8.0
    output_step_s: float = 0.002
    max_order: int = 2
    max_num_steps: int = 20000
    max_valve_switches: int | None = None
    stop_position_m: float = float("inf")
    min_position_m: float = -float("inf")

    @classmethod
    def from_problem(cls, problem, **changes) -> "SimulationOptions":
        """Options from the problem's ``[simulation]`` table and its geometry."""
        sim = problem.simulation
        values = dict(rtol=sim.rtol, atol=sim.atol, duration_s=sim.duration_s, output_step_s=sim.output_step_s,
                      max_order=sim.max_order, stop_position_m=problem.cylinder.stroke_m,
                      min_position_m=-0.5 * problem.cylinder.dead_length_m)
        values.update(changes)
        return cls(**values)


@dataclass(frozen=True)
class Trajectory:
    """Time series of one simulation.

    Attributes
    ----------
    t_s : output times (up to the stop time).
    x : scaled states, one column per time.
    outputs : name -> array of plant outputs (see :data:`fcopt.plant.OUTPUT_NAMES`).
    stopped : True if a terminal event ended the run, with its time in ``stop_time_s``.
    stop_reason : "end of stroke", "piston ran back", "valve chatters" (see
        ``max_valve_switches``) or "duration".
    n_events : number of event transitions (valve switches and stops).
    stats : integrator statistics (steps, function evaluations, wall time).
    """

    t_s: np.ndarray
    x: np.ndarray
    outputs: dict
    stopped: bool
    stop_time_s: float
    stop_reason: str
    n_events: int
    stats: dict

    def __getitem__(self, name: str) -> np.ndarray:
        return self.outputs[name]


class Simulator:
    """A built integrator for one plant and one schedule structure.

    Events are handled here rather than by CasADi's experimental event support (which failed
    to interpolate back across several CVODES steps on this model): the run is integrated in
    chunks on the output grid, event indicators are checked at every output time, and a
    crossing is located by a secant (Illinois) iteration on the length of one integration step
    from the last output before it, to ``event_tol_s``. The ODE is integrated in normalised
    time with the chunk length as a parameter, so two built integrators serve every chunk.

    Parameters
    ----------
    plant : the built model.
    schedule : a voltage schedule (its structure: kind and knots; the voltages are run-time).
    options : integrator settings.
    """

    #: Output intervals per integrator call: long enough that restarting CVODES is rare, short
    #: enough that the work wasted past an event (redone from the event) stays small.
    CHUNK_OUTPUTS = 250
    EVENT_TOL_S = 1e-9

    def __init__(self, plant: Plant, schedule, options: SimulationOptions):
        if options.output_step_s <= 0 or options.duration_s <= 0:
            raise InputError("simulation: duration_s and output_step_s must be > 0")
        self.plant = plant
        self.schedule = schedule
        self.options = options
        t_build = time.perf_counter()
        nx = plant.nx
        x = ca.SX.sym("x", nx)
        pp = ca.SX.sym("p", plant.p_nominal.size)
        u_expr, q = schedule.expression(x[0], x[1])
        self._nq = q.numel()
        # the valve target (0 closed, 1 open) is a parameter of each integrator call: it is
        # piecewise constant between events, and as a state it would pick up rounding drift
        valve = ca.SX.sym("valve_target")
        h = ca.SX.sym("h")
        params = ca.vertcat(pp, q, valve, h)
        # beyond a terminal event (the chunk integrates on past it before the event is found)
        # the state is frozen, so no steps are spent on a piston running into the end wall
        alive = ca.if_else(ca.logic_and(x[1] < options.stop_position_m + 0.05,
                                        x[1] > options.min_position_m - 0.05), 1.0, 0.0)
        ode = alive * h * plant.f(x, u_expr, pp, valve)
        names = plant.parameter_names
        # event indicators, positive while nothing happens, as one Function of (dp, s): used on
        # the output samples of every chunk and, through the state, to locate a crossing
        dp_s, s_s, v_s = ca.SX.sym("dp"), ca.SX.sym("s"), ca.SX.sym("valve")
        open_dp = pp[names.index("check_valve.open_dp_pa")]
        close_dp = pp[names.index("check_valve.close_dp_pa")]
        if plant.config.valve_enabled:
            valve_zero = (v_s * (dp_s - close_dp) + (1.0 - v_s) * (open_dp - dp_s)) / DP_SCALE_PA
        else:
            valve_zero = 1.0 + 0.0 * dp_s
        g = ca.vertcat(valve_zero, options.stop_position_m - s_s, s_s - options.min_position_m)
        indicators = ca.Function("event_indicators_dp_s", [dp_s, s_s, v_s, pp], [g])
        self._indicators_map = indicators.map(self.CHUNK_OUTPUTS)
        self._indicators_one = indicators
        self._zero = ca.Function("event_indicators", [x, params], [indicators(plant.dp(x, pp), x[1], valve, pp)])
        self._dp_row = OUTPUT_NAMES.index("dp_pa")
        self._s_row = OUTPUT_NAMES.index("s_m")
        self._np = plant.p_nominal.size
        dae = {"x": x, "p": params, "ode": ode}
        opts = {"abstol": options.atol, "reltol": options.rtol, "max_order": options.max_order,
                "max_num_steps": options.max_num_steps, "disable_internal_warnings": True}
        grid = [(k + 1) / self.CHUNK_OUTPUTS for k in range(self.CHUNK_OUTPUTS)]
        self._chunk = ca.integrator("fcopt_sim_chunk", "cvodes", dae, 0.0, grid, opts)
        self._step = ca.integrator("fcopt_sim_step", "cvodes", dae, 0.0, 1.0, opts)
        y = plant.outputs(x, u_expr, pp, valve)
        pq = ca.vertcat(pp, q)
        # outputs are evaluated in blocks of CHUNK_OUTPUTS samples by one mapped Function, with
        # the parameters broadcast (given once) and the valve target mapped per sample
        self._outputs = ca.Function("sim_outputs", [x, pq, valve], [y])
        self._outputs_map = self._outputs.map(self.CHUNK_OUTPUTS)
        self.build_time_s = time.perf_counter() - t_build

    def _call(self, integrator, xa0, params):
        try:
            with interrupt.deferred():  # Ctrl-C ends this call, then raises KeyboardInterrupt
                res = integrator(x0=xa0, p=params)
        except RuntimeError as exc:
            raise SolverError(f"simulation: CVODES failed ({_first_line(exc)})") from None
        st = integrator.stats()
        self._n_steps += int(st.get("nsteps", 0))
        self._n_rhs += int(st.get("nfevals", 0))
        return np.array(res["xf"])

    def _locate(self, x_left, t_left, h_max, base, which):
        """Time and state where indicator ``which`` crosses zero within (0, h_max] after t_left.

        ``base`` = [p, q, valve_target]; the step length is the last parameter.
        """
        g_lo = float(self._zero(x_left, np.r_[base, 0.0])[which])
        lo, hi = 0.0, h_max
        x_hi = self._call(self._step, x_left, np.r_[base, hi])[:, -1]
        g_hi = float(self._zero(x_hi, np.r_[base, 0.0])[which])
        side = 0
        for _ in range(60):
            if hi - lo <= self.EVENT_TOL_S:
                break
            # Illinois variant of regula falsi: robust and superlinear
            mid = hi - g_hi * (hi - lo) / (g_hi - g_lo) if g_hi != g_lo else 0.5 * (lo + hi)
            mid = min(max(mid, lo + 0.01 * (hi - lo)), hi - 0.01 * (hi - lo))
            x_mid = self._call(self._step, x_left, np.r_[base, mid])[:, -1]
            g_mid = float(self._zero(x_mid, np.r_[base, 0.0])[which])
            if g_mid > 0:
                lo, g_lo = mid, g_mid
                if side == -1:
                    g_hi *= 0.5
                side = -1
            else:
                hi, g_hi, x_hi = mid, g_mid, x_mid
                if side == 1:
                    g_lo *= 0.5
                side = 1
        return t_left + hi, x_hi

    def _indicators(self, y: np.ndarray, valve: float, p: np.ndarray) -> np.ndarray:
        """Event indicators on output columns: valve, end of stroke, running back."""
        fn = self._indicators_map if y.shape[1] == self.CHUNK_OUTPUTS else self._indicators_one.map(y.shape[1])
        return np.array(fn(y[self._dp_row][None, :], y[self._s_row][None, :], valve, p))

    def run(self, p: np.ndarray, x0: np.ndarray, valve_open0: float, q: np.ndarray | None = None) -> Trajectory:
        """Integrate from ``x0`` (scaled) with parameters ``p`` and schedule values ``q``.

        ``valve_open0`` is the initial valve target (1 open, 0 closed); it is made consistent
        with the initial dp first (an event at t = 0 if it is not).
        """
        q = self.schedule.values() if q is None else np.asarray(q, dtype=float)
        if q.size != self._nq:
            raise InputError(f"simulation: schedule needs {self._nq} values, got {q.size}")
        p = np.asarray(p, dtype=float)
        pq = np.concatenate([p, q])
        opt = self.options
        self._n_steps = self._n_rhs = 0
        wall0 = time.perf_counter()
        K = self.CHUNK_OUTPUTS
        dt = opt.output_step_s
        x = np.asarray(x0, dtype=float).copy()
        valve = 1.0 if valve_open0 > 0.5 else 0.0
        t = 0.0
        # accepted samples: times, states, valve targets and outputs, appended in blocks
        times, states, targets, outs = [np.array([0.0])], [x[:, None]], [np.array([valve])], []

        def outputs_one(xx, vv):
            return np.array(self._outputs(xx, pq, vv))

        outs.append(outputs_one(x, valve))
        n_events, stopped, reason = 0, False, "duration"
        n_switches = 0
        g_prev = self._indicators(outs[-1], valve, p)[:, 0]
        if g_prev[0] <= 0:               # valve target inconsistent with the initial dp
            valve = 1.0 - valve
            n_events += 1
            times.append(np.array([0.0]))
            states.append(x[:, None])
            targets.append(np.array([valve]))
            outs.append(outputs_one(x, valve))
            g_prev = self._indicators(outs[-1], valve, p)[:, 0]
        while t < opt.duration_s - 1e-12 and not stopped:
            h = min(K * dt, opt.duration_s - t)
            base = np.r_[pq, valve]
            chunk = self._call(self._chunk, x, np.r_[base, h])
            y = np.array(self._outputs_map(chunk, pq, valve))
            g = self._indicators(y, valve, p)
            crossed = np.nonzero(np.any((g <= 0) & (np.hstack([g_prev[:, None], g[:, :-1]]) > 0), axis=0))[0]
            if crossed.size == 0:
                times.append(t + h * np.arange(1, K + 1) / K)
                states.append(chunk)
                targets.append(np.full(K, valve))
                outs.append(y)
                t, x, g_prev = t + h, chunk[:, -1].copy(), g[:, -1]
                continue
            k = int(crossed[0])
            t_left = t + h * k / K
            x_left = x if k == 0 else chunk[:, k - 1]
            g_left = g_prev if k == 0 else g[:, k - 1]
            times.append(t + h * np.arange(1, k + 1) / K)
            states.append(chunk[:, :k])
            targets.append(np.full(k, valve))
            outs.append(y[:, :k])
            which_all = [i for i in range(g.shape[0]) if g[i, k] <= 0 < g_left[i]]
            located = [self._locate(x_left, t_left, h / K, base, i) + (i,) for i in which_all]
            t_event, x_event, which = min(located, key=lambda item: item[0])
            times.append(np.array([t_event]))
            states.append(x_event[:, None])
            targets.append(np.array([valve]))
            outs.append(outputs_one(x_event, valve))
            n_events += 1
            x, t = x_event.copy(), t_event
            if which == 0:
                valve = 1.0 - valve
                times.append(np.array([t_event]))      # the state right after the switch, same instant
                states.append(x[:, None])
                targets.append(np.array([valve]))
                outs.append(outputs_one(x, valve))
                n_switches += 1
                if opt.max_valve_switches is not None and n_switches >= opt.max_valve_switches:
                    stopped, reason = True, "valve chatters"
            else:
                stopped = True
                reason = "end of stroke" if which == 1 else "piston ran back"
            g_prev = self._indicators(outs[-1], valve, p)[:, 0]
        wall = time.perf_counter() - wall0
        t_arr = np.concatenate(times)
        x_arr = np.hstack(states)
        v_arr = np.concatenate(targets)
        y = np.hstack(outs)
        if not np.all(np.isfinite(x_arr)):
            raise SolverError("simulation: non-finite state (the integrator diverged)")
        outputs = {name: y[i].copy() for i, name in enumerate(OUTPUT_NAMES)}
        outputs["t_s"] = t_arr
        outputs["valve_target"] = v_arr
        info = {"wall_time_s": wall, "n_steps": self._n_steps, "n_rhs": self._n_rhs,
                "n_events": n_events, "build_time_s": self.build_time_s}
        return Trajectory(t_s=t_arr, x=x_arr, outputs=outputs, stopped=stopped, stop_time_s=float(t_arr[-1]),
                          stop_reason=reason, n_events=n_events, stats=info)


def output_series(plant: Plant, schedule, x_scaled: np.ndarray, p: np.ndarray, valve_target: np.ndarray,
                  q: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Plant outputs along a state trajectory (states in columns), by output name.

    For trajectories that another integrator produced (replays, verification): the outputs
    come from the same plant Function as the simulator's, with the schedule's voltage.
    """
    x = np.asarray(x_scaled, dtype=float)
    n = x.shape[1]
    xs = ca.SX.sym("x", plant.nx)
    pp = ca.SX.sym("p", plant.p_nominal.size)
    u_expr, qs = schedule.expression(xs[0], xs[1])
    valve = ca.SX.sym("valve_target")
    fn = ca.Function("output_series", [xs, pp, qs, valve], [plant.outputs(xs, u_expr, pp, valve)])
    q = schedule.values() if q is None else np.asarray(q, dtype=float)
    y = np.array(fn.map(n)(x, ca.repmat(ca.DM(p), 1, n), ca.repmat(ca.DM(q), 1, n),
                           np.asarray(valve_target, dtype=float)[None, :]))
    return {name: y[i].copy() for i, name in enumerate(OUTPUT_NAMES)}


def _first_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__
