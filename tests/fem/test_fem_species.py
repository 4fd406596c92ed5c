"""N solid species in the FEM backend (thesis §2.3–2.4, §5.2.1; issue 6, FEM half).

Split invariance (figure 5.9): a monodisperse column run as two identical species gives the
monodisperse FEM front and total solid pressure, both species moving alike (and no interaction
impulse between them); the binary step is the FV's (:mod:`femgran.fv.species`) to round-off
without friction, and with friction — own shear plus the Coulomb part of 2.38 between the
species (:mod:`femgran.fem.interspecies`) — to the round-off amplification of the frictional
mixture step; 2 MPI ranks give the serial answer.
"""

import sys
import textwrap

import numpy as np
import pytest
from _ranks import MPIEXEC, run_on_ranks

from femgran import scenes
from femgran.fem.solver import FEMSolver
from femgran.fem.species import FEMMixture, held_deficit, species_limits
from femgran.fv.solver import FVSolver
from femgran.run import run

DRY = ["physics.fluid=none", "physics.collisions=false", "initial.aspect_ratio=2",
       "geometry.length=0.8", "numerics.fem.h=0.02", "output.paraview=false",
       "output.png=false"]
BINARY = ["physics.fluid=none", "physics.collisions=false", "numerics.fem.h=0.02",
          "numerics.fv.dx=0.02", "numerics.fem.dt=0.001", "numerics.fv.dt=0.001",
          "output.paraview=false", "output.png=false"]


@pytest.fixture(scope="module")
def mono_run():
    return run(scenes.get("set1", DRY + ["time.t_end=0.3"]), backend="fem")


#: (override, t_end, species suffixes): two identical species in three proportions, and
#: general N: three identical species (shares 0.2, 0.3, 0.5), checked to 0.15 s
SPLITS = [(f"initial.split_fraction={f}", 0.3, ["-a", "-b"]) for f in (0.0, 0.25, 0.5)] + [
    ("initial.split_fractions=[0.2, 0.3, 0.5]", 0.15, ["-a", "-b", "-c"])]


@pytest.mark.parametrize("split, t_end, suffixes", SPLITS, ids=["0.0", "0.25", "0.5", "three"])
def test_split_species_give_the_monodisperse_front_and_pressure(mono_run, split, t_end, suffixes):
    res = run(scenes.get("set1", DRY + [f"time.t_end={t_end}", split]), backend="fem")
    assert res.status == "completed"
    assert [sp["name"][-2:] for sp in res.summary["species"]] == suffixes
    m, s = mono_run.series, res.series
    n = s["t"].size
    assert np.array_equal(m["t"][:n], s["t"]) and s["t"][-1] == pytest.approx(t_end)
    # measured at t <= 0.3 s (F = 0, 0.25, 0.5): front 6.5e-8, 1.7e-7, 8.3e-8 m; corner
    # pressure 6.1e-7, 7.1e-7, 6.4e-7 of its largest value: the step (xi) iterations stop at
    # 1 mm/s and the friction VIs at 1e-7 m/s on slightly different iterates; three species
    # to 0.3 s: front 3.1e-7 m, corner pressure 8.1e-7
    assert np.abs(s["x_front"] - m["x_front"][:n]).max() < 1e-5
    assert np.abs(s["p_corner"] - m["p_corner"][:n]).max() < 1e-5 * m["p_corner"].max()
    assert res.summary["mass_drift_rel"] < 1e-13


