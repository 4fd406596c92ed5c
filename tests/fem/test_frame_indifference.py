"""Rung 8 of the FEM ladder (issue 4): frame indifference on a rotated box.

``geometry.rotation`` θ turns the whole channel (mesh coordinates) about the origin and gravity
with it: the same physical problem in a lab frame turned by θ. The diagnostics work in the
channel's own coordinates Rᵀx, so a frame-indifferent scheme gives the unrotated numbers.

The case: the dry a = 2 column (x0 = 0.1 m, h0 = 0.2 m, φ = 26°) in a 0.8 m box, 2 cm cells,
Δt = 1 ms, θ = 10°. Measured when these tests were written (wall times on the shared 2-core
machine, inflated 2–3× by load; repeat with
``PYTHONPATH=$PWD python -m pytest -s tests/fem/test_frame_indifference.py``):

- **tensor form** (``physics.coulomb = "tensor"``, regularised), to t = 0.3 s: the front curve
  (every 25 ms) within 8.9e-5 m = 0.04 % of h0 of the unrotated one, runout 1.7202 against
  1.7193 x0 (0.05 %), deposit profile within 1.3e-4 m. Identical to round-off over the first
  six steps (after one: c 9e-16, p 8e-10 Pa of 954 Pa; velocities 2e-13 m/s at step 6), then
  the round-off grows in the Picard updates of the viscous step (7e-10, then 3e-5 m/s in the
  first two of step 7): η = μp/√(γ̇² + δ²) with δ = 1e-3 1/s in the near-static zones
  amplifies it by 1e3–1e4 per update — the viscous step's known round-off sensitivity (see
  tests/fem/test_tensor_rheology.py). The unrotated run with MUMPS instead of PETSc's LU for
  the viscous solve (one rank) is 4.6e-4 m off in the front and runs out 1.7147 x0, five
  times further from the LU run than the rotated one; serial against 2 ranks parts the same
  way (the MPI test below). ~9 s per run.
- **the thesis's component form in the lab frame** (``physics.coulomb = "thesis"``,
  regularised, :mod:`femgran.fem.viscous`), to t = 0.2 s: the rotated front is behind by
  3.2e-2 m = 16 % of h0 (0.2172 against 0.2493 m): not frame-indifferent, as DESIGN.md §2
  says. ~6 s per run.
- **the thesis form as the friction projection** (the default): the same front curve to the
  last digit (gap 0.0 m over 0.1 s; identical to 6 printed digits over 0.3 s) — its links are
  those of the mesh, so it follows a rotated structured mesh by construction and cannot show
  the dependence.
"""

import math
import sys
import textwrap

import numpy as np
import pytest
from _ranks import MPIEXEC, run_on_ranks

from femgran import scenes
from femgran.fem.solver import FEMSolver
from femgran.fv.solver import FVSolver
from femgran.run import run
from femgran.scene import SceneError

THETA = 10.0
COLUMN = ["physics.fluid=none", "physics.collisions=false", "initial.aspect_ratio=2",
          "initial.x0=0.1", "geometry.length=0.8", "numerics.fem.h=0.02",
          "numerics.fem.dt=0.001", "time.output_interval=0.025", "time.stop_at_rest=false",
          "output.paraview=false", "output.png=false"]
TENSOR = ["physics.coulomb=tensor", "numerics.fem.friction=regularised"]
THESIS_LAB = ["physics.coulomb=thesis", "numerics.fem.friction=regularised"]
PROJECTION = ["physics.coulomb=thesis", "numerics.fem.friction=projection"]


def column(theta: float, *extra: str):
    return scenes.get("set1", COLUMN + [f"geometry.rotation={theta:g}", *extra])


def _pair(t_end: float, *extra: str):
    """Runs of the column unrotated and rotated by THETA: (unrotated, rotated) RunResults."""
    out = []
    for theta in (0.0, THETA):
        res = run(column(theta, f"time.t_end={t_end:g}", "output.profile_times=[" +
                         f"{t_end:g}]", *extra), backend="fem")
        assert res.status == "completed", res.summary["message"]
        out.append(res)
    return out


