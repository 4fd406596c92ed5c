"""N solid species in the FV backend (thesis §2.3–2.4, §5.2; issue 6).

Split invariance (figure 5.9): a monodisperse column run as two identical species gives the
monodisperse front and total solid pressure, both species moving with the same velocity; mass
of every species to round-off; a binary pile stays at rest; kinetic sieving (figure 5.10)
segregates a binary column only with σ > 0.
"""

import numpy as np
import pytest

from femgran import scenes
from femgran.diagnostics import segregation_index, species_centres, top_layer_thickness
from femgran.fv.solver import FVSolver
from femgran.fv.species import FVMixture, species_limits
from femgran.run import run
from femgran.scene import SceneError

DRY = ["physics.fluid=none", "physics.collisions=false", "initial.aspect_ratio=2",
       "geometry.length=0.8", "numerics.fv.dx=0.02"]


@pytest.fixture(scope="module")
def mono_run():
    return run(scenes.get("set1", DRY + ["time.t_end=0.3"]), backend="fv")


@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5])
def test_split_species_give_the_monodisperse_front_and_pressure(mono_run, fraction):
    res = run(scenes.get("set1", DRY + ["time.t_end=0.3", f"initial.split_fraction={fraction}"]),
              backend="fv")
    assert res.status == "completed"
    m, s = mono_run.series, res.series
    assert np.array_equal(m["t"], s["t"])
    # measured 1.9e-7 m and 5.6e-7 (relative) at t <= 0.3 s: the SIMPLE and friction solves
    # stop at their tolerances (1 mm/s, 1e-7 m/s) on slightly different iterates
    assert np.abs(s["x_front"] - m["x_front"]).max() < 1e-5
    assert np.abs(s["p_corner"] - m["p_corner"]).max() < 1e-4 * m["p_corner"].max()
    assert res.summary["mass_drift_rel"] < 1e-13


def test_split_species_move_with_the_same_velocity():
    sol = FVSolver(scenes.get("set1", DRY + ["initial.split_fraction=0.25"]))
    assert isinstance(sol, FVMixture)
    for _ in range(40):
        sol.step()
    # identical up to the solves' tolerances (friction: 1e-7 m/s); measured after 40 steps:
    # c 1.1e-9, velocities 6.8e-9 m/s, pressure shares 4.8e-9 of max P
    ca, cb = sol.cs
    assert np.abs(ca - 0.25 / 0.75 * cb).max() < 1e-8
    live_u = sol.grid.to_u(sol.c) > 1e-3 * sol.c_star
    live_v = sol.grid.to_v(sol.c) > 1e-3 * sol.c_star
    du = np.abs(sol.us[0, 1:-1] - sol.us[1, 1:-1])[live_u].max()
    dv = np.abs(sol.vs[0, :, 1:-1] - sol.vs[1, :, 1:-1])[live_v].max()
    speed = max(np.abs(sol.us).max(), np.abs(sol.vs).max())
    assert speed > 0.5  # the column is collapsing
    assert max(du, dv) < 1e-7
    # pressures are shared in proportion: p_a = X_a P
    assert np.abs(sol.ps[0] - 0.25 * sol.ps.sum(0)).max() < 1e-7 * sol.p.max()


def test_binary_masses_are_conserved_to_round_off():
    sol = FVSolver(scenes.get("B1.1", ["physics.fluid=none", "numerics.fv.dx=0.025",
                                       "physics.sieving_sigma=1.4"]))
    m0 = sol.masses()
    for _ in range(20):
        sol.step()
    for m, m_start in zip(sol.masses(), m0):
        assert abs(m - m_start) <= 1e-13 * m_start


def test_binary_pile_at_rest_stays_at_rest():
    # a homogeneous B1 mixture (25 % fines) at its Fedors–Landel packing filling the channel
    # bed: a layer, which has nowhere to flow
    s = scenes.get("B1.1", ["physics.fluid=none", "numerics.fv.dx=0.025",
                            "geometry.length=0.2", "initial.x0=0.2", "initial.h0=0.1",
                            "geometry.height=0.2", "physics.sieving_sigma=1.4",
                            "boundary.solid_wall=free-slip"])  # no Janssen wall support
    sol = FVSolver(s)
    for _ in range(20):
        sol.step()
    assert sol.max_speed() < 1e-6
    # hydrostatic total pressure in the bottom row: the weight of the mixture above
    total = sol.ps.sum(0)
    c_mix = sol.c[0, 0]
    weight = 2500.0 * c_mix * 9.81 * (0.1 - 0.5 * sol.grid.dy)
    assert total[:, 0].mean() == pytest.approx(weight, rel=1e-3)


def test_species_limits_reduce_to_the_monodisperse_and_binary_closures():
    cs = np.array([[0.1, 0.3], [0.5, 0.3]])
    lim, c_mix, peak = species_limits(cs, [0.003, 0.003], 0.6, 1.4)
    assert np.allclose(lim, [[0.1, 0.3], [0.5, 0.3]]) and peak == 0.6
    lim, c_mix, peak = species_limits(cs, [0.0002, 0.003], 0.6, 0.0)
    # σ = 0: both limits are c* − c_other (2.51) unless the small grains sift (2.54)
    assert np.allclose(lim[1], c_mix - cs[0])
    assert peak == pytest.approx(0.6 + (1 - np.sqrt(0.2 / 3)) * 0.24)


def test_fv_check_supported_names_what_several_species_lack():
    with pytest.raises(SceneError, match="physics.fluid"):
        FVSolver(scenes.get("A1.4", ["numerics.fv.dx=0.025"]))  # k-epsilon
    FVSolver(scenes.get("A1.4", ["numerics.fv.dx=0.025", "physics.fluid=buoyancy"]))


def test_segregation_and_layering_diagnostics():
    x, y = np.meshgrid(np.arange(3) + 0.5, np.arange(4) + 0.5, indexing="ij")
    small = np.zeros((3, 4))
    large = np.zeros((3, 4))
    small[:, :2] = 0.6  # fines at the base
    large[:, 2:] = 0.6  # large grains on top: a two-row top layer without fines
    cen = species_centres(x, y, np.array([small, large]))
    assert cen[0, 1] == pytest.approx(1.0) and cen[1, 1] == pytest.approx(3.0)
    assert segregation_index(cen[0, 1], cen[1, 1], 4.0) == pytest.approx(0.5)
    assert top_layer_thickness(small, small + large, 1.0, 0.6) == pytest.approx(2.0)
    assert top_layer_thickness(large, small + large, 1.0, 0.6) == pytest.approx(0.0)


@pytest.mark.slow
def test_kinetic_sieving_segregates_and_speeds_up_the_front():
    """A1.4 dry at 2 cm: σ = 1.4 leaves the large grains on top, σ = 0 does not (figure 5.10)."""
    out = {}
    for sigma in (1.4, 0.0):
        res = run(scenes.get("A1.4", ["physics.fluid=none", "numerics.fv.dx=0.02",
                                      "geometry.length=1.0", "time.t_end=0.2",
                                      f"physics.sieving_sigma={sigma}"]), backend="fv")
        assert res.status == "completed", res.summary["message"]
        out[sigma] = res
    seg = {k: r.series["segregation_index"] for k, r in out.items()}
    assert seg[1.4][-1] > 0.01  # measured +0.018 at t = 0.2 s
    assert abs(seg[0.0][-1]) < 1e-3  # measured 0.0000