def test_split_species_move_with_the_same_velocity():
    mono = FEMSolver(scenes.get("set1", DRY))
    sol = FEMSolver(scenes.get("set1", DRY + ["initial.split_fraction=0.25"]))
    assert isinstance(sol, FEMMixture) and not isinstance(mono, FEMMixture)
    for _ in range(40):
        mono.step()
        sol.step()
    nq = sol._nq
    ca, cb = (c.x.array[:nq] for c in sol.cs)
    # measured after 40 steps: c 1.3e-10, velocities 7.8e-9 m/s, pressure split 7.3e-8 and
    # total pressure 1.3e-8 of max p; interaction impulses 3.4e-9 of the own-shear impulses
    assert np.abs(ca - 0.25 / 0.75 * cb).max() < 1e-8
    assert sol.max_speed() > 0.1  # the column is collapsing
    ua, ub = (u.x.array[: sol._nv] / sol.length[: sol._nv] for u in sol.us)  # m/s
    assert np.abs(ua - ub).max() < 1e-7  # the friction VI's tolerance
    np.testing.assert_allclose(sol.c.x.array[:nq], mono.c.x.array[:nq], rtol=0, atol=1e-8)
    p = sol.p_species.x.array[: 2 * nq].reshape(nq, 2)
    assert np.abs(p[:, 0] - 0.25 * p.sum(1)).max() < 1e-6 * p.max()
    assert np.abs(p.sum(1) - mono.p.x.array[:nq]).max() < 1e-6 * p.max()
    # the Coulomb part of 2.38 acts (the pair is in contact) but has no relative shear to brake
    assert sol.joint is not None and sol._mus[0] is not None
    assert np.abs(sol._mus[0]).max() < 1e-6 * max(np.abs(lam).max() for lam in sol._lams)


def test_frictionless_binary_is_the_fv_scheme_to_round_off():
    """B1.1 (0.7 + 3 mm, σ = 1.4), dry and frictionless, 2 cm cells, 0.2 s: the FEM mixture
    step is the FV's (measured: fronts 3e-12 m, centres of mass 5e-13 m, segregation index
    1e-13, corner pressure 1.2e-8 Pa of 3.2 kPa)."""
    s = scenes.get("B1.1", BINARY + ["time.t_end=0.2", "physics.friction=false"])
    fem, fv = run(s, backend="fem"), run(s, backend="fv")
    assert fem.status == fv.status == "completed"
    a, b = fem.series, fv.series
    assert np.array_equal(a["t"], b["t"])
    names = [sp.name for sp in s.species]
    for key in ["x_front", "segregation_index"] + [f"{k}_{n}" for n in names
                                                    for k in ("x_cm", "y_cm", "x_front")]:
        assert np.abs(a[key] - b[key]).max() < 1e-9, key
    for n in names:
        np.testing.assert_allclose(a[f"mass_{n}"], b[f"mass_{n}"], rtol=1e-12)
    assert np.abs(a["p_corner"] - b["p_corner"]).max() < 1e-9 * b["p_corner"].max()
    assert a["x_front"][-1] > 1.5 * a["x_front"][0]  # it did flow


def test_frictional_binary_is_the_fv_scheme():
    """B1.1 (0.7 + 3 mm, σ = 1.4), dry with Coulomb friction (own shear of both species and
    the Coulomb part of 2.38 between them), 2 cm cells, 0.2 s: the FEM mixture step is the FV's.

    Measured (``python -m pytest tests/fem/test_fem_species.py -k frictional_binary``; the
    differences of the series over t <= 0.2 s): fronts 9.3e-8 m (the small grains' 2.9e-7 m),
    centres of mass 9.3e-8 m, segregation index 3.3e-7, corner pressure 6e-2 Pa of 3.2 kPa.
    Without the interaction term the FEM missed the FV by 6.9e-4 m (small grains' front),
    9.1e-4 (segregation index) and 72 Pa. Not round-off as without friction: the frictional
    mixture step amplifies round-off (a relative 1e-14 change of the FEM velocities at step 3
    moves the species' pressures by 5e-8 of their largest value by step 11, with or without
    the interaction term), and the FEM's friction VI's diagonal shift is 1e-9 against the FV's
    1e-10; with the interaction switched off in both backends the two drift apart at the same
    rate (c to 1.5e-8 after 30 steps). Tolerances: 10x the measured differences."""
    s = scenes.get("B1.1", BINARY + ["time.t_end=0.2"])
    assert s.physics.friction
    fem, fv = run(s, backend="fem"), run(s, backend="fv")
    assert fem.status == fv.status == "completed"
    a, b = fem.series, fv.series
    assert np.array_equal(a["t"], b["t"])
    names = [sp.name for sp in s.species]
    for key in ["x_front"] + [f"{k}_{n}" for n in names for k in ("x_cm", "y_cm", "x_front")]:
        assert np.abs(a[key] - b[key]).max() < 3e-6, key
    assert np.abs(a["segregation_index"] - b["segregation_index"]).max() < 3e-6
    for n in names:
        np.testing.assert_allclose(a[f"mass_{n}"], b[f"mass_{n}"], rtol=1e-12)
    assert np.abs(a["p_corner"] - b["p_corner"]).max() < 2e-4 * b["p_corner"].max()
    assert a["x_front"][-1] > 1.5 * a["x_front"][0]  # it did flow