def _cells_in_channel_order(sol):
    xc = sol._xc
    return np.lexsort((np.round(xc[:, 1], 9), np.round(xc[:, 0], 9)))


def test_rotation_maps_the_initial_state_and_the_first_steps_to_round_off():
    """The rotated set-up is the unrotated one: channel coordinates, c, mass, potential energy,
    the gravity fluxes, and the state after a step of the tensor form (measured: c 9e-16,
    p 8e-10 Pa of 954 Pa after one step)."""
    a, b = FEMSolver(column(0.0, *TENSOR)), FEMSolver(column(THETA, *TENSOR))
    oa, ob = _cells_in_channel_order(a), _cells_in_channel_order(b)
    np.testing.assert_allclose(b._xc[ob], a._xc[oa], atol=1e-12)
    np.testing.assert_array_equal(b.c.x.array[: b._nq][ob], a.c.x.array[: a._nq][oa])
    assert b.masses()[0] == pytest.approx(a.masses()[0], rel=1e-13)
    assert b.potential_energy() == pytest.approx(a.potential_energy(), rel=1e-12)
    # gravity R(θ)g: the same number of facets carries it (zero on the channel's vertical ones)
    assert np.count_nonzero(b.gravity_flux) == np.count_nonzero(a.gravity_flux)
    np.testing.assert_allclose(np.sort(np.abs(b.gravity_flux)), np.sort(np.abs(a.gravity_flux)),
                               rtol=1e-12)
    xa, ha = a.deposit_profile()
    xb, hb = b.deposit_profile()
    np.testing.assert_allclose(xb, xa)
    np.testing.assert_allclose(hb, ha, atol=1e-12)
    assert b.corner_pressure() == a.corner_pressure()
    a.step()
    b.step()
    c_gap = np.abs(b.c.x.array[: b._nq][ob] - a.c.x.array[: a._nq][oa]).max()
    p_gap = np.abs(b.p.x.array[: b._nq][ob] - a.p.x.array[: a._nq][oa]).max()
    p_max = a.p.x.array[: a._nq].max()
    print(f"\nafter one step: c {c_gap:.1e}, p {p_gap:.1e} Pa of {p_max:.0f} Pa")
    assert c_gap < 1e-12
    assert p_gap < 1e-9 * p_max


