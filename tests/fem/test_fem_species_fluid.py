"""Several solid species in a moving fluid in the FEM backend (issue 6; thesis 2.47–2.49).

The FEM scheme (:mod:`femgran.fem.species_fluid`) is the FV reference's
(:mod:`femgran.fv.species_fluid`) on RTCF1 / DQ0: on the same grid the two give the same
series — to round-off in water, and to the round-off amplification of the frictional mixture
step where a facet's donor is frozen from round-off-level velocities (air); identical species
split from one give the monodisperse FEM run (thesis §5.2.1), as in the FV; two MPI ranks give
the serial answer. Scenes: 2 cm cells, Δt = 1 ms, a 0.7 m channel, a = 2, t <= 0.15 s.
"""

import sys
import textwrap

import numpy as np
import pytest
from _ranks import MPIEXEC, run_on_ranks

from femgran import scenes
from femgran.fem.solver import FEMSolver, check_supported
from femgran.fv.solver import SolverDiverged
from femgran.run import run
from femgran.scene import SceneError

BASE = ["physics.collisions=false", "numerics.fem.h=0.02", "numerics.fv.dx=0.02",
        "numerics.fem.dt=0.001", "numerics.fv.dt=0.001", "geometry.length=0.7",
        "initial.aspect_ratio=2", "time.output_interval=0.005", "output.paraview=false",
        "output.png=false"]
WATER = ["physics.fluid=laminar", "fluid.density=1000", "fluid.viscosity=0.001"]


def differences(scene):
    """Largest FEM − FV differences of the series (m for positions, Pa for p_corner)."""
    fem, fv = run(scene, backend="fem"), run(scene, backend="fv")
    assert fem.status == fv.status == "completed"
    a, b = fem.series, fv.series
    assert np.array_equal(a["t"], b["t"])
    names = [sp.name for sp in scene.species]
    out = {}
    for key in (["x_front", "segregation_index", "p_corner"]
                + [f"{k}_{n}" for n in names for k in ("x_cm", "y_cm", "x_front")]):
        out[key] = float(np.abs(np.asarray(a[key]) - np.asarray(b[key])).max())
    for n in names:  # the same masses (the cell areas' sums differ by 1.5e-12 on 0.7 m)
        np.testing.assert_allclose(a[f"mass_{n}"], b[f"mass_{n}"], rtol=1e-11)
    assert fem.summary["mass_drift_rel"] < 1e-13
    out["p_corner_max"] = float(np.max(b["p_corner"]))
    out["flow"] = a["x_front"][-1] / a["x_front"][0]
    return out, names


def test_binary_in_water_is_the_fv_scheme():
    """B1.1 grains (0.7 + 3 mm) in laminar water, Coulomb friction (own shear and the
    interaction of 2.38), 0.15 s: the FEM series are the FV's.

    Measured (``python -m pytest tests/fem/test_fem_species_fluid.py -k binary_in_water``;
    about 40 s for both backends on a loaded machine): fronts 8.7e-9 m (the fines' front
    2.5e-7 m), centres of mass 2.0e-8 m, segregation index 3.3e-8, corner pressure 0.32 Pa of
    1.35 kPa. Before the trace rule (:func:`femgran.fv.species.carried`, both backends) this
    was 2.7e-11 m, 3.2e-12 m, 1.0e-11 and 2.3e-4 Pa; from t = 0.02 s the front carries
    trace faces of a species (< 1 % of the solids, < 1e-4 c*) whose velocity is now zero, and
    the frictional step amplifies the backends' round-off there as in air (see the next test
    but one). Without the rule in the FEM only, the fronts differ by 1.7e-7 m. Tolerances ~10x
    the measured values, as in air."""
    s = scenes.get("B1.1", BASE + WATER + ["time.t_end=0.15"])
    assert s.physics.friction
    d, names = differences(s)
    assert d["flow"] > 1.15  # it did flow (the front 0.110 → 0.130 m)
    for key in ["x_front"] + [f"x_front_{n}" for n in names]:
        assert d[key] < 3e-6, key
    for key in [f"{k}_{n}" for n in names for k in ("x_cm", "y_cm")]:
        assert d[key] < 3e-7, key
    assert d["segregation_index"] < 3e-7
    assert d["p_corner"] < 3e-3 * d["p_corner_max"]


