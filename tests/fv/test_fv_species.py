"""N solid species in the FV backend (thesis §2.3–2.4, §5.2; issue 6).

Split invariance (figure 5.9): a monodisperse column run as two identical species gives the
monodisperse front and total solid pressure, both species moving with the same velocity; mass
of every species to round-off; a binary pile stays at rest; kinetic sieving (figure 5.10)
segregates a binary column only with σ > 0.
"""

import numpy as np
import pytest
from _traces import trace_in_packed_fines

from femgran import scenes
from femgran.diagnostics import segregation_index, species_centres, top_layer_thickness
from femgran.fv.solver import FVSolver
from femgran.fv.species import STILL, FVMixture, _species_weights, held_out, species_limits
from femgran.run import run
from femgran.scene import SceneError

DRY = ["physics.fluid=none", "physics.collisions=false", "initial.aspect_ratio=2",
       "geometry.length=0.8", "numerics.fv.dx=0.02"]


@pytest.fixture(scope="module")
def mono_run():
    return run(scenes.get("set1", DRY + ["time.t_end=0.3"]), backend="fv")


#: (override, t_end, species suffixes): two identical species in three proportions, and
#: general N: three identical species (shares 0.2, 0.3, 0.5), checked to 0.15 s
SPLITS = [(f"initial.split_fraction={f}", 0.3, ["-a", "-b"]) for f in (0.0, 0.25, 0.5)] + [
    ("initial.split_fractions=[0.2, 0.3, 0.5]", 0.15, ["-a", "-b", "-c"])]


@pytest.mark.parametrize("split, t_end, suffixes", SPLITS, ids=["0.0", "0.25", "0.5", "three"])
def test_split_species_give_the_monodisperse_front_and_pressure(mono_run, split, t_end, suffixes):
    res = run(scenes.get("set1", DRY + [f"time.t_end={t_end}", split]), backend="fv")
    assert res.status == "completed"
    assert [sp["name"][-2:] for sp in res.summary["species"]] == suffixes
    m, s = mono_run.series, res.series
    n = s["t"].size
    assert np.array_equal(m["t"][:n], s["t"]) and s["t"][-1] == pytest.approx(t_end)
    # measured 1.9e-7 m and 5.6e-7 (relative) at t <= 0.3 s: the SIMPLE and friction solves
    # stop at their tolerances (1 mm/s, 1e-7 m/s) on slightly different iterates; three
    # species to 0.3 s: 3.2e-7 m and 6.2e-6
    assert np.abs(s["x_front"] - m["x_front"][:n]).max() < 1e-5
    assert np.abs(s["p_corner"] - m["p_corner"][:n]).max() < 1e-4 * m["p_corner"].max()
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
    with pytest.raises(SceneError, match="physics.collisions"):
        FVSolver(scenes.get("A1.4", ["numerics.fv.dx=0.025", "physics.collisions=true"]))
    with pytest.raises(SceneError, match="numerics.fv.friction"):
        FVSolver(scenes.get("A1.4", ["numerics.fv.dx=0.025",
                                     "numerics.fv.friction=regularised"]))
    for fluid in ("buoyancy", "laminar", "k-epsilon"):  # A1.4 as the thesis ran it: k–ε
        sol = FVSolver(scenes.get("A1.4", ["numerics.fv.dx=0.025", f"physics.fluid={fluid}"]))
        assert (sol.fluid is None) == (fluid == "buoyancy")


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


def _windowed_front_speed(t, x, window=0.05):
    """max (x_F(t + w) − x_F(t))/w over the samples: u_F at the resolution of a 0.05 s window."""
    k = max(1, int(round(window / (t[1] - t[0]))))
    return float(np.max((x[k:] - x[:-k]) / (t[k:] - t[:-k])))