def test_interaction_impulses_are_equal_and_opposite_and_brake_relative_shear_only():
    """The FEM's Coulomb part of 2.38 (femgran.fem.interspecies) on B1.1's mesh, without own
    shear: species 0 sheared (u = y), species 1 at rest. The pair impulse acts equal and
    opposite (M0 ΔU0 + M1 ΔU1 = 0 on every dof); an ample bound removes the relative shear on
    every inner link, a small one slides every link at its bound; a uniform relative motion
    (no relative shear) is not touched. As the FV's test in tests/fv/test_fv_species.py."""
    from dolfinx import fem as dfem

    sol = FEMSolver(scenes.get("B1.1", BINARY))
    jf, nv = sol.joint, sol._nv
    assert jf is not None and len(jf.pairs) == 1
    lf = jf.links[0]
    masses = (1.0, 3.0)
    minv = [sol.inner[:nv] / m for m in masses]
    jf.set_masses(minv)
    inner = (lf.tan > 0) & lf.active

    def flux(field):
        f = dfem.Function(sol.V)
        f.interpolate(field)
        return f.x.array[:nv] * sol.inner[:nv]

    def link_velocity(u):
        v, out = lf.C.createVecRight(), lf.C.createVecLeft()
        v.setArray(u)
        lf.C.mult(v, out)
        return out.getArray(readonly=True).copy()

    def check(res, what):
        assert res.converged, (what, res)

    shear = flux(lambda x: np.vstack([x[1], np.zeros_like(x[0])]))
    rest = np.zeros(nv)
    no_own = [np.zeros(lf.length.size)] * 2
    dt = sol.dt
    before = link_velocity(rest - shear)
    sheared = inner & (np.abs(before) > 1e-3)  # the x links (τ_xy), relative speed 0.02 m/s
    assert sheared.sum() > 0.4 * inner.sum()
    for load, removed in ((1e12, True), (1e-2, False)):
        (d0, d1), _, mus, _, _ = jf.solve([shear, rest], no_own, [np.full(lf.length.size, load)],
                                          dt, [None, None], [None], check)
        np.testing.assert_allclose(masses[0] * d0 + masses[1] * d1, 0.0, atol=1e-14)
        rel = link_velocity((rest + d1) - (shear + d0))
        if removed:
            # the VI's tolerance, 1e-7 m/s, of 0.02 m/s (measured 4.5e-9 m/s: the shift 1e-9)
            assert np.abs(rel[inner]).max() < 1e-7
        else:
            bound = dt * lf.tan * load * lf.length
            np.testing.assert_allclose(np.abs(mus[0][sheared]), bound[sheared], rtol=1e-12)
            # braked, never reversed: the chains' end links slow down (interior dofs get equal
            # and opposite bounded impulses from their two links)
            assert np.all(rel[sheared] * before[sheared] > 0)
            assert np.all(np.abs(rel[sheared]) <= np.abs(before[sheared]) * (1 + 1e-12))
            assert np.abs(rel[sheared]).min() < 0.99 * np.abs(before[sheared]).min()
    uniform = flux(lambda x: np.vstack([np.ones_like(x[0]), np.zeros_like(x[0])]))
    (d0, d1), _, mus, _, _ = jf.solve([uniform, rest], no_own, [np.full(lf.length.size, 1e12)],
                                      dt, [None, None], [None], check)
    assert np.abs(d0).max() < 1e-14 and np.abs(d1).max() < 1e-14


