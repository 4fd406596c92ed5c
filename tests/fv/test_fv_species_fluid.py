"""A moving fluid with several solid species in the FV reference (thesis 2.47–2.49, 2.39–2.46).

Split invariance in water (thesis §5.2.1, figure 5.9, here with the drag and buoyancy of every
species and the k–ε drag work summed over species); hindered settling of a dilute bidisperse
suspension, each size at the terminal slip of its own drag function; a binary layer at rest
under water; conservation of every species and of the mixture volume.
"""

import numpy as np
import pytest
from _traces import trace_in_packed_fines
from scipy.optimize import brentq

from femgran import scenes
from femgran.closures.drag import drag_function
from femgran.closures.packing import mixture_packing
from femgran.fv.solver import PACKING_TOL, FVSolver
from femgran.fv.species import FVMixture
from femgran.fv.species_fluid import MixtureFluid
from femgran.fv.turbulence import K_SEED
from femgran.run import run

G = 9.81
DAM = ["initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8", "numerics.fv.dx=0.02",
       "physics.collisions=false"]


@pytest.fixture(scope="module")
def water_mono():
    return run(scenes.get("set4", DAM + ["time.t_end=0.25"]), backend="fv")  # k–ε, as set4


def test_split_species_in_water_give_the_monodisperse_front_and_pressure(water_mono):
    """set4 (3 mm grains in water, k–ε) split at F = 0.25 against set4, 0.25 s of collapse.

    Each species gets F K or (1 − F) K of the drag (2.41 is linear in cβ), the buoyancy
    −cβ ∇p0 and a share of the drag work; the front and the total pressure at the corner must
    be the monodisperse ones to the solvers' tolerances.
    """
    res = run(scenes.get("set4", DAM + ["time.t_end=0.25", "initial.split_fraction=0.25"]),
              backend="fv")
    assert res.status == "completed", res.summary["message"]
    m, s = water_mono.series, res.series
    assert np.array_equal(m["t"], s["t"])
    assert m["x_front"][-1] - m["x_front"][0] > 0.02  # the front moved
    # measured: 0 m (fronts) and 1.2e-5 (relative corner pressure) at t <= 0.25 s
    assert np.abs(s["x_front"] - m["x_front"]).max() < 1e-5
    assert np.abs(s["p_corner"] - m["p_corner"]).max() < 1e-4 * m["p_corner"].max()
    assert res.summary["mass_drift_rel"] < 1e-12
    assert res.summary["steps_not_converged"] == 0


def test_split_species_in_water_move_with_the_fluid_as_one():
    base = DAM + ["physics.fluid=laminar"]
    mono = FVSolver(scenes.get("set4", base))
    split = FVSolver(scenes.get("set4", base + ["initial.split_fraction=0.25"]))
    assert isinstance(split, FVMixture) and isinstance(split.fluid, MixtureFluid)
    for _ in range(20):
        mono.step()
        split.step()
    # measured after 20 steps: c 1.5e-8, solid velocities 8.7e-9 m/s, fluid 1.8e-8 m/s,
    # pressures 1.9e-7 (P) and 9.8e-9 (p0) of their largest values
    assert max(mono.max_speed(), split.max_speed()) > 0.05
    assert np.abs(split.c - mono.c).max() < 1e-7
    assert np.abs(split.us - mono.u[None]).max() < 1e-7
    assert np.abs(split.vs - mono.v[None]).max() < 1e-7
    assert np.abs(split.fluid.u0 - mono.fluid.u0).max() < 1e-7
    assert np.abs(split.fluid.v0 - mono.fluid.v0).max() < 1e-7
    assert np.abs(split.ps.sum(0) - mono.p).max() < 1e-6 * mono.p.max()
    assert np.abs(split.ps[0] - 0.25 * split.ps.sum(0)).max() < 1e-6 * mono.p.max()
    assert np.abs(split.fluid.p0 - mono.fluid.p0).max() < 1e-7 * np.abs(mono.fluid.p0).max()


def _bidisperse(c_each, *extra):
    """A uniform suspension of 0.2 mm and 0.5 mm grains (c_each of each) in water (B2 fluid)."""
    ratio = 0.2 / 0.5
    c_mix = float(mixture_packing(ratio, 0.5, 0.6))
    return scenes.get("B2.2", [
        "physics.fluid=laminar", "species[0].diameter=0.0002", "species[1].diameter=0.0005",
        "physics.sieving_sigma=0", "initial.x0=0.1", "initial.h0=0.3",
        f"initial.concentration={2 * c_each / c_mix}", "geometry.length=0.1",
        "geometry.height=0.4", "numerics.fv.dx=0.01", "boundary.solid_wall=free-slip",
        "numerics.fv.friction_pressure=packing", *extra])


