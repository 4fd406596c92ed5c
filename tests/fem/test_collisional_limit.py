"""The explicit collisional pressure's step limit, in both backends (``COLLISIONAL_LIMIT``).

p_c = γ f_a d² γ̇² is taken from the last step's velocities; its step number
Θ = Δt d² f_a γ̇ / (c Δx²) (:func:`femgran.closures.kinetic.collisional_number`) above about 1
feeds itself. Measured (FEM, set 1, a = 3, 7.14 mm, k–ε air, 2 ranks, resumed from its state at
0.8 s): at Δt = 2.5 ms, Θ = 1.4–4.9 in the bed row and the deposit's kinetic energy grows from
0.04 to 10 J/m by 0.85 s, the mechanical energy by 11 J/m; at Δt/2 (Θ <= 0.7) and Δt/4 it
comes to rest; without p_c, or with the step split where Θ > 1, too. A step starting above
the limit is split like a Courant halving.
"""

import math

import numpy as np
import pytest

from femgran import scenes
from femgran.closures.kinetic import DENSE_PACKING, collisional_number
from femgran.fv.solver import COLLISIONAL_LIMIT
from femgran.run import _fem, _fv

RATE = 50.0  # 1/s: Θ = 1.24 at 1 cm and Δt = 2.5 ms for 3 mm beads at c = 0.6, e = 0.95
LAYER = ("physics.fluid=none", "physics.collisions=true", "initial.x0=0.3", "initial.h0=0.05",
         "geometry.length=0.3", "geometry.height=0.1", "numerics.fv.dx=0.01",
         "numerics.fem.h=0.01", "numerics.fv.dt=0.0025", "numerics.fem.dt=0.0025",
         "boundary.solid_wall=free-slip")


def _theta(c, rate, dt, dx, d=0.003, e=0.95):
    g = 1.0 / (1.0 - (c / DENSE_PACKING) ** (1.0 / 3.0))
    fa = 2.0 * c**2 * (1.0 + e) * g  # thesis 2.22
    return dt * d**2 * fa * rate / (c * dx**2)


def test_collisional_number_is_the_thesis_pressure_factor_over_c():
    c = np.array([0.0, 0.1, 0.3, 0.6])
    got = collisional_number(c, 40.0, 0.003, 0.95, 0.0025, 1e-4)
    want = np.r_[0.0, [_theta(x, 40.0, 0.0025, 0.01) for x in c[1:]]]
    np.testing.assert_allclose(got, want, rtol=1e-13)


def _sheared_layer(backend, *extra):
    """A packed 5 cm layer in simple shear u = RATE y (top speed 2.5 m/s)."""
    scene = scenes.get("set1", [*LAYER, *extra])
    if backend == "fv":
        sol = _fv(scene)
        sol.u[1:-1, :] = RATE * sol.grid.yc[None, :]
    else:
        sol = _fem(scene)
        sol.u.interpolate(lambda x: np.vstack([RATE * x[1], 0.0 * x[0]]))
        sol.u.x.scatter_forward()
        sol._reference_state()  # the energy check's start: this state, with its kinetic energy
    return sol


@pytest.mark.parametrize("backend", ["fv", "fem"])
def test_a_step_above_the_collisional_limit_is_split(backend):
    sol = _sheared_layer(backend)
    dt = sol.dt
    expect = _theta(0.6, RATE, dt, 0.01)
    assert expect > COLLISIONAL_LIMIT
    assert sol.start_courant(dt) < 1.0  # the transport alone would not split it
    assert sol.start_collisional(dt) == pytest.approx(expect, rel=1e-6)
    assert sol.start_collisional(dt / 2) < COLLISIONAL_LIMIT
    info = sol.step()
    assert info.substeps >= 2
    assert math.isclose(sol.t, dt)
    # without halvings the step is taken whole; without collisions there is no number
    assert _sheared_layer(backend, "numerics.fv.max_halvings=0",
                          "numerics.fem.max_halvings=0").step().substeps == 1
    dry = _sheared_layer(backend, "physics.collisions=false")
    assert dry.start_collisional(dt) == 0.0 and dry.step().substeps == 1