def test_species_limits_of_identical_species_and_the_held_deficit():
    cs = np.array([[0.1, 0.3, 0.0], [0.2, 0.35, 0.0]])
    lim, peak = species_limits(cs, [0.003, 0.003], 0.6, 1.4)
    np.testing.assert_allclose(lim, [[0.4, 0.25, 0.6], [0.5, 0.3, 0.6]])
    assert peak == 0.6
    # the overfilled cell (0.65 > 0.6) pushes back the overfill, the others keep their room
    np.testing.assert_allclose(held_deficit(lim, cs), [[0.3, -0.05, 0.6], [0.3, -0.05, 0.6]])
    # a species beyond its limit while the other still has room is held (deficit 0)
    np.testing.assert_allclose(held_deficit(np.array([[0.1], [0.5]]), np.array([[0.2], [0.1]])),
                               [[0.0], [0.4]])


def test_deposit_layering_of_a_sieving_binary_is_the_fv_one():
    """A1.4 (layered 0.2 + 3 mm, σ = 1.4) in air at rest (``physics.fluid = buoyancy``) with
    Coulomb friction, a = 2, x0 = 0.1 m, 2 cm cells, Δt = 1 ms, to 0.6 s (the front at 0.40 m
    from 0.5 s on; creeping by then): front, segregation index and the deposit's layering —
    ``top_layer_thickness``, the large-rich top layer where c1 < 0.1 (figure 5.10) — of the FEM
    against the FV.

    Measured (``python -m pytest tests/fem/test_fem_species.py -k deposit_layering``, about
    60 s for both backends on a loaded machine): to 0.3 s the front differs by 1.4e-6 m, the
    segregation index by 3.3e-6 and the top layer not at all (1e-13 m); from 0.35 s the
    frictional mixture step's round-off amplification (see the tests above) grows: at 0.6 s
    the fronts differ by 0.011 m (half a cell: FEM 0.403, FV 0.414 m), the top layer by one cell
    in one of the 15 deposit columns (0.0063 against 0.0053 m, a difference of 1.3e-3 m) and
    the segregation index by 1.7e-4 (final −0.0035). The corner pressure differs by 0.62 kPa
    (not asserted: the held species' split of the packed bed's pressure). Tolerances ~2-10x.
    Since the dry trace rule (:func:`femgran.fv.species.held_out`): to 0.3 s front 1.1e-6 m,
    segregation index 2.8e-6, top layer 1.2e-13 m; to 0.6 s front 9.5e-4 m, top layer
    2.35e-3 m, segregation index 7.7e-5, corner pressure 0.67 kPa.
    """
    s = scenes.get("A1.4", BINARY[1:] + [
        "physics.fluid=buoyancy", "initial.aspect_ratio=2", "initial.x0=0.1",
        "geometry.length=0.6", "time.output_interval=0.01", "time.t_end=0.6",
        "time.stop_at_rest=false"])
    assert s.physics.friction and s.physics.sieving_sigma == 1.4
    fem, fv = run(s, backend="fem"), run(s, backend="fv")
    assert fem.status == fv.status == "completed"
    a, b = fem.series, fv.series
    assert np.array_equal(a["t"], b["t"])
    early = a["t"] <= 0.3 + 1e-9

    def diff(key, mask=slice(None)):
        return float(np.abs(np.asarray(a[key])[mask] - np.asarray(b[key])[mask]).max())

    assert diff("x_front", early) < 1.5e-5
    assert diff("segregation_index", early) < 3e-5
    assert diff("top_layer_thickness", early) < 1e-9
    assert b["top_layer_thickness"][early].max() > 0.01  # a large-rich top layer forms
    assert diff("x_front") < 0.02  # one cell
    assert diff("top_layer_thickness") < 0.003  # two cells in one of 15 columns
    assert diff("segregation_index") < 5e-4
    assert abs(b["segregation_index"][-1]) > 2e-3
    for n in (sp.name for sp in s.species):  # the cell areas' sums differ by 1.4e-12 on 0.6 m
        np.testing.assert_allclose(a[f"mass_{n}"], b[f"mass_{n}"], rtol=1e-11)
    assert fem.summary["mass_drift_rel"] < 1e-12 and fv.summary["mass_drift_rel"] < 1e-12