def test_dilute_bidisperse_suspension_settles_at_each_species_hindered_slip():
    """c1 = c2 = 0.025 of 0.2 and 0.5 mm grains in water, uniform, released at rest.

    Away from the bed and the top the fields are uniform and steady, p1 = p2 = 0, so (2.48)
    and (2.49) are, vertically, with wβ = v0 − vβ and c0 = 1 − c1 − c2:
        fluid:    0 = −c0 γ0 g − c0 ∂p0/∂y − Σβ Kβ wβ,
        solid β:  0 = −cβ γ g − cβ ∂p0/∂y + Kβ wβ.
    Their sum gives ∂p0/∂y = −(c0 γ0 + Σβ cβ γ) g, and then each species on its own
        Kβ(cβ, c0, |wβ|, dβ) wβ = cβ c0 (γ − γ0) g,
    solved for wβ with the thesis's drag function (2.41–2.43) of that species' diameter. The
    closed box (zero net volume flux, c0 v0 + Σβ cβ vβ = 0) gives v0 = Σβ cβ wβ and
    vβ = v0 − wβ.
    """
    c = 0.025
    s = _bidisperse(c)
    fl = s.fluid
    c0 = 1 - 2 * c
    slips = []
    for sp_ in s.species:
        reduced = c * c0 * (sp_.density - fl.density) * G
        slips.append(brentq(lambda x, d=sp_.diameter: drag_function(
            c, c0, x, d, fl.density, fl.viscosity) * x - reduced, 1e-8, 1.0))
    assert slips[1] > 3 * slips[0]  # two distinct hindered speeds
    sol = FVSolver(s)
    for _ in range(80):  # 0.2 s
        sol.step()
    core = (slice(2, 8), slice(12, 22))
    assert np.allclose(sol.cs[:, core[0], core[1]], c)  # still the uniform suspension
    _, zc = sol.fluid.cell_velocity()
    v0 = zc[core].mean()
    assert v0 == pytest.approx(c * (slips[0] + slips[1]), rel=1e-2)
    for a, w in enumerate(slips):
        vb = 0.5 * (sol.vs[a, :, 1:] + sol.vs[a, :, :-1])[core]
        assert (zc[core] - vb).mean() == pytest.approx(w, rel=1e-2), a
        assert np.ptp(zc[core] - vb) < 1e-3 * w
        assert vb.mean() == pytest.approx(c * (slips[0] + slips[1]) - w, rel=1e-2), a
    assert max(abs(m / m0 - 1) for m, m0 in zip(sol.masses(), sol.masses0)) < 1e-12


def test_binary_layer_under_water_stays_at_rest():
    """A B2 mixture (25 % of 0.7 mm fines, 3 mm) at its Fedors–Landel packing as a bed-filling
    layer under water: nothing moves, the fluid pressure is hydrostatic and the species carry
    the mixture's reduced weight, Σβ pβ = c (γ − γ0) g (h0 − y), in the shares of their
    fractions."""
    s = scenes.get("B2.1", [
        "physics.fluid=laminar", "numerics.fv.dx=0.025", "geometry.length=0.2",
        "initial.x0=0.2", "initial.h0=0.1", "geometry.height=0.2", "physics.sieving_sigma=1.4",
        "boundary.solid_wall=free-slip"])
    sol = FVSolver(s)
    peak = 0.0
    for _ in range(40):  # 0.1 s
        sol.step()
        peak = max(peak, sol.max_speed(), np.abs(sol.fluid.u0).max(), np.abs(sol.fluid.v0).max())
    assert peak < 1e-6
    _, yc = sol.grid.cell_centres()
    head = sol.fluid.p0 + 1000.0 * G * yc
    assert np.ptp(head) <= 1e-6 * 1000.0 * G * 0.2
    c_mix = sol.c[0, 0]
    reduced = c_mix * (2500.0 - 1000.0) * G * np.maximum(0.1 - sol.grid.yc, 0.0)
    total = sol.ps.sum(0)
    assert np.abs(total - reduced[None, :]).max() <= 1e-6 * reduced.max()
    assert sol.fluid.mixture_residual <= PACKING_TOL