@pytest.mark.slow
def test_kinetic_sieving_segregates_and_speeds_up_the_front():
    """A1.4 (27 % fines, a = 2 as figure 5.10) in air with k–ε, as the thesis ran it, 2 cm,
    to rest (0.7 s): σ = 1.4 leaves the large grains on top and a faster, longer front;
    σ = 0 neither (figure 5.10).

    Measured (2 cm, L = 1 m): segregation index at rest +0.0177 against −0.0089; u_F over
    0.05 s windows 1.0445 against 1.0065 m/s (+3.8 %); x_F at rest 0.4528 against 0.4481 m.
    u_F as differences over single 0.01 s samples is not a usable measure at 2 cm: its maximum
    is the first slump of the column's corner through one cell (t = 0.02 s, 1.43 and 1.40 m/s).
    """
    out = {}
    for sigma in (1.4, 0.0):
        res = run(scenes.get("A1.4", ["numerics.fv.dx=0.02", "geometry.length=1.0",
                                      "initial.aspect_ratio=2", "time.t_end=0.7",
                                      "time.output_interval=0.01",
                                      f"physics.sieving_sigma={sigma}"]), backend="fv")
        assert res.status == "completed", res.summary["message"]
        assert res.summary["fluid"] == "k-epsilon"
        out[sigma] = res
    seg = {k: r.series["segregation_index"][-1] for k, r in out.items()}
    speed = {k: _windowed_front_speed(r.series["t"], r.series["x_front"])
             for k, r in out.items()}
    front = {k: r.series["x_front"][-1] for k, r in out.items()}
    assert seg[1.4] > 0.01 and seg[0.0] < 0.0
    assert speed[1.4] > 1.02 * speed[0.0]
    assert front[1.4] > front[0.0] + 0.002


def test_interaction_friction_brakes_relative_shear_only():
    """The Coulomb part of 2.38 as bounded impulses on relative link velocities
    (femgran.fv.interspecies): equal and opposite on the two species, so the momentum of every
    dof pair is kept; with an ample bound the relative shear C (u2 − u1) is removed, with a
    finite one the impulse is the bound; a relative motion without shear is not touched."""
    from femgran.fv.grid import Grid
    from femgran.fv.interspecies import joint_friction

    gr = Grid.for_channel(0.06, 0.06, 0.02)
    links = gr.links_u()  # 2 chains of 3 u dofs: bed, 2 inner links, lid
    nd = links.C.shape[1]
    m1, m2 = 1.0, 3.0
    minv = np.zeros((nd, 2, 2))
    minv[:, 0, 0], minv[:, 1, 1] = 1 / m1, 1 / m2
    u1 = np.tile([0.0, 1.0, 2.0], 2)  # species 1 sheared
    u2 = np.zeros(nd)  # species 2 at rest
    zero = [np.zeros(links.C.shape[0])] * 2
    inner = links.b >= 0
    for bound, removed in ((1e6, True), (0.1, False)):
        pairs = [(0, 1, np.where(inner, bound, 0.0))]
        (d0, d1), res = joint_friction(links, minv, [0, 1], [u1, u2], zero, pairs)
        assert res.converged
        np.testing.assert_allclose(m1 * d0 + m2 * d1, 0.0, atol=1e-12)  # action = reaction
        rel = links.C @ ((u2 + d1) - (u1 + d0))
        if removed:
            np.testing.assert_allclose(rel[inner], 0.0, atol=1e-9)
        else:
            np.testing.assert_allclose(np.abs(res.x[1][0][inner]), 0.1, rtol=1e-12)
            assert np.all(np.abs(rel[inner]) > 0)
    # uniform relative motion (percolation without relative shear): nothing to brake
    pairs = [(0, 1, np.where(inner, 1e6, 0.0))]
    (d0, d1), _ = joint_friction(links, minv, [0, 1], [np.ones(nd), u2], zero, pairs)
    np.testing.assert_allclose(d0, 0.0, atol=1e-12)
    np.testing.assert_allclose(d1, 0.0, atol=1e-12)