def fv_state_on_fem(fv, fe):
    """Put the FV solver's species fractions, velocities and pressures on the FEM solver (the
    same structured grid of quadrilaterals); the friction impulses start from zero."""
    gr = fv.grid
    nq, nv, n = fe._nq, fe._nv, fe.n_species
    xc = fe._xc
    i, j = (np.floor(xc[:, k] / d).astype(int) for k, d in ((0, gr.dx), (1, gr.dy)))
    for a in range(n):
        fe.cs[a].x.array[:nq] = fv.cs[a][i, j]
        fe.cs[a].x.scatter_forward()
    fe.p_species.x.array[: nq * n] = np.stack([fv.ps[a][i, j] for a in range(n)], 1).ravel()
    fe.p_species.x.scatter_forward()
    frm, to = (np.minimum(s[:nv], nq - 1) for s in fe._sides_cells)
    d, mid = xc[to] - xc[frm], 0.5 * (xc[to] + xc[frm])
    across = np.abs(d[:, 0]) > np.abs(d[:, 1])  # vertical facets: the FV's u faces
    inner = fe.inner[:nv] > 0
    for a in range(n):
        U = np.zeros(fe.us[a].x.array.size)
        ui, uj = np.rint(mid[:, 0] / gr.dx).astype(int), np.floor(mid[:, 1] / gr.dy).astype(int)
        vi, vj = np.floor(mid[:, 0] / gr.dx).astype(int), np.rint(mid[:, 1] / gr.dy).astype(int)
        for e in np.nonzero(inner)[0]:
            if across[e]:
                U[e] = fv.us[a][ui[e], uj[e]] * np.sign(d[e, 0])
            else:
                U[e] = fv.vs[a][vi[e], vj[e]] * np.sign(d[e, 1])
        fe.us[a].x.array[:nv] = U[:nv] * fe.length[:nv]
        fe.us[a].x.scatter_forward()
    fe.t, fe.n = fv.t, fv.n
    fe._restored()


@pytest.mark.slow
def test_a_trace_in_a_dilute_cell_carries_no_packing_pressure():
    """Dry A1.4 (0.2 + 3 mm, σ = 1.4) at a = 6, 1 cm, Δt = 2.5 ms, as in the README: the FV
    to 0.65 s, then the FEM from the FV's state (the same grid) for 40 steps, to 0.75 s.

    Before the rule (:func:`femgran.fv.species.pressureless`) the FEM from the FV's state at
    0.65 s stopped at 0.7225 s (step 289): a trace of fines (1.1e-11) in a dilute cell of large
    grains (Σ c = 0.054 at x = 0.145 m, y = 0.045 m, below DENSE c*, so its faces were not held
    out) took a packing pressure of 1.5 Pa, which on the fines' floor mass (1.5e-5 against 67
    of the large grains per facet) drove them at 220 m/s through its faces to two nearly empty
    cells: outflow Courant number 1.72 > 1 even at Δt/64 (the README's FEM run stopped at
    0.705 s on 4.72 in the same way). With the rule that row holds p = 0 and the steps are
    kept (from the pre-rule FV state 0.7225 s is passed at Δt/8). Measured from the FV's state
    with the rule: at 0.75 s the largest speed of any species where it is present 0.12 m/s,
    11 of the 40 steps halved (the FV's run rejects attempts there too), the run goes on to
    rest at 1.0 s, x_F = 0.5225 m (FV 0.5226 m; README).
    """
    s = scenes.get("A1.4", ["physics.fluid=none", "initial.aspect_ratio=6",
                            "geometry.length=1.0", "numerics.fv.dx=0.01", "numerics.fem.h=0.01",
                            "numerics.fem.dt=0.0025", "time.t_end=0.65",
                            "time.stop_at_rest=false"])
    fv = FVSolver(s)
    assert run(s, backend="fv", solver=fv).status == "completed"
    fe = FEMSolver(s)
    fv_state_on_fem(fv, fe)
    start = fe.masses()  # the FV's masses, to the two grids' cell areas (1e-12)
    assert start == pytest.approx(fv.masses(), rel=1e-11)
    for _ in range(40):
        fe.step()  # raised SolverDiverged at step 289 before the rule
    assert fe.t == pytest.approx(0.75)
    assert fe.max_speed() < 2.0
    for m, m0 in zip(fe.masses(), start):
        assert abs(m / m0 - 1) < 1e-12