def test_frictionless_binary_in_k_epsilon_air_is_the_fv_scheme_to_round_off():
    """A1.4 (0.2 + 3 mm in air, k–ε), frictionless, 0.1 s: drag of both sizes, buoyancy, the
    turbulence with the summed drag work and the mixture constraint are the FV's to round-off.

    Measured: fronts 1.3e-12 m, centres of mass 2e-13 m, segregation index 4e-13, corner pressure
    7e-8 Pa of 2.7 kPa (``python -m pytest tests/fem/test_fem_species_fluid.py -k k_epsilon``)."""
    s = scenes.get("A1.4", BASE + ["time.t_end=0.1", "physics.friction=false"])
    assert s.physics.fluid == "k-epsilon"
    d, names = differences(s)
    for key in ["x_front"] + [f"{k}_{n}" for n in names for k in ("x_cm", "y_cm", "x_front")]:
        assert d[key] < 1e-10, key
    assert d["segregation_index"] < 1e-10
    assert d["p_corner"] < 1e-9 * d["p_corner_max"]


def test_frictional_binary_in_k_epsilon_air_is_the_fv_scheme():
    """A1.4 (0.2 + 3 mm in air, k–ε) with Coulomb friction, 0.1 s.

    Measured: fronts 1.4e-7 m, centres of mass 2e-8 m, segregation index 1.8e-7, corner
    pressure 4.5 Pa of 2.8 kPa (between 0.07 and 0.08 s; 1e-4 Pa before 0.05 s). Not
    round-off as in water: the step's facets whose donor flips between iterates are frozen
    (the FV's rule, any nonzero mismatch), and in air some of them carry round-off-level
    velocities, so the two backends freeze different facets (B1.1 in air: 4 against 5 facets
    at step 21, and one more SIMPLE iteration at step 27), from which the frictional mixture
    step amplifies the difference; the pressures of the packed bed, whose split between the
    fluid and the species is nearly undetermined there, differ most. Tolerances ~10x."""
    s = scenes.get("A1.4", BASE + ["time.t_end=0.1"])
    d, names = differences(s)
    for key in ["x_front"] + [f"x_front_{n}" for n in names]:
        assert d[key] < 2e-6, key
    for key in [f"{k}_{n}" for n in names for k in ("x_cm", "y_cm")]:
        assert d[key] < 3e-7, key
    assert d["segregation_index"] < 2e-6
    assert d["p_corner"] < 2e-2 * d["p_corner_max"]


def test_split_species_in_water_give_the_monodisperse_run():
    """Set 4 (3 mm in water, laminar) run as two identical species (split 0.5): the
    monodisperse FEM front and corner pressure (thesis §5.2.1), as in the FV.

    Measured over 0.15 s: fronts 4.5e-9 m, corner pressure 8e-3 Pa of 1 kPa up to 0.14 s and
    0.72 Pa at 0.15 s, where the FV's own split run differs from its monodisperse run by the
    same 0.72 Pa (FEM and FV split runs agree to 2.5e-11 m and 2.3e-4 Pa)."""
    over = [x for x in BASE if not x.startswith("numerics.fv")] + ["physics.fluid=laminar",
                                                                   "time.t_end=0.15"]
    mono = run(scenes.get("set4", over), backend="fem")
    split = run(scenes.get("set4", over + ["initial.split_fraction=0.5"]), backend="fem")
    assert mono.status == split.status == "completed"
    a, b = mono.series, split.series
    assert np.array_equal(a["t"], b["t"])
    assert np.abs(a["x_front"] - b["x_front"]).max() < 1e-7
    assert np.abs(a["p_corner"] - b["p_corner"]).max() < 3e-3 * a["p_corner"].max()
    assert split.summary["mass_drift_rel"] < 1e-13
    fv = run(scenes.get("set4", over + ["initial.split_fraction=0.5", "numerics.fv.dx=0.02",
                                        "numerics.fv.dt=0.001"]), backend="fv")
    assert np.abs(fv.series["p_corner"] - b["p_corner"]).max() < 1e-2