@pytest.mark.parametrize("sigma", [1.4, 0.0])
def test_kinetic_sieving_lets_the_fines_fall_through_held_large_grains(sigma):
    """The mechanism of figure 5.10 (thesis §2.4.2): a dry binary layer (A1 sizes, X1 = 0.286)
    dilated to Σ c = 0.95 c* lies between η c* and c* for σ = 1.4 (η = 0.865, eq. 2.53): the
    large grains keep their contacts and are held (their limit η c* − c1, 2.52, is below c2),
    the fines (c1 below their limit c* − c2) fall. With σ = 0 (η = 1) neither is packed and both
    fall freely. The falling fines feel the large grains' pressure gradient through the normal
    part of 2.38, −c0 ∇p1 − c1 ∇P: with p1 = 0 and the large grains at rest,
    (c0 + c2) ∂p2/∂y = −c2 γ g, so the fines fall at a1 = −g c0/(c0 + c2), c0 = 1 − Σ c."""
    s = scenes.get("A1.4", ["physics.fluid=none", "initial.kind=mixture",
                            "initial.small_fraction=0.2857", "initial.concentration=0.95",
                            "geometry.length=0.2", "initial.x0=0.2", "initial.h0=0.16",
                            "geometry.height=0.2", "numerics.fv.dx=0.02",
                            f"physics.sieving_sigma={sigma}", "boundary.solid_wall=free-slip"])
    sol = FVSolver(s)
    c1, c2 = sol.cs[:, 0, 0]
    lim, c_mix, _ = species_limits(sol.cs[:, :1, :1], sol._diameters, 0.6, sigma)
    assert c1 + c2 == pytest.approx(0.95 * c_mix[0, 0])
    assert c1 < lim[0, 0, 0]  # the fines are not packed
    assert (c2 > lim[1, 0, 0]) == (sigma > 0)  # the large grains are, with sieving only
    for _ in range(4):  # 0.01 s
        sol.step()
    # 6–10 cm above the bed: the layer's interior, above the compaction front that rises from
    # the bed (at Σc/(c* − Σc) = 19 times the fall speed for σ = 0) and below the top cells
    core = (slice(1, -1), slice(3, 5))
    v_small = 0.5 * (sol.vs[0, :, 1:] + sol.vs[0, :, :-1])[core]
    v_large = 0.5 * (sol.vs[1, :, 1:] + sol.vs[1, :, :-1])[core]
    c0 = 1.0 - c1 - c2
    if sigma > 0:
        assert np.abs(v_large).max() < 1e-6
        np.testing.assert_allclose(v_small, -9.81 * c0 / (c0 + c2) * sol.t, rtol=1e-6)
    else:
        np.testing.assert_allclose(v_small, -9.81 * sol.t, rtol=1e-6)
        np.testing.assert_allclose(v_large, -9.81 * sol.t, rtol=1e-6)


def test_a_dry_trace_of_large_grains_in_packed_fines_carries_no_momentum():
    """The dry twin of A1.6's trace (``tests/fv/test_fv_species_fluid.py``), the cause of dry
    A1.4's divergence (a = 6, 1 cm: outflow Courant number 4.47 of the fines at Δt/64,
    t = 0.645 s, a trace of fines (1.6e-9) in a large-grain cell at the surface): 3 mm grains packed
    on top of packed 0.2 mm fines, dry, with a trace c2 = 1e-11 of large grains crept into the
    fines below them, where kinetic sieving gives the large species a packing pressure.

    Before the trace rule entered the dry step (:func:`femgran.fv.species.held_out`: where the
    mixture is dense and the species a trace, its faces take neither a velocity nor a pressure
    correction) the barrier's gradient drove the trace's floor mass out of its cell: measured,
    outflow Courant number 26.6 > 1 even at Δt/64 in the second step, cell (4, 3). Measured
    with the rule over 4 steps (Δt = 2.5 ms, 2 cm cells): the barrier 2.1 kPa, the trace held
    (1.08e-11: it only receives, through the face it shares with the packed large grains), the
    large grains' fastest face 1.12 m/s (Courant number 0.14: the dilute large grains, 1.4e-4,
    at the fines' edge, not a trace), the mixture's 0.16 m/s, every species' mass to round-off.
    Since the pressure rule of :func:`femgran.fv.species.pressureless` (in the dilute cell
    beside the fines the large grains' row, which they arrive in, is kept; other traces' rows
    there are held at p = 0): barrier 2.03 kPa, trace 1.08e-11, the large grains' fastest face
    0.078 m/s, the mixture's 0.15 m/s.

    How much the trace received was not a result of the scheme while the first step's outer
    iteration did not converge (a limit cycle at the column's edge, velocity changes of 1–7 cm/s
    to the 50th iteration and to the 300th), so its iterate depended on round-off: measured on
    an AMD EPYC (2026-12-13) the trace held 8.5e-6 after the 4 steps (the Intel Xeon of the
    earlier runs: 1.08e-11), 1.7e-11 with 300 iterations. The cycle was the large grains' own
    packing rows in the fines' top row, fed through a packed receiving cell's weight by the
    floor-mass velocities (5e5–1e6 m/s) of the large grains on faces between fines cells that
    hold none of them; since such faces are held too (:func:`femgran.fv.species.held_out`) the
    four steps converge in 20, 6, 7 and 4 iterations: barrier 1.25 kPa, the trace 1.11e-11
    (it only receives), fastest mixture face 0.092 m/s. (In the cycle, with the packing rows
    summed in column order, the iterate once gave the trace's friction rows terms of 2.2e10 m/s
    that cancel to 2 ulps: :data:`femgran.fv.lcp.ROUNDOFF`.) The test asks what the rules guarantee
    on any machine: every step converges, the trace is not driven out and nothing runs away.
    """
    sol = trace_in_packed_fines(["physics.fluid=none"])  # 4 steps, 0.01 s
    assert isinstance(sol, FVMixture) and sol.fluid is None
    assert all(info.converged for info in sol.step_infos)
    assert sol.ps[1][2, 4] > 1e3  # the barrier at the trace
    assert sol.cs[1][2, 4] >= 1e-11  # held, not driven out
    assert max(np.abs(sol.us[1]).max(), np.abs(sol.vs[1]).max()) < 2.0
    assert sol.max_speed() < 0.5
    for m, m0 in zip(sol.masses(), sol.masses0):
        assert abs(m / m0 - 1) < 1e-12