SCRIPT = textwrap.dedent(
    """
    import json

    from mpi4py import MPI

    from femgran import scenes
    from femgran.diagnostics import FRONT_THRESHOLD, front_position
    from femgran.fem.solver import FEMSolver

    s = scenes.get("B1.1", ["physics.fluid=none", "physics.collisions=false",
                            "numerics.fem.h=0.02", "numerics.fem.dt=0.001"])
    sol = FEMSolver(s, MPI.COMM_WORLD)
    rows = []
    for n in range(1, 101):
        sol.step()
        if n % 25 == 0:
            x, h = sol.deposit_profile()
            xc, yc, cs = sol.species_fields()
            rows.append({"front": front_position(x, h, FRONT_THRESHOLD * s.h0),
                         "masses": sol.masses(), "kinetic": sol.kinetic_energy(),
                         "p_corner": sol.corner_pressure(),
                         "fines_y": float((cs[0] * yc).sum() / cs[0].sum())})
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps(rows))
    """
)


@pytest.mark.skipif(not MPIEXEC.exists(), reason="no mpiexec beside the interpreter")
def test_binary_run_on_two_ranks_gives_the_serial_answer(tmp_path):
    """B1.1 dry with friction (own shear and the Coulomb part of 2.38), 2 cm, 0.1 s.

    Measured at steps 25/50/75/100: fronts to 1.5e-11 m, masses 3e-16, kinetic energy 1.7e-8,
    fines' centre height 4.2e-8 and corner pressure 1.1e-6 relative (at step 50; the corner
    pressure is the most sensitive to the round-off amplification of the frictional mixture
    step: without the interaction term it differs by up to 3.6e-7 over the 100 steps), with the
    same SIMPLE iterations, VI iterations and Gauss–Seidel sweeps on both."""
    serial = run_on_ranks(tmp_path, SCRIPT, "species_on_ranks.py", 1)
    parallel = run_on_ranks(tmp_path, SCRIPT, "species_on_ranks.py", 2)
    assert serial[-1]["kinetic"] > 1.0  # flowing
    for a, b in zip(serial, parallel):
        assert abs(a["front"] - b["front"]) < 1e-4
        np.testing.assert_allclose(b["masses"], a["masses"], rtol=1e-12)
        for key, rel in (("kinetic", 1e-6), ("p_corner", 1e-5), ("fines_y", 1e-6)):
            assert b[key] == pytest.approx(a[key], rel=rel), key


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))


def test_set_fractions_replaces_every_species_and_the_references():
    sol = FEMSolver(scenes.get("B1.1", BINARY))
    length, height = sol.scene.geometry.length, sol.scene.geometry.height
    # a layer 0.1 m deep over the whole bed: 0.2 small under 0.4 large grains
    sol.set_fractions(lambda x, y: np.stack([np.where(y < 0.1, 0.2, 0.0),
                                             np.where(y < 0.1, 0.4, 0.0)]))
    expected = [g * c * length * 0.1 for g, c in zip((sp.density for sp in sol.species),
                                                       (0.2, 0.4))]
    assert sol.masses() == pytest.approx(expected, rel=1e-12)
    assert sol.c.x.array.max() == pytest.approx(0.6) and height > 0.1
    info = sol.step()  # the references are the new state's: no mass drift flagged
    assert info is not None and sol.masses() == pytest.approx(expected, rel=1e-12)
