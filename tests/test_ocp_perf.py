"""Mid-size benchmark of fcopt.ocp: a 20-state chain of masses, 100 intervals.

The fast test runs a 10-state, 40-interval version for correctness of the structure.
The slow one measures build time and time per IPOPT iteration and guards against the
MUMPS-scaling regression (DEFAULT_IPOPT_OPTIONS): with IPOPT's default MUMPS scaling the
same problem took 3.5 s per iteration here instead of ~0.04 s, so a bound of 0.5 s per
iteration (10x the measured value, for a loaded machine) separates the two clearly.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from fcopt.ocp import OCP, Control, Duration, Phase, RuntimeParameter, State


def chain(n_masses: int, n_intervals: int, *, mode: str = "per_interval") -> OCP:
    """Free chain of masses with cubic springs, force on the last mass (|F| <= 2,
    |dF/dt| <= 4), moved from rest at 0 (runtime x0) to rest at 1 in minimum time plus a
    small control cost; spring constant and damping are runtime parameters."""
    x = ca.SX.sym("x", 2 * n_masses)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", 2)
    k, c = p[0], p[1]
    pos, vel = x[:n_masses], x[n_masses:]
    acc = []
    for i in range(n_masses):
        left = pos[i - 1] if i > 0 else pos[i]
        right = pos[i + 1] if i < n_masses - 1 else pos[i]
        fi = -k * (pos[i] - left) - k * (pos[i] - right) - c * vel[i] - 0.2 * (pos[i] - left) ** 3
        if i == n_masses - 1:
            fi += u
        acc.append(fi)
    f = ca.Function("chain", [x, u, p], [ca.vertcat(vel, *acc)])
    states = [State(f"x{i}", unit="m") for i in range(n_masses)] + [
        State(f"v{i}", unit="m/s") for i in range(n_masses)
    ]
    final = {f"x{i}": 1.0 for i in range(n_masses)} | {f"v{i}": 0.0 for i in range(n_masses)}
    phase = Phase("move", Duration(lower=1.0, upper=60.0, guess=20.0), n_intervals,
                  runtime_initial=True, final=final, lagrange=lambda x, u, p: 0.01 * u**2)
    return OCP(
        states=states, controls=[Control("F", unit="N", lower=-2.0, upper=2.0, rate=4.0)],
        dynamics=f, phases=[phase],
        parameters=[RuntimeParameter("k", value=1.0), RuntimeParameter("c", value=0.3)],
        objective=lambda s: s.duration(0), control_form="linear", duration_mode=mode,
    )


def test_small_chain_per_interval_and_scalar_agree() -> None:
    a = chain(5, 40).build().solve(x0=np.zeros(10))
    b = chain(5, 40, mode="scalar").build().solve(x0=np.zeros(10))
    assert a.success and b.success
    # Same discrete optimum in two formulations; IPOPT tol 1e-8 on a duration of ~15 s.
    assert a.durations[0] == pytest.approx(b.durations[0], rel=1e-6)
    ph = a.phase(0)
    assert np.abs(np.diff(ph.controls[:, 0]) / np.diff(ph.mesh_time)).max() <= 4.0 * (1 + 1e-6)


@pytest.mark.slow
def test_chain_20_states_100_intervals_benchmark() -> None:
    pb = chain(10, 100).build()
    sol = pb.solve(x0=np.zeros(20))
    assert sol.success
    s = sol.stats
    print(f"\nchain 20x100: {s.n_variables} variables, {s.n_constraints} constraints, "
          f"build {pb.build_time:.2f} s, solve {s.solve_time:.2f} s, {s.iterations} iterations, "
          f"{1e3 * s.time_per_iteration:.1f} ms/iteration, functions {s.function_time:.2f} s")
    assert s.time_per_iteration < 0.5
    # Re-solve the built NLP with a stiffer chain, warm-started: no rebuild, still converges.
    stiff = pb.solve(x0=np.zeros(20), params={"k": 1.2}, guess=sol)
    assert stiff.success and stiff.durations[0] < sol.durations[0]