def test_held_out_faces_are_traces_and_absent_species_of_a_dense_mixture():
    c_star = 0.6
    # faces: (species 0, species 1) fractions; a dense mixture is Σ c > 0.1 c*
    faces = np.array([[0.5, 1e-9],     # dense, species 1 a trace: held
                      [0.5, 0.0],      # dense, species 1 absent: held
                      [0.01, 0.0],     # dilute (Σ c = 0.017 c*), species 1 absent: kept free
                      [0.3, 0.2],      # dense, both carried: free
                      [0.0, 0.0]]).T   # empty: free (the transport resets it)
    got = held_out(faces, faces.sum(0), c_star)
    assert got[1].tolist() == [True, True, False, False, False]
    assert got[0].tolist() == [False, False, False, False, False]


def test_a_barrier_weighs_a_still_face_as_inflow_whatever_its_sign():
    c_star = 0.6
    # one face: large grains below (c = 5e-3) and a packed cell of fines above that holds none
    # (packed for the large species, arrival share 0: the barrier of kinetic sieving)
    c_lo, c_hi = np.full(4, 5e-3), np.zeros(4)
    packed_lo, packed_hi = np.zeros(4), np.ones(4)
    x_lo, x_hi = np.full(4, 0.01), np.zeros(4)
    vel = np.array([-1e-16, 1e-16, -0.5 * STILL, -1e-3])  # at rest (either sign), moving down
    w_lo, w_hi = _species_weights(c_lo, c_hi, packed_lo, packed_hi, x_lo, x_hi, vel, c_star)
    inflow = 5e-3 / c_star  # the weight an upward face has in the barrier's row
    assert w_hi[:3].tolist() == [inflow] * 3
    assert w_hi[3] == 0.0  # a face that moves away keeps the donor's weight (none)
    # split species are never barriers: a packed cell holding its share keeps the sign's weights
    x = 0.25
    c_lo, c_hi = np.full(2, x * 0.5), np.full(2, x * 0.595)  # the high cell packed (>= 0.99 c*)
    packed_lo, packed_hi = np.zeros(2), np.ones(2)
    vel = np.array([-1e-16, 1e-16])
    w_lo, w_hi = _species_weights(c_lo, c_hi, packed_lo, packed_hi, np.full(2, x),
                                  np.full(2, x), vel, c_star)
    # backward: its content (as inflow it would be its share x); forward: its share
    assert w_hi.tolist() == [x * 0.595 / c_star, x]