def test_lab_frame_component_law_in_simple_shear_on_the_rotated_mesh():
    """The law of :mod:`femgran.fem.viscous` for ``coulomb = "thesis"``: the strain measure is
    the lab-frame gradient, the weights sit on its off-diagonal components only.

    A simple shear γ̇ along the channel's axes, u = R (γ̇ y', 0) with y' the channel ordinate:
    unrotated, τ_01 = μ p γ̇/√(γ̇² + δ²), the tensor form's, and nothing else; on the mesh turned
    by 10° the vertex gradient is R G' Rᵀ = γ̇ [[−cs, c²], [−s², cs]] (to 1e-9) and the
    component law's stress is not the rotated unrotated one, R τ' Rᵀ: the small lab component
    G_10 = −γ̇ s² gets the full sign, τ_10 = −μp against R τ' Rᵀ's −s² μp (measured: off by
    97 % of μp), and the normal components are missing. The law itself is not
    frame-indifferent. The tensor form's invariant rate stays γ̇.
    """
    from dolfinx import fem

    from femgran.closures import kinetic
    from femgran.fem.mesh import channel_coordinates, rotation_matrix

    box = ["physics.fluid=none", "physics.collisions=false", "initial.x0=0.05",
           "initial.h0=0.03", "geometry.length=0.1", "geometry.height=0.06",
           "numerics.fem.h=0.01", *THESIS_LAB]
    rate, p = 2.0, 1000.0
    stress = {}
    for theta in (0.0, THETA):
        sol = FEMSolver(scenes.get("set1", box + [f"geometry.rotation={theta:g}"]))
        vs = sol.viscous
        assert vs.form == "thesis" and sol.describe()["coulomb"] == "thesis"
        R = rotation_matrix(theta)
        xv = channel_coordinates(vs.T1.tabulate_dof_coordinates()[: vs._nt // 4], R)
        far = ((xv[:, 0] > 0.015) & (xv[:, 0] < 0.085) & (xv[:, 1] > 0.015)
               & (xv[:, 1] < 0.045))
        assert far.sum() == 21
        u = fem.Function(sol.V)

        def shear(x, R=R):
            y = channel_coordinates(x.T, R)[:, 1]
            return np.outer(R[:, 0], rate * y)

        u.interpolate(shear)
        _, g = vs.strains(u)
        g = g[far]
        c, s = math.cos(math.radians(theta)), math.sin(math.radians(theta))
        expected = rate * np.array([[-c * s, c * c], [-s * s, c * s]])
        np.testing.assert_allclose(g, np.broadcast_to(expected, g.shape), atol=1e-9 * rate)
        np.testing.assert_allclose(kinetic.shear_rate(0.5 * (g + g.transpose(0, 2, 1))), rate,
                                   rtol=1e-9)
        w = vs.weights(g, np.full(len(g), p), np.ones(len(g)))
        assert np.all(w[:, 0, 0] == 0) and np.all(w[:, 1, 1] == 0)
        stress[theta] = (w * g)[0]
    mu, delta = vs.prm["mu_s"], vs.prm["delta"]
    tau0 = stress[0.0]
    np.testing.assert_allclose(tau0, [[0, mu * p * rate / math.hypot(rate, delta)], [0, 0]],
                               rtol=1e-12, atol=1e-9)
    R = rotation_matrix(THETA)
    rotated = R @ tau0 @ R.T
    gap = np.abs(stress[THETA] - rotated).max()
    print(f"\ncomponent law, simple shear: rotated stress off R τ Rᵀ by {gap / (mu * p):.1%}"
          " of μp")
    assert gap > 0.1 * mu * p


def test_tensor_form_rotated_10_degrees_gives_the_unrotated_collapse():
    """(a) The rung: front curve within 2 % of h0 and runout within 2 % (measured 0.04 % and
    0.05 %, module docs)."""
    flat, turned = _pair(0.3, *TENSOR)
    s = column(0.0)
    ta, fa = flat.series["t"], flat.series["x_front"]
    tb, fb = turned.series["t"], turned.series["x_front"]
    np.testing.assert_allclose(tb, ta)
    gap = np.abs(fb - fa).max()
    ra, rb = flat.summary["runout"], turned.summary["runout"]
    xa, ha = flat.profiles[0.3]
    xb, hb = turned.profiles[0.3]
    profile_gap = np.abs(hb - ha).max()
    print(f"\ntensor form, θ = {THETA:g}°: front curve within {gap:.2e} m"
          f" ({gap / s.h0:.2%} of h0), runout {rb:.4f} against {ra:.4f} x0"
          f" ({abs(rb - ra) / ra:.2%}), profile within {profile_gap:.1e} m")
    assert fa[-1] > 0.25  # the column has failed and spread (runout ≈ 1.7 x0)
    assert gap < 0.02 * s.h0
    assert rb == pytest.approx(ra, rel=0.02)
    np.testing.assert_allclose(xb, xa)
    assert profile_gap < 0.02 * s.h0
    for res in (flat, turned):
        assert res.summary["mass_drift_rel"] < 1e-8
        assert res.summary["c_overshoot_max"] <= 1e-3 * s.species[0].packing
    # the energy diagnostics are frame-independent too: kinetic energy within 2 %
    ka, kb = flat.series["kinetic_energy"], turned.series["kinetic_energy"]
    assert np.abs(kb - ka).max() < 0.02 * ka.max()


def test_thesis_component_form_in_the_lab_frame_depends_on_the_rotation():
    """(b) The rung: the lab-frame thesis form rotated 10° is more than 2 % of h0 from its
    unrotated run (measured 16 % of h0 at 0.2 s, module docs)."""
    flat, turned = _pair(0.2, *THESIS_LAB)
    s = column(0.0)
    fa, fb = flat.series["x_front"], turned.series["x_front"]
    gap = np.abs(fb - fa).max()
    print(f"\nthesis form (lab frame), θ = {THETA:g}°: fronts {fb[-1]:.4f} against"
          f" {fa[-1]:.4f} m, largest gap {gap:.3e} m ({gap / s.h0:.1%} of h0)")
    assert gap > 0.02 * s.h0
    assert flat.summary["mass_drift_rel"] < 1e-8 and turned.summary["mass_drift_rel"] < 1e-8


def test_thesis_projection_follows_the_mesh_and_is_invariant_by_construction():
    """The default thesis form (the link projection) on the rotated mesh: the unrotated
    front to 1e-9 m (measured: gap 0.0 m over 0.1 s, equal to the printed digits over 0.3 s)."""
    flat, turned = _pair(0.1, *PROJECTION)
    gap = np.abs(turned.series["x_front"] - flat.series["x_front"]).max()
    print(f"\nthesis projection, θ = {THETA:g}°: front curve within {gap:.1e} m")
    assert gap < 1e-9
    assert turned.summary["runout"] == pytest.approx(flat.summary["runout"], abs=1e-8)


def test_split_species_on_the_rotated_mesh_give_the_unrotated_centres_and_fronts():
    """Several species (femgran.fem.species, projection) on the rotated mesh: each species'
    centre of mass and front, read in the channel's coordinates, as unrotated to 1e-6 m
    (measured over 0.1 s: 9e-9 m in the centres, 2e-9 m in the fronts; the joint packing VI
    converges to its tolerance, not to round-off)."""
    flat, turned = _pair(0.1, *PROJECTION, "initial.split_fraction=0.5")
    keys = [k for k in flat.series if k.startswith(("x_cm_", "y_cm_", "x_front"))]
    assert len(keys) == 7  # x, y centres and fronts of both halves, and the total front
    gaps = {k: float(np.abs(turned.series[k] - flat.series[k]).max()) for k in keys}
    print(f"\nsplit species, θ = {THETA:g}°: " + ", ".join(f"{k} {v:.1e}" for k, v in
                                                       gaps.items()))
    assert max(gaps.values()) < 1e-6
    assert flat.series["x_front"][-1] > 0.125  # moving


SCRIPT = textwrap.dedent(
    """
    import json, sys

    import femgran
    from mpi4py import MPI

    from femgran import scenes
    from femgran.diagnostics import FRONT_THRESHOLD, front_position
    from femgran.fem.solver import FEMSolver

    BASE = ["physics.fluid=none", "physics.collisions=false", "initial.aspect_ratio=2",
            "initial.x0=0.1", "geometry.length=0.8", "numerics.fem.h=0.02",
            "numerics.fem.dt=0.001", "geometry.rotation=10"]
    CASES = {"projection": (["numerics.fem.friction=projection"], 60, 20),
             "tensor": (["physics.coulomb=tensor", "numerics.fem.friction=regularised"], 2,
                        1)}


    def measure(name):
        extra, steps, every = CASES[name]
        s = scenes.get("set1", BASE + extra)
        sol = FEMSolver(s, MPI.COMM_WORLD)
        rows = []
        for n in range(1, steps + 1):
            sol.step()
            if n % every == 0:
                x, h = sol.deposit_profile()
                p_max = sol.comm.allreduce(float(sol.p.x.array[: sol._nq].max()), op=MPI.MAX)
                rows.append({"mass": sol.masses()[0], "potential": sol.potential_energy(),
                             "front": front_position(x, h, FRONT_THRESHOLD * s.h0),
                             "p_max": p_max, "p_corner": sol.corner_pressure(),
                             "kinetic": sol.kinetic_energy()})
        return rows


    out = {name: measure(name) for name in CASES}
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps(out))
    """
)


@pytest.mark.mpi
def test_rotated_column_on_two_ranks_gives_the_serial_answer(tmp_path):
    """(c) A rotated run under ``mpiexec -n 2`` equals serial.

    The projection over 60 steps to 1e-8 relative in every diagnostic (as
    tests/fem/test_fem_mpi.py). The tensor form to round-off over its first 2 steps (measured
    ≤ 2e-15 relative in all six): from the third step on (the fifth unrotated) the round-off
    of the two direct solvers (PETSc LU, MUMPS) grows in the viscous step's Picard updates
    (module docs) to 1e-4–1e-3 in p_max and kinetic energy, 1e-6 relative in the front after
    8 steps, 1.5e-4 after 30 — unrotated they part the same way (2.3e-5 in the front after
    30 steps): the round-off sensitivity of the viscous step that
    tests/fem/test_tensor_rheology.py documents, not the rotation.
    """
    if not MPIEXEC.exists():
        pytest.skip(f"no mpiexec beside {sys.executable}")
    serial = run_on_ranks(tmp_path, SCRIPT, "rotated_on_ranks.py", 1)
    parallel = run_on_ranks(tmp_path, SCRIPT, "rotated_on_ranks.py", 2)
    for a, b in zip(serial["projection"], parallel["projection"], strict=True):
        for key, value in a.items():
            assert b[key] == pytest.approx(value, rel=1e-8, abs=1e-12), key
    for a, b in zip(serial["tensor"], parallel["tensor"], strict=True):
        for key, value in a.items():
            assert b[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
    assert serial["projection"][-1]["front"] > 0.12  # moving


def test_fv_backend_refuses_a_rotated_channel():
    """(d) The FV grid is axis-aligned: a clear SceneError naming the field."""
    s = scenes.get("set1", ["physics.fluid=none", "physics.collisions=false",
                            "geometry.rotation=10"])
    with pytest.raises(SceneError, match=r"geometry.rotation: the fv backend's staggered grid"):
        FVSolver(s)
    with pytest.raises(SceneError, match="geometry.rotation"):
        run(s, backend="fv")


@pytest.mark.parametrize("value", ["45", "-45", "60", "-90"])
def test_rotation_outside_the_range_is_refused(value):
    """(d) −45° < θ < 45° (the structured helpers order cells by the channel's axes)."""
    with pytest.raises(SceneError, match=r"geometry.rotation: must be > -45 and < 45 deg"):
        scenes.get("set1", [f"geometry.rotation={value}"])


def test_rotation_inside_the_range_is_accepted_and_defaults_to_zero():
    assert scenes.get("set1").geometry.rotation == 0.0
    assert scenes.get("set1", ["geometry.rotation=-30"]).geometry.rotation == -30.0
    assert math.isfinite(scenes.get("set1", ["geometry.rotation=44.9"]).geometry.rotation)


def test_fem_refuses_a_rotated_channel_with_a_moving_fluid(monkeypatch):
    """The two-phase step reads the unrotated channel: refused before any mesh is built."""
    from femgran.fem import solver as fem_solver

    def refuse(*_args, **_kwargs):
        raise AssertionError("a mesh was built for an unsupported scene")

    monkeypatch.setattr(fem_solver, "channel_mesh", refuse)
    s = scenes.get("set4", ["physics.fluid=laminar", "physics.collisions=false",
                            "geometry.rotation=10"])
    with pytest.raises(SceneError, match="geometry.rotation: the fem backend's moving fluid"):
        FEMSolver(s)
