"""``numerics.fem.inflow``: the FEM mirror of the FV's donor inflow rule (``numerics.fv.inflow``).

With ``"donor"`` a packed receiving cell weighs the inflow of a fed donor at c_up/c* in its
packing row (1 only for an empty donor), and a facet that carries nothing (its donor empty, its
cells not) is held to the receiving cell's own motion after the transport: the flux through its
opposite facet when that goes the same way, else zero (``FEMSolver._hold_unfed``). On the same
grid the FEM step is then the FV step, as with the packed rule
(``tests/fem/test_crosscheck_fv.py``, ``tests/fem/test_fem_fluid.py``).
"""

import numpy as np
import pytest

from femgran import scenes
from femgran.closures.xp import NP
from femgran.fem import terms
from femgran.fem.solver import FEMSolver
from femgran.fv.solver import EMPTY, FVSolver, _side_weights
from femgran.run import run
from femgran.scene import SceneError

GRID = ["numerics.fv.dx=0.02", "numerics.fem.h=0.02", "numerics.fv.dt=0.005",
        "numerics.fem.dt=0.005", "output.paraview=false", "output.png=false"]
DRY = ["physics.fluid=none", "physics.collisions=true", "initial.aspect_ratio=2",
       "geometry.length=0.8", *GRID]
AIR = ["physics.friction=false", *GRID]  # set 1: k–ε air with collisions


def _rule(inflow):
    return [f"numerics.fv.inflow={inflow}", f"numerics.fem.inflow={inflow}"]


@pytest.mark.parametrize("inflow", ["packed", "donor"])
def test_the_fem_donor_weights_are_the_fv_side_weights(inflow):
    rng = np.random.default_rng(3)
    c_star = 0.6
    c_lo = c_star * rng.choice([0.0, 1e-12, 0.05, 0.5, 0.995, 1.0], 200)
    c_hi = c_star * rng.choice([0.0, 1e-12, 0.05, 0.5, 0.995, 1.0], 200)
    vel = rng.choice([-1.0, 1.0], 200) * rng.uniform(1e-6, 1.0, 200)
    packed_lo, packed_hi = (np.where(c >= 0.99 * c_star, 1.0, 0.0) for c in (c_lo, c_hi))
    w_lo, w_hi = _side_weights(c_lo, c_hi, packed_lo, packed_hi, vel, c_star, inflow)
    # the FEM's side + is the FV's low cell, its flux + → − the FV's velocity
    empty = EMPTY if inflow == "donor" else None
    wp, wm = terms.donor_weights(vel, c_lo / c_star, c_hi / c_star, packed_lo, packed_hi, NP,
                                 empty)
    np.testing.assert_array_equal(wp, w_lo)
    np.testing.assert_array_equal(wm, w_hi)
    fed_into_packed = (np.where(vel > 0, c_lo, c_hi) > EMPTY * c_star) & (
        np.where(vel > 0, packed_hi, packed_lo) > 0) & (np.maximum(wp, wm) < 1.0)
    assert fed_into_packed.any() == (inflow == "donor")


@pytest.mark.parametrize("scene, overrides, steps, atol", [
    # measured 6.3e-9 after 120 steps: the friction VI's diagonal shift, 1e-9 against 1e-12
    ("set1", DRY, 120, 1e-7),
    # measured 1.4e-11 after 80 steps
    ("set1", AIR, 80, 1e-9),
], ids=["dry-collisions-friction", "k-epsilon-air"])
def test_the_fem_step_is_the_fv_step_with_the_donor_inflow(scene, overrides, steps, atol):
    """Dry with collisions and Coulomb friction, and in k–ε air without friction: the same
    fractions cell by cell, and the same kinetic energy (it weighs the held facets), where the
    packed rule's FV run ends far from both (so the rule is at work in these steps)."""
    s = scenes.get(scene, overrides + _rule("donor"))
    fe, fv = FEMSolver(s), FVSolver(s)
    ref = FVSolver(scenes.get(scene, overrides + _rule("packed")))
    for _ in range(steps):
        a, b = fe.step(), fv.step()
        assert a.iterations == b.iterations
        ref.step()
    i = np.floor(fe._xc[:, 0] / fv.grid.dx).astype(int)
    j = np.floor(fe._xc[:, 1] / fv.grid.dy).astype(int)
    c = fe.c.x.array[: fe._nq]
    np.testing.assert_allclose(c, fv.c[i, j], rtol=0, atol=atol)
    assert fe.kinetic_energy() == pytest.approx(fv.kinetic_energy(), rel=100 * atol)
    assert np.abs(ref.c - fv.c).max() > 1e4 * atol


def test_a_facet_that_carries_nothing_is_held_to_its_cells_motion():
    """After a step of the dry collapse the facets whose donor is empty while their two cells
    hold material move no faster than their receiving cell's far facet, and none is faster
    than it was before the hold."""
    s = scenes.get("set1", DRY + _rule("donor"))
    fe = FEMSolver(s)
    seen = 0
    orig = fe._hold_unfed

    def check():
        nonlocal seen
        before = fe.u.x.array.copy()
        orig()
        after = fe.u.x.array
        changed = np.flatnonzero(after[: fe._nv] != before[: fe._nv])
        seen += changed.size
        assert np.all(np.abs(after[changed]) <= np.abs(before[changed]))
        assert np.all(after[changed] * before[changed] >= 0.0)  # never reversed

    fe._hold_unfed = check
    for _ in range(40):
        fe.step()
    assert seen > 0


def test_several_species_and_triangles_refuse_the_donor_inflow():
    with pytest.raises(SceneError, match="numerics.fem.inflow: several species"):
        run(scenes.get("A1.4", ["numerics.fem.inflow=donor"]), backend="fem")
    with pytest.raises(SceneError, match="numerics.fem.inflow: the donor rule"):
        run(scenes.get("set1", ["physics.fluid=none", "physics.friction=false",
                                "physics.collisions=false", "geometry.mesh=unstructured",
                                "numerics.fem.inflow=donor"]), backend="fem")


@pytest.mark.slow
def test_the_demo_scene_in_air_comes_to_rest_with_the_fv_front(tmp_path):
    """Set 1 in k–ε air with collisions and friction at the demo's 2 cm and 5 ms, both rules
    donor: measured FEM at rest from 1.925 s (390 steps), x_F 0.56708 m, u_F 1.3688 m/s; FV at
    rest from 1.95 s (395 steps), 0.56717 m, 1.3694 m/s; front curves within 1.8e-4 m."""
    out = {}
    for backend in ("fem", "fv"):
        s = scenes.get("set1", GRID + _rule("donor") + ["time.t_end=2.0"])
        out[backend] = run(s, backend=backend, out=tmp_path / backend)
    fem, fv = out["fem"].summary, out["fv"].summary
    assert fem["time_to_rest"] is not None and fv["time_to_rest"] is not None
    assert fem["x_front_final"] == pytest.approx(fv["x_front_final"], abs=2e-3)
    assert fem["front_speed_max"] == pytest.approx(fv["front_speed_max"], rel=0.02)
    n = min(len(out["fem"].series["t"]), len(out["fv"].series["t"]))
    gap = np.abs(out["fem"].series["x_front"][:n] - out["fv"].series["x_front"][:n])
    assert gap.max() < 0.05 * s.h0
