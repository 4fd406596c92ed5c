"""Coulomb friction on the FEM backend (issue 4, rung 3 on the flat channel with rotated gravity,
and the wall friction of thesis §3.2): a launched block decelerates at g tan φ, layers rest
below the friction angle and slide above it, heaps below φ stay and above φ slump, Coulomb side
walls carry part of a layer's weight. Every run keeps rung 5's conservation and bounds.

These are the FV ladder's cases (tests/fv/test_fv_ladder.py) with the same tolerances: the FEM
friction projection is the FV one on the RTCF1 dofs.
"""

import math

import numpy as np
import pytest
from _rungs import bounds_and_mass, min_c
from test_ladder import cell_velocity, layer

from femgran import scenes
from femgran.fem.solver import FEMSolver

G = 9.81
TAN26 = math.tan(math.radians(26.0))
DRY = ["physics.fluid=none", "physics.collisions=false"]


def scene(*extra):
    """Thesis set 1, dry, with friction (φ = 26°, Coulomb walls)."""
    return scenes.get("set1", DRY + ["numerics.fem.dt=0.0025"] + list(extra))


def friction_layer(*extra):
    """The packed layer of rung 1 with friction inside and on the walls."""
    return layer("physics.friction=true", "boundary.solid_wall=coulomb", *extra)


def _block(*extra):
    """A long thin packed block (0.4 m × 5 cm) on a 1 m channel, 1 cm cells."""
    return FEMSolver(scene("initial.x0=0.4", "initial.h0=0.05", "initial.x_start=0.1",
                           "geometry.length=1.0", "geometry.height=0.2", "numerics.fem.h=0.01",
                           *extra))


def _mean_velocity(sol, where=None):
    vel = cell_velocity(sol)
    c = sol.c.x.array[: sol._nq]
    w = c if where is None else c * where
    return float((w * vel[:, 0]).sum() / w.sum())


def test_launched_block_decelerates_at_g_tan_phi():
    sol = _block()
    both = 0.5 * (sol._c_sides[0] + sol._c_sides[1]) > 0
    ex = _unit_x(sol)
    sol.u.x.array[:] = np.where(both & (ex != 0), ex, 0.0) * sol.inner  # u = 1 m/s
    sol._reference_state()
    assert _mean_velocity(sol) == pytest.approx(1.0, rel=1e-9)
    t, u = [], []
    for _ in range(70):
        sol.step()
        t.append(sol.t)
        u.append(_mean_velocity(sol))
    t, u = np.array(t), np.array(u)
    keep = u > 0.2
    decel = -np.polyfit(t[keep], u[keep], 1)[0]
    assert decel == pytest.approx(G * TAN26, rel=0.05)
    bounds_and_mass(sol)


def _unit_x(sol):
    """RT dofs of the field (1, 0): ±|e| on vertical facets, 0 on horizontal ones."""
    from dolfinx import fem

    f = fem.Function(sol.V)
    f.interpolate(lambda x: np.vstack([np.ones_like(x[0]), np.zeros_like(x[0])]))
    return f.x.array.copy()


@pytest.mark.parametrize("tilt, rests", [(20.0, True), (24.0, True), (30.0, False)])
def test_layer_on_a_tilted_bed_rests_below_the_friction_angle(tilt, rests):
    """A layer from wall to wall under gravity tilted by θ is a heap of surface slope θ."""
    sol = FEMSolver(friction_layer(f"geometry.gravity_angle={tilt}"))
    peak, c_min = 0.0, min_c(sol)
    for _ in range(160):  # 0.4 s
        sol.step()
        peak = max(peak, sol.max_speed())
        c_min = min(c_min, min_c(sol))
    if rests:
        assert peak < 1e-3
    else:
        assert sol.max_speed() > 0.05
    bounds_and_mass(sol, c_min)


def test_wall_friction_carries_part_of_the_weight_janssen():
    """With Coulomb side walls the layer still rests but the walls hold some weight."""
    sol = FEMSolver(friction_layer())
    for _ in range(200):
        sol.step()
    assert sol.max_speed() < 1e-3
    hydro = sol.c_star * sol.gamma * G * (0.1 - 0.005)
    bottom = sol._xc[:, 1] < 0.01
    p = sol.p.x.array[: sol._nq]
    assert np.all(p[bottom] <= hydro * (1 + 1e-9))
    at_wall = bottom & (sol._xc[:, 0] < 0.01)
    assert p[at_wall].max() < 0.95 * hydro
    bounds_and_mass(sol)


def _heap(slope_deg):
    """A symmetric packed heap of surface slope θ in the middle of a 0.6 m box, 5 mm cells."""
    sol = FEMSolver(scene("initial.x0=0.1", "initial.h0=0.05", "initial.concentration=0.01",
                          "geometry.length=0.6", "geometry.height=0.2", "numerics.fem.h=0.005"))
    dy = 0.005

    def fraction(x, y):
        top = 0.06 - np.abs(x - 0.3) * math.tan(math.radians(slope_deg))
        # cells fully under the surface are packed; the cut cell holds its filled fraction
        return sol.c_star * np.clip((top - (y - dy / 2)) / dy, 0.0, 1.0)

    sol.set_fractions(fraction)
    return sol


@pytest.mark.slow
def test_heap_below_friction_angle_stays_and_above_slumps():
    gentle = _heap(18.0)
    for _ in range(160):  # 0.4 s
        gentle.step()
    assert gentle.max_speed() < 1e-3
    bounds_and_mass(gentle)
    steep = _heap(40.0)
    moved = 0.0
    for _ in range(40):
        steep.step()
        moved = max(moved, steep.max_speed())
    assert moved > 0.05
    bounds_and_mass(steep)