def test_binary_dam_break_in_water_conserves_species_and_mixture_volume():
    """A1.4 (layered 0.2 + 3 mm) in water with k–ε: every species' mass to round-off and the
    fluid's continuity of c0 = 1 − Σβ cβ to the pressure solver's tolerance in every step."""
    s = scenes.get("A2.4", ["numerics.fv.dx=0.025", "geometry.length=0.6", "initial.x0=0.1",
                            "initial.aspect_ratio=2", "geometry.height=0.3"])
    sol = FVSolver(s)
    gr = sol.grid
    worst = 0.0
    for _ in range(40):  # 0.1 s
        c_old = sol.c.copy()
        info = sol.step()
        assert info.converged
        fl = sol.fluid
        outflow = gr.divergence((1 - gr.to_u(c_old)) * fl.u0[1:-1, :],
                                (1 - gr.to_v(c_old)) * fl.v0[:, 1:-1])
        worst = max(worst, np.abs((c_old - sol.c) + sol.dt / gr.cell_volume * outflow).max())
        assert fl.mixture_residual <= PACKING_TOL
    assert worst <= PACKING_TOL
    for m, m0 in zip(sol.masses(), sol.masses0):
        assert abs(m / m0 - 1) < 1e-12
    assert sol.max_speed() > 0.1
    tb = sol.fluid.turbulence
    assert np.all(tb.k >= 0) and tb.k.max() > 100 * K_SEED


def test_a_trace_of_large_grains_in_packed_fines_carries_no_momentum():
    """The cause of A1.6's divergence (a = 3, 2 cm, k–ε air: outflow Courant number 15.7 at
    Δt/64, t = 0.38 s), reproduced in one step: 3 mm grains packed on top of packed 0.2 mm fines
    (A1 in k–ε air), with a trace c2 = 1e-11 of large grains crept into the fines below them.

    Kinetic sieving holds the large grains out of the fines, so the large species has a packing
    pressure (the barrier, here ~3 kPa) in fines cells that hold none or a trace of it. Before
    the trace rule (:data:`femgran.fv.species.TRACE_SHARE`) the faces around the trace carried
    the large species at its floor mass, the barrier's gradient drove it out of the trace cell at
    ~1e4 m/s and the step diverged at once (measured: outflow Courant number 97.7 > 1 even at
    Δt/64, cell (2, 4)); now those faces carry nothing. Measured over 4 steps: the large grains
    below 0.08 m/s, every species' mass to round-off. (The Picard iteration of this violent
    start does not converge in every step, with or without the trace.) Repeat by hand with the
    state below and ``FVSolver.step``.
    """
    sol = trace_in_packed_fines([])  # 4 steps, 0.01 s
    assert isinstance(sol.fluid, MixtureFluid) and sol.fluid.turbulence is not None
    assert sol.ps[1][2, 4] > 1e3  # the barrier at the trace: measured 3.5 kPa
    assert max(np.abs(sol.us[1]).max(), np.abs(sol.vs[1]).max()) < 0.2  # measured 0.076 m/s
    assert sol.max_speed() < 1.0  # measured 0.20 m/s
    for m, m0 in zip(sol.masses()[1:], sol.masses0[1:]):
        assert abs(m / m0 - 1) < 1e-12


@pytest.mark.slow
def test_sieving_barrier_in_k_epsilon_air_does_not_cycle():
    # A1.6 (72 % fines, a = 3) in k–ε air at 2 cm: kinetic sieving holds the large grains out of
    # the packed fines above them with the large species' pressure in cells holding none of it.
    # Before still barrier faces counted as inflow (femgran.fv.species.barrier_weight) the
    # steps from 0.32 s were a limit cycle: 50 iterations ending with velocity changes of
    # 0.19–0.70 m/s (7 of the first 140 steps unconverged). Measured since: 3 unconverged
    # (steps 98, 102 and 140; 1.4, 1.7 and 17 mm/s).
    s = scenes.get("A1.6", ["numerics.fv.dx=0.02"])
    sol = FVSolver(s)
    infos = [sol.step() for _ in range(140)]
    worst = max(info.velocity_change for info in infos)
    assert worst < 0.05, worst  # no cycle: the cycles' smallest change was 0.19 m/s
    assert sum(not info.converged for info in infos) <= 3
