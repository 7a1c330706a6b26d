"""Physics of the plant model against answers no parameter can tune.

Closed-form thermodynamics (isentropic compression), linear acoustics (organ-pipe modes),
conservation of mass (an algebraic identity of the finite volumes and its integral), and a
free piston carried by the gas (dp -> 0).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from fcopt.plant import PlantConfig, build_plant, steady_initial_state

GAMMA = 1.4
R_AIR = 287.05


def _closed_problem(problem, **changes):
    values = {"piston.rolling_coefficient": 0.0, "cable.mass_kg": 0.0}
    values.update(changes)
    return problem.replace(**values)


def _closed_plant(problem, cells=8, **cfg):
    config = PlantConfig.from_problem(problem, cells_per_volume=cells, inlet="closed", outlet="closed",
                                      leakage_enabled=False, valve_enabled=False, motor_enabled=False, **cfg)
    return build_plant(problem, config)


def _uniform_state(plant, s0, v0, moving_gas=True):
    """Gas at the supply state; with ``moving_gas`` every face moves with the grid (w_j)."""
    x = np.zeros(plant.nx)
    names = plant.state_names
    x[plant.index["s"]] = s0
    x[plant.index["v"]] = v0
    n = plant.config.cells_per_volume
    if moving_gas:
        rho = plant.states[plant.index["rho_1"].start].ref0
        area = math.pi / 4 * 0.25 ** 2
        scale = plant.states[plant.index["mdot_1"].start].scale if n > 1 else 1.0
        for j in range(1, n):
            x[plant.index["mdot_1"].start + j - 1] = rho * area * v0 * j / n / scale
            x[plant.index["mdot_2"].start + j - 1] = rho * area * v0 * (1 - j / n) / scale
    assert len(names) == x.size
    return x


def _integrate(plant, x0, p, t_grid, u=1.0, valve=0.0, rtol=1e-10, atol=1e-10, quad=None):
    x = ca.SX.sym("x", plant.nx)
    dae = {"x": x, "ode": plant.f(x, u, p, valve)}
    if quad is not None:
        dae["quad"] = quad(x)
    integ = ca.integrator("I", "cvodes", dae, 0.0, list(t_grid),
                          {"abstol": atol, "reltol": rtol, "max_num_steps": 200000})
    res = integ(x0=x0)
    return np.array(res["xf"]), (np.array(res["qf"]) if quad is not None else None)


def _volume_means(plant, xs, problem):
    """Volume-averaged pressure, and the volume, of each cylinder volume (physical)."""
    x = plant.unscale(xs)
    n = plant.config.cells_per_volume
    s = x[plant.index["s"]]
    dead, stroke = problem.cylinder.dead_length_m, problem.cylinder.stroke_m
    area = math.pi / 4 * problem.cylinder.diameter_m ** 2
    out = {}
    for vol, length in ((1, dead + s), (2, dead + stroke - s)):
        rho = x[plant.index[f"rho_{vol}"]]
        T = x[plant.index[f"T_{vol}"]]
        p = rho * R_AIR * T
        out[vol] = (p.mean(axis=0), area * length, rho.mean(axis=0), T.mean(axis=0))
        assert p.shape[0] == n
    return out


def test_isentropic_compression_follows_p_v_gamma(problem_116):
    """A frictionless piston moving at constant speed between closed ends: p V^gamma = const.

    Slow compared with the acoustics (0.3 m/s against 343 m/s), so the pressure is uniform and
    every cell is compressed isentropically. Tolerance 0.1 % (the issue's); the finite volumes
    conserve entropy exactly apart from the central-difference transport and the wall friction,
    whose effect over 1 m of travel is far smaller.
    """
    problem = _closed_problem(problem_116)
    plant = _closed_plant(problem, cells=8, piston_mode="prescribed")
    p = plant.parameters(problem)
    x0 = _uniform_state(plant, 1.0, 0.3)
    xs, _ = _integrate(plant, x0, p, np.linspace(0.5, 3.5, 7))
    start = _volume_means(plant, x0[:, None], problem)
    after = _volume_means(plant, xs, problem)
    for vol in (1, 2):
        p0, v0, _, t0 = (a[0] if np.ndim(a) else a for a in start[vol])
        pt, vt, _, tt = after[vol]
        invariant = pt * vt ** GAMMA / (p0 * v0 ** GAMMA)
        assert np.max(np.abs(invariant - 1.0)) < 1e-3, (vol, invariant)
        # the temperature follows T V^(gamma-1) = const alike
        t_invariant = tt * vt ** (GAMMA - 1) / (t0 * v0 ** (GAMMA - 1))
        assert np.max(np.abs(t_invariant - 1.0)) < 1e-3, (vol, t_invariant)
    # the compression is real: volume 2 shrank by about a quarter and its pressure rose
    assert after[2][1][-1] < 0.8 * start[2][1]
    assert after[2][0][-1] > 1.3 * start[2][0][0]


@pytest.mark.parametrize("cells", [8, 32])
def test_first_acoustic_mode_of_closed_column(problem_116, cells):
    """Lowest eigenfrequency of each closed gas column is the organ-pipe value c / (2 L).

    Linearised about rest (piston held). At 32 cells the issue asks for 2 %; a staggered
    second-order scheme is off by (pi/N)^2/24, 0.04 % at 32 cells and 0.6 % at 8, so 2 % holds
    at both grids and is a real check of the inertia and compressibility terms.
    """
    problem = _closed_problem(problem_116)
    plant = _closed_plant(problem, cells=cells, piston_mode="prescribed")
    p = plant.parameters(problem)
    s0 = 1.2
    x0 = _uniform_state(plant, s0, 0.0, moving_gas=False)
    x = ca.SX.sym("x", plant.nx)
    jac = ca.Function("J", [x], [ca.jacobian(plant.f(x, 1.0, p, 0.0), x)])
    eig = np.linalg.eigvals(np.array(jac(x0)))
    freqs = np.sort(eig.imag[eig.imag > 1.0]) / (2 * math.pi)
    c = math.sqrt(GAMMA * R_AIR * problem.gas.inlet_temperature_k)
    dead, stroke = problem.cylinder.dead_length_m, problem.cylinder.stroke_m
    expected = sorted([c / (2 * (dead + s0)), c / (2 * (dead + stroke - s0))])
    # the two lowest frequencies are the first modes of volume 2 (longer) and volume 1
    assert freqs[0] == pytest.approx(expected[0], rel=0.02)
    assert np.min(np.abs(freqs - expected[1])) / expected[1] < 0.02
    # modes are nearly undamped (wall friction only): damping ratio below 1e-2
    lowest = eig[np.argmin(np.abs(eig.imag / (2 * math.pi) - expected[0]))]
    assert -lowest.real / abs(lowest) < 1e-2


def test_mass_balance_is_an_identity_of_the_finite_volumes(problem_116, plant_116):
    """d(gas mass)/dt = inflow - outflow at arbitrary (non-equilibrium) states, to rounding."""
    plant = plant_116
    p = plant.parameters(problem_116)
    x = ca.SX.sym("x", plant.nx)
    y = plant.outputs(x, 1.9, p, 1.0)
    mass = y[plant.output_index("gas_mass_kg")]
    dmass_dt = ca.jtimes(mass, x, plant.f(x, 1.9, p, 1.0))
    net = y[plant.output_index("inflow_kg_per_s")] - y[plant.output_index("nozzle_kg_per_s")]
    check = ca.Function("check", [x], [dmass_dt, net])
    rng = np.random.default_rng(7)
    base = steady_initial_state(plant, p, s0_m=0.1).x
    for _ in range(5):
        xr = base + rng.normal(0.0, 0.5, plant.nx)       # ~50 Pa, 0.5 K, 50 % flow perturbations
        xr[plant.index["s"]] = rng.uniform(0.1, 3.5)
        xr[plant.index["v"]] = rng.uniform(-0.2, 1.0)
        xr[plant.index["valve"]] = rng.uniform(0, 1)
        d, n = (float(v) for v in check(xr))
        # relative to the nominal mass flow: the identity holds to double rounding
        assert abs(d - n) < 1e-10 * plant.nominal_mass_flow_kg_per_s, (d, n)


def test_integrated_mass_is_conserved(problem_116, plant_116):
    """Over a baseline start-up, inflow - outflow integrated equals the change of content (1e-8)."""
    plant = plant_116
    p = plant.parameters(problem_116)
    init = steady_initial_state(plant, p, s0_m=0.1)
    xsym = ca.SX.sym("xq", plant.nx)
    y = plant.outputs(xsym, 1.95, p, 1.0)
    net = ca.Function("net", [xsym], [y[plant.output_index("inflow_kg_per_s")] - y[plant.output_index("nozzle_kg_per_s")]])
    mass = ca.Function("mass", [xsym], [y[plant.output_index("gas_mass_kg")]])
    xs, qs = _integrate(plant, init.x, p, [0.5, 1.5], u=1.95, valve=1.0, rtol=1e-10, atol=1e-9,
                        quad=lambda xx: net(xx))
    m0 = float(mass(init.x))
    for k in range(xs.shape[1]):
        change = float(mass(xs[:, k])) - m0
        assert abs(change - qs[0, k]) / m0 < 1e-8, (change, qs[0, k])
    # and the piston moved (the run was not trivially steady)
    assert plant.unscale(xs)[plant.index["s"], -1] > 0.2


def test_free_piston_is_carried_by_the_gas(problem_116):
    """No motor, no friction, no leakage: the piston moves with the gas and dp -> 0.

    In steady motion m_P dv/dt = dp A = 0. Started with gas and piston moving at the nozzle's
    gas velocity, the piston's oscillation on its gas springs decays through the supply losses
    and the nozzle; the cylinder's organ-pipe modes (~1-2 Pa at 30-90 Hz) are nearly undamped in
    an adiabatic model, so dp is averaged over 20-24 s (hundreds of acoustic periods, after the
    slow piston and entropy modes have decayed; a 20 m stroke gives the piston room). Bounds:
    mean dp within 0.02 Pa of 0 (measured: 0.002 Pa, against 66 Pa RMS in the first 4 s), the
    velocity within 1e-3 of V_N / A.
    """
    problem = _closed_problem(problem_116, **{"cylinder.stroke_m": 20.0, "cylinder.end_of_measurement_m": 19.0})
    config = PlantConfig.from_problem(problem, leakage_enabled=False, valve_enabled=False, motor_enabled=False)
    plant = build_plant(problem, config)
    p = plant.parameters(problem)
    area = math.pi / 4 * problem.cylinder.diameter_m ** 2
    v_gas = problem.flow.flow_m3_per_h / 3600 / area
    x0 = np.zeros(plant.nx)
    x0[plant.index["s"]] = 0.5
    x0[plant.index["v"]] = v_gas
    for block in ("mdot_pipe", "mdot_1", "mdot_2"):
        x0[plant.index[block]] = 1.0                    # nominal mass flow on every face
    xs, _ = _integrate(plant, x0, p, np.linspace(20.0, 24.0, 4001), rtol=1e-8, atol=1e-8)
    dp = np.array(plant.dp.map(xs.shape[1])(xs, p)).ravel()
    v = plant.unscale(xs)[plant.index["v"]]
    assert abs(np.mean(dp)) < 0.02, np.mean(dp)
    assert np.max(np.abs(v / v_gas - 1.0)) < 1e-3
    # early on the piston was not in equilibrium: the test is not trivially satisfied
    xs_early, _ = _integrate(plant, x0, p, np.linspace(1.0, 2.0, 11), rtol=1e-8, atol=1e-8)
    dp_early = np.array(plant.dp.map(xs_early.shape[1])(xs_early, p)).ravel()
    assert np.max(np.abs(dp_early)) > 10.0
