"""``numerics.fv.inflow``: how a packed cell counts the inflow of an emptier donor.

With ``"packed"`` (the default) a packed receiving cell weighs every inflow at 1 in its packing
row, which caps the fall of a dilute cell above it at about (c* − c)/c* Δy/Δt and passes the
same volume sideways: a creep set by the step. Faces whose donor is empty carry nothing and
nothing resists them unless the cell they point into is packed: on a resting deposit in air they
fall freely and their drag drives the air (the FV demo at 2 cm and 5 ms did not come to rest by
2 s). With ``"donor"`` the weight is the donor's c_up/c* where it holds material (1 only for an
empty donor), and the velocity of a face that carries nothing is held to its cell's own motion.
"""

import numpy as np
import pytest

from femgran import scenes
from femgran.fv.solver import EMPTY, _hold_unfed_axis, _side_weights
from femgran.run import run
from femgran.scene import SceneError

C_STAR = 0.6


@pytest.mark.parametrize("inflow, expect", [("packed", 1.0), ("donor", 0.08)])
def test_a_packed_cell_weighs_a_dilute_donor_by_the_inflow_rule(inflow, expect):
    c_lo = np.array([0.08, 0.0, 0.08]) * C_STAR  # dilute, empty, dilute donors
    c_hi = np.array([0.995, 0.995, 0.5]) * C_STAR  # packed, packed, unpacked receivers
    packed_hi = (c_hi >= 0.99 * C_STAR).astype(float)
    w_lo, w_hi = _side_weights(c_lo, c_hi, np.zeros(3), packed_hi, np.ones(3), C_STAR, inflow)
    np.testing.assert_allclose(w_lo, [0.08, 0.0, 0.08])  # the donor sees its own outflow
    # the receiver: the rule for a dilute donor; 1 for an empty one; c_up if it is not packed
    np.testing.assert_allclose(w_hi, [expect, 1.0, 0.08])


def test_a_face_that_carries_nothing_is_held_to_its_cells_motion():
    # one column of four cells, bottom to top; the top cell is empty
    c = np.array([[0.6, 0.6, 0.3, 0.0]])
    empty = EMPTY * C_STAR
    for below, expect in ((-0.01, -0.01), (0.2, 0.0), (-5.0, -3.0)):
        vel = np.array([[-0.02, below, -3.0]])  # faces 0|1, 1|2, 2|3
        held = _hold_unfed_axis(vel, c, empty, axis=1)
        # only the face 2|3 (donor: the empty top cell) changes, and never speeds up
        np.testing.assert_array_equal(held[0, :2], vel[0, :2])
        assert held[0, 2] == expect
    rising = np.array([[-0.02, -0.01, 0.4]])  # its donor is the cell holding 0.3 c*: fed
    np.testing.assert_array_equal(_hold_unfed_axis(rising, c, empty, axis=1), rising)


def test_several_species_refuse_the_donor_inflow():
    with pytest.raises(SceneError, match="numerics.fv.inflow"):
        run(scenes.get("A1.4", ["numerics.fv.inflow=donor"]), backend="fv")


def test_collapse_with_collisional_stress_comes_to_rest_with_the_donor_inflow():
    """Dry, a = 2, 2 cm, collisions on: at rest from 1.47 s (measured; with the packed rule
    from 1.27 s, ``tests/fv/test_fv_ladder.py``). The held empty faces alone, with the packed
    weight, did not come to rest by 2 s: the dilute cells above packed ones kept creeping."""
    inflow = "donor"
    s = scenes.get("set1", ["physics.fluid=none", "physics.collisions=true",
                            "initial.aspect_ratio=2", "geometry.length=0.8",
                            "numerics.fv.dx=0.02", "time.t_end=2.0", "output.paraview=false",
                            "output.png=false", f"numerics.fv.inflow={inflow}"])
    res = run(s, backend="fv")
    assert res.status == "completed" and res.summary["time_to_rest"] is not None
    assert res.summary["mass_drift_rel"] < 1e-12 and res.summary["c_overshoot_max"] < 1e-3 * 0.6


@pytest.mark.slow
def test_the_demo_scene_in_air_comes_to_rest_with_the_donor_inflow(tmp_path):
    """Set 1 in k–ε air with collisions at the demo's 2 cm and 5 ms: with the packed inflow
    weight it creeps at 6–35 cm/s to 2 s (its front fixed from 1.3 s); with the donor weight
    and held empty faces it comes to rest with the same front (measured: 0.5675 against
    0.5688 m, at rest at 1.975 s)."""
    runs = {}
    for inflow in ("packed", "donor"):
        s = scenes.get("set1", ["numerics.fv.dx=0.02", "numerics.fv.dt=0.005",
                                "time.t_end=2.0", "output.paraview=false", "output.png=false",
                                f"numerics.fv.inflow={inflow}"])
        runs[inflow] = run(s, backend="fv", out=tmp_path / inflow).summary
    donor, packed = runs["donor"], runs["packed"]
    assert donor["time_to_rest"] is not None
    assert abs(donor["x_front_final"] - packed["x_front_final"]) < 0.01 * packed["x_front_final"]
    assert donor["mass_drift_rel"] < 1e-12
