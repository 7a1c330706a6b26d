"""A dp feedback on top of a feedforward profile, simulated with the plant's own model.

The rig measures dp across the piston. The loop adds a PI correction to the feedforward
voltage: ``U = U_ff + clamp(kp dp_m + ki int dp_m, +-max_correction_v)``, where ``dp_m`` is the
measured dp (the plant's dp plus the sensor's noise, a new value every ``dp_sample_time_s``,
linear between samples). The correction starts when the piston passes ``start_position_m``
(the feedforward's nominal window start: the start-up transient is the feedforward's job, a
loop acting on the start-up's 300 Pa would fight it) and reaches the motor through the
inverter's delay, modelled as three first-order lags of a third of ``inverter_delay_s`` each
(the same mean delay as a dead time, with a smooth right-hand side for the integrator). The
integral stops while the correction is clamped (anti-windup). A positive dp means the gas
ahead of the piston is compressed, the piston lags behind the gas: the correction raises the
voltage.

The closed loop is a :class:`fcopt.plant.Plant` whose state is the plant's followed by the
loop's four states and whose parameter vector is the plant's followed by the loop's: the
ordinary :class:`fcopt.simulate.Simulator` integrates it with the plant's CasADi Functions
(events, outputs and the valid window as for any run). With ``kp = ki = 0`` it is the open
loop exactly.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections import OrderedDict
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from fcopt.plant import build_plant, steady_initial_state
from fcopt.plant.model import Plant, StateInfo
from fcopt.problem import Problem
from fcopt.simulate.run import SimulationResult, simulate_problem
from fcopt.simulate.simulator import SimulationOptions, Simulator

#: Scale of the integral state (Pa s): 100 Pa for 1 s.
_Z_SCALE = 100.0
#: Lags that stand for the inverter's dead time.
N_LAGS = 3
LOOP_PARAMETERS = ("feedback.kp_v_per_pa", "feedback.ki_v_per_pa_s", "feedback.lag_s", "feedback.start_position_m",
                   "feedback.max_correction_v", "inverter.min_voltage_v", "inverter.max_voltage_v")


@dataclass(frozen=True)
class FeedbackGains:
    """PI gains on the measured dp."""

    kp_v_per_pa: float
    ki_v_per_pa_s: float

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return dataclasses.asdict(self)


def noise_knots(problem: Problem) -> np.ndarray:
    """Sample times of the dp sensor over the simulated duration."""
    dt = problem.feedback.dp_sample_time_s
    n = int(np.ceil(problem.simulation.duration_s / dt)) + 2
    return dt * np.arange(n)


def closed_loop_plant(plant: Plant, knots: np.ndarray) -> Plant:
    """The plant with the dp loop (see the module's docstring); noise sampled at ``knots``."""
    nx, n_p = plant.nx, plant.p_nominal.size
    n_loop = len(LOOP_PARAMETERS)
    n_noise = int(np.asarray(knots).size)
    x = ca.SX.sym("x", nx + 1 + N_LAGS)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", n_p + n_loop + n_noise)
    valve = ca.SX.sym("valve_target")
    xp, pp = x[:nx], p[:n_p]
    kp, ki, lag, s_on, c_max, u_lo, u_hi = (p[n_p + i] for i in range(n_loop))
    noise = p[n_p + n_loop:]
    st_t, st_s = plant.states[0], plant.states[1]
    t = st_t.ref0 + st_t.scale * xp[0]
    s = st_s.ref0 + st_s.scale * xp[1]
    interp = ca.interpolant("dp_noise", "linear", [list(map(float, knots))], 1)
    dp_m = plant.dp(xp, pp) + interp(ca.fmin(ca.fmax(t, float(knots[0])), float(knots[-1])), noise)
    z = _Z_SCALE * x[nx]
    w = [x[nx + 1 + i] for i in range(N_LAGS)]
    on = ca.if_else(s >= s_on, 1.0, 0.0)
    raw = kp * dp_m + ki * z
    corr = ca.fmin(ca.fmax(raw, -c_max), c_max)
    free = ca.if_else(ca.fabs(raw) < c_max, 1.0, 0.0)
    u_app = ca.fmin(ca.fmax(u + w[-1], u_lo), u_hi)
    inputs = [on * corr] + w[:-1]
    dw = [(a - b) / lag for a, b in zip(inputs, w, strict=True)]
    xdot = ca.vertcat(plant.f(xp, u_app, pp, valve), on * free * dp_m / _Z_SCALE, *dw)
    f = ca.Function("closed_loop_f", [x, u, p, valve], [xdot])
    y = ca.Function("closed_loop_outputs", [x, u, p, valve], [plant.outputs(xp, u_app, pp, valve)])
    dp = ca.Function("closed_loop_dp", [x, p], [plant.dp(xp, pp)])
    states = plant.states + (StateInfo("loop_integral", "Pa s", "integral of the measured dp", 0.0, _Z_SCALE),) + tuple(
        StateInfo(f"loop_lag[{i}]", "V", f"correction after lag {i + 1} of the inverter delay") for i in range(N_LAGS))
    names = plant.parameter_names + LOOP_PARAMETERS + tuple(f"feedback.noise[{j}]" for j in range(n_noise))
    return replace(plant, states=states, parameter_names=names,
                   p_nominal=np.r_[plant.p_nominal, np.zeros(n_loop + n_noise)], f=f, f_smooth=f, outputs=y,
                   outputs_smooth=y, dp=dp)


def loop_parameters(problem: Problem, gains: FeedbackGains, start_position_m: float) -> np.ndarray:
    """The loop's part of the parameter vector (without the noise)."""
    fb, inv = problem.feedback, problem.inverter
    return np.array([gains.kp_v_per_pa, gains.ki_v_per_pa_s, fb.inverter_delay_s / N_LAGS, start_position_m,
                     fb.max_correction_v, inv.min_voltage_v, inv.max_voltage_v], dtype=float)


def noise_seed(problem: Problem, seed: int) -> int:
    """A noise seed for one rig: ``seed`` mixed with the rig's resolved values, so each
    Monte Carlo draw has its own noise and the same draw always the same."""
    digest = hashlib.sha256(f"{seed}:{problem.resolved_sha256}".encode()).hexdigest()
    return int(digest[:12], 16)


class _LoopRig:
    def __init__(self, problem: Problem, cells_per_volume: int | None, cells_pipe: int | None):
        from fcopt.plant import PlantConfig

        cfg = PlantConfig.from_problem(problem)
        if cells_per_volume is not None:
            cfg = replace(cfg, cells_per_volume=cells_per_volume)
        if cells_pipe is not None:
            cfg = replace(cfg, cells_pipe=cells_pipe)
        self.plant = build_plant(problem, cfg)
        self.knots = noise_knots(problem)
        self.loop = closed_loop_plant(self.plant, self.knots)
        self.simulators: dict = {}


_RIGS: OrderedDict = OrderedDict()


def _rig(problem: Problem, cells_per_volume, cells_pipe) -> _LoopRig:
    from fcopt.studies.tasks import plant_signature

    key = (plant_signature(problem), cells_per_volume, cells_pipe, problem.feedback.dp_sample_time_s,
           problem.simulation.duration_s)
    rig = _RIGS.get(key)
    if rig is None:
        rig = _RIGS[key] = _LoopRig(problem, cells_per_volume, cells_pipe)
        while len(_RIGS) > 8:
            _RIGS.popitem(last=False)
    _RIGS.move_to_end(key)
    return rig


def simulate_feedback(problem: Problem, schedule, gains: FeedbackGains, *, start_position_m: float, seed: int = 0,
                      cells_per_volume: int | None = None, cells_pipe: int | None = None) -> SimulationResult:
    """Simulate the feedforward ``schedule`` with the dp loop on the rig of ``problem``.

    Parameters
    ----------
    problem : the rig (its ``[feedback]`` keys give the sensor and the inverter's delay).
    schedule : the feedforward (a profile by position or by time, or a constant voltage).
    gains : the PI gains.
    start_position_m : the loop acts from this piston position on.
    seed : the sensor noise's seed (mixed with the rig's values, :func:`noise_seed`).
    cells_per_volume, cells_pipe : grid (default: the problem's).
    """
    rig = _rig(problem, cells_per_volume, cells_pipe)
    options = SimulationOptions.from_problem(problem)
    key = (type(schedule).__name__, getattr(schedule, "by", None), getattr(schedule, "knots", None), options)
    sim = rig.simulators.get(key)
    if sim is None:
        sim = rig.simulators[key] = Simulator(rig.loop, schedule, options)
    p_rig = rig.plant.parameters(problem)
    rng = np.random.default_rng(noise_seed(problem, seed))
    noise = rng.normal(0.0, problem.feedback.dp_noise_pa, rig.knots.size) if problem.feedback.dp_noise_pa > 0 else \
        np.zeros(rig.knots.size)
    p = np.r_[p_rig, loop_parameters(problem, gains, start_position_m), noise]
    init = steady_initial_state(rig.plant, p_rig, s0_m=problem.cylinder.start_position_m)
    init = replace(init, x=np.r_[init.x, np.zeros(1 + N_LAGS)])
    return simulate_problem(problem, schedule, plant=rig.loop, simulator=sim, initial=init, p=p)


__all__ = ["FeedbackGains", "LOOP_PARAMETERS", "N_LAGS", "closed_loop_plant", "loop_parameters", "noise_seed",
           "simulate_feedback"]