def test_steps_are_halved_in_a_moving_fluid_with_several_species():
    """B1.1 grains in laminar water at Δt = 20 ms (2 cm cells): steps whose transport would
    empty a cell (or whose VI fails) are redone as two half steps with the fluid's state
    restored (measured: step 18 of 20 halved, its pressure VI failing at 0.34 s, masses to
    1.3e-16); without halvings the run stops at the first of them. At Δt = 10 ms steps 33 and
    39 of 40 were halved until the VI put SNES's active unknowns on their bounds
    (femgran.fem.lcp.BoundedVI._snap); since then none is."""
    over = ([x for x in BASE if not x.startswith(("numerics.", "time."))] + WATER
            + ["numerics.fem.h=0.02", "numerics.fem.dt=0.02"])
    sol = FEMSolver(scenes.get("B1.1", over))
    m0 = sol.masses()
    halved = [k for k in range(1, 21) if sol.step().substeps > 1]
    assert halved
    assert sol.n == 20 and sol.t == pytest.approx(0.4)
    np.testing.assert_allclose(sol.masses(), m0, rtol=1e-14)
    assert sol.max_speed() > 0.1
    stiff = FEMSolver(scenes.get("B1.1", over + ["numerics.fem.max_halvings=0"]))
    with pytest.raises(SolverDiverged):
        for _ in range(halved[0]):
            stiff.step()
    assert stiff.n == halved[0] - 1


def test_what_the_fem_backend_still_refuses_with_several_species():
    for extra, field in ((["physics.collisions=true"], "physics.collisions"),
                         (["geometry.rotation=10"], "geometry.rotation")):
        s = scenes.get("B1.1", BASE + WATER + extra)
        with pytest.raises(SceneError, match=field):
            check_supported(s)
    check_supported(scenes.get("B1.1", BASE + WATER))  # a moving fluid itself is supported


SCRIPT = textwrap.dedent(
    """
    import json

    from mpi4py import MPI

    from femgran import scenes
    from femgran.diagnostics import FRONT_THRESHOLD, front_position
    from femgran.fem.solver import FEMSolver

    s = scenes.get("B1.1", {over!r})
    sol = FEMSolver(s, MPI.COMM_WORLD)
    rows = []
    for n in range(1, 61):
        info = sol.step()
        if n % 20 == 0:
            x, h = sol.deposit_profile()
            xc, yc, cs = sol.species_fields()
            p0 = sol.fluid.p0.x.array[: sol._nq]
            rows.append({{"front": front_position(x, h, FRONT_THRESHOLD * s.h0),
                         "masses": sol.masses(), "kinetic": sol.kinetic_energy(),
                         "p_corner": sol.corner_pressure(),
                         "p0_max": sol.comm.allreduce(float(p0.max()), op=MPI.MAX),
                         "fines_y": float((cs[0] * yc).sum() / cs[0].sum()),
                         "iterations": info.iterations, "frozen": info.frozen_faces}})
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps(rows))
    """
)


@pytest.mark.skipif(not MPIEXEC.exists(), reason="no mpiexec beside the interpreter")
@pytest.mark.parametrize("name, over", [("B1.1", BASE + WATER), ("A1.4", BASE)],
                         ids=["laminar-water", "k-epsilon-air"])
def test_binary_in_a_fluid_on_two_ranks_gives_the_serial_answer(tmp_path, name, over):
    """B1.1 grains in laminar water and A1.4 in k–ε air, with friction, 60 steps on 1 and 2
    ranks.

    Measured at steps 20/40/60: the same fronts and fines' height, masses to 2e-16, kinetic
    energy to 4e-16, largest fluid pressure to 3e-14 and corner pressure to 3e-14 relative,
    with the same SIMPLE iterations (3, 4, 4 in water; 3, 3, 3 in air) and frozen facets (12,
    14, 8; 3, 5, 18)."""
    script = SCRIPT.format(over=over).replace('"B1.1"', repr(name))
    serial = run_on_ranks(tmp_path, script, "species_fluid_on_ranks.py", 1)
    parallel = run_on_ranks(tmp_path, script, "species_fluid_on_ranks.py", 2)
    assert serial[-1]["kinetic"] > 0.1  # flowing
    for a, b in zip(serial, parallel):
        assert (a["iterations"], a["frozen"]) == (b["iterations"], b["frozen"])
        assert abs(a["front"] - b["front"]) < 1e-12
        np.testing.assert_allclose(b["masses"], a["masses"], rtol=1e-14)
        for key, rel in (("kinetic", 1e-12), ("p_corner", 1e-11), ("p0_max", 1e-11),
                         ("fines_y", 1e-12)):
            assert b[key] == pytest.approx(a[key], rel=rel), key


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))
