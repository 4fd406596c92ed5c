"""N solid species in the finite-volume reference (thesis §2.3–2.4, eqs. 2.47–2.54).

Each species α has its own volume fraction cα, face velocities uα, vα and solid pressure pα,
and the momentum (2.49): its predictor (Patankar hybrid convection, gravity with the species'
buoyancy) and its Mohr–Coulomb shear (own pα, own tan φα, bounded link impulses) are those of
the monodisperse scheme applied species by species. The pressures enter through the packing
pressure and the normal part of the solid–solid force (2.38):

    −∇pα + Σ_{β≠α} (−cα ∇pβ + cβ ∇pα) = −c0 ∇pα − cα ∇P,   c0 = 1 − Σβ cβ,  P = Σβ pβ,

so that the interaction forces cancel in the sum over species (the mixture feels −∇P). The
packing switch (2.28) with the species limits c*α of eqs. 2.51–2.54 is one joint
complementarity problem on all species' pressures (a species' velocity depends on every
pressure through P):

    pα >= 0  ⊥  Xα δα ΔV/(c Δt) + Σ_f A ωα,f uα,f(p1, …, pN) >= 0,

with ωα,f = cα,upwind/c the donor weights of the species' own transport, and Xα the species'
share of the solids arriving in the cell. δα is the thesis's deficit c*α − cα, except that a
species beyond its limit while another may still fill the cell is held (δα = 0: packed,
incompressible) rather than pushed apart; Xα δα shares the deficit among the species that
fill it: for identical species (c*α = c − Σβ≠α cβ) it is
Xα (c − Σβ cβ), so that each species' row is Xα times the monodisperse row and pα = Xα P with
the monodisperse P is the solution — all species then get the monodisperse velocity
(−c0 Xα ∇P − cα ∇P = −Xα ∇P on a mass Xα ρ): the split invariance of thesis §5.2.1 holds by
construction, to solver tolerance. With kinetic sieving (σ > 0, eq. 2.53) the large grains'
limit η c* − c1 lies below the mixture's c*: in a dilated mixture with η c* <= Σ cβ < c* the
large grains are packed and held while the small ones still fall through them (§2.4.2): the
fines percolate to the base and the large grains are left on top.

The Coulomb part of the solid–solid force (2.38, tan φβα on the relative shear rates of two
species) is a bounded impulse on relative link velocities, solved with the species' own shear
in one QP (:mod:`femgran.fv.interspecies`); it vanishes where species move alike (split
species). A moving fluid (``physics.fluid = "laminar"`` or ``"k-epsilon"``) is
:mod:`femgran.fv.species_fluid`: per-species drag and buoyancy, the mixture constraint and the
drag work of every species in k–ε.

Not modelled here (``check_supported`` says so): the collisional stress and the regularised
friction with several species.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager

import numpy as np

from femgran.closures.packing import (
    large_fraction,
    mixture_packing,
    monodisperse_packing_limits,
    peak_mixture_packing,
    sieving_factor,
    small_packing_limit,
)
from femgran.closures.xp import NP, XP
from femgran.fv.grid import Grid
from femgran.fv.interspecies import joint_friction, pair_bounds, pair_tangents
from femgran.fv.lcp import physical_kkt, solve_box_qp
from femgran.fv.solver import (
    BOUNDS_TOL,
    COURANT_TRACE,
    EMPTY,
    FRICTION_TOL,
    MASS_FLOOR,
    MOVING_FLUIDS,
    PACKED,
    PACKING_TOL,
    FVSolver,
    SolverDiverged,
    StepInfo,
    SubSolveFailed,
    _chain_operator,
    _CourantExceeded,
    _outflow_courant,
    _where,
    check_supported,
    friction_iterations,
)
from femgran.initial import effective_species, initial_fractions
from femgran.scene import Scene

__all__ = [
    "FVMixture", "STILL", "barrier_weight", "carried", "held_out", "kept", "pressureless",
    "species_limits",
]

#: A species' content at a face below this (relative to c) counts as absent there.
ABSENT = 1.0e-12
#: Smallest share of the face mass floor a species gets where it is (almost) absent: keeps the
#: friction operator C M⁻¹ Cᵀ conditioned (below 1 %, identical species keep exact shares).
FLOOR_SHARE = 1.0e-2
#: A species that holds less than this share of a face's solids and at most EMPTY c* there is a
#: trace at that face: the face carries none of it (its velocity is zero and does not respond to the
#: pressures), as the monodisperse EMPTY rule. Without it a trace (c2 = 3e-11, crept in below the
#: LCP's tolerance) beside a cell where the species' packing pressure holds it out (kinetic
#: sieving: large grains held out of packed fines) took that pressure's gradient on its floor mass
#: and reached 1.3e4 m/s (A1.6 in k–ε air, a = 3, 2 cm: diverged at 0.38 s, outflow Courant
#: number 15.7 at Δt/64). Identical species of shares >= 1 % are never traces (split invariance).
TRACE_SHARE = 1.0e-2
#: The dry step holds a trace out (:func:`held_out`) only where the mixture exceeds this (× c*):
#: the packing pressures that drive a trace's floor mass act in dense cells. When traces were
#: held out at the dilute fronts too (Σ cα ~ 1e-3, B1.1), the fines there were released at zero
#: velocity into cells where their arrival share was zero, the LCP's residual (1e-13 m/s) set
#: their inflow, FEM and FV differed by 22 % in these traces and the FEM–FV agreement tests
#: failed. 0.1 is a chosen value (not scanned).
DENSE = 0.1
#: A species' face velocity at or below this (m/s) is at rest up to round-off: a barrier beside
#: it weighs it as inflow whatever its sign (:func:`barrier_weight`). 1e-7 m/s, the LCP's own
#: residual velocities, converged about as well on A1.6 (4 of 200 steps unconverged, measured
#: before the EMPTY condition of a barrier was added, against 6) but made the serial and 2-rank
#: FEM differ (front 1.5e-9 m at 60 steps, A1.4 in k–ε air, tests/fem/test_fem_species_fluid.py):
#: those residuals differ between the two LU orderings.
STILL = 1.0e-12


def carried(c_face, total_face, c_ref: float):
    """Faces that carry a species: the mixture is not empty and the species is not a trace there.

    Args:
        c_face: the species' face fractions (N, ...) (mean of the two cells).
        total_face: the mixture's face fraction Σα cα (...).
        c_ref: the loose packing c* (-).
    """
    share = c_face / np.where(total_face > 0, total_face, 1.0)
    trace = (c_face <= EMPTY * c_ref) & (share < TRACE_SHARE)
    return (total_face > EMPTY * c_ref) & (c_face > ABSENT * c_ref) & ~trace


def pressureless(cs: np.ndarray, arrive: np.ndarray, c_ref: float) -> np.ndarray:
    """Cells where a species carries no packing pressure: a trace, receiving none, not dense.

    That is cα <= EMPTY c* and less than TRACE_SHARE of the cell's solids, Σ cβ <= DENSE c*,
    and an inflow of the species (its arrival, content plus inflow of the iterate, less its
    content) of at most ABSENT c*: there the species can neither fill the cell nor be held in
    it, and the dry step holds its packing row at pα = 0. Its faces keep their velocity and, as
    a trace, their floor mass, on which a pressure of its own acts with a response millions of
    times the carried species': dry A1.4 at a = 6, 1 cm (the FEM from the FV's state at
    0.65 s), a trace of fines (1.1e-11) in a cell of large grains (Σ c = 0.054) took pα = 1.5 Pa,
    reached 220 m/s through its faces to two nearly empty cells and stopped the FEM at
    0.7225 s (outflow Courant number 1.72 at Δt/64); the FV took 0.35 Pa in that cell at
    0.725 s and halved its step. A species that does arrive keeps its row (large grains pushed
    out of packed fines by their barrier into a dilute cell are braked by it). Removing the
    traces' pressure correction on their faces instead (dilute fronts included) sped up the
    traces of B1.1's dilute fronts: the FEM halved steps and the FV's friction QP failed.

    Args:
        cs: the species' fractions (N, ...) (-).
        arrive: the species' arrival, content plus inflow of the iterate (N, ...) (-).
        c_ref: the loose packing c* (-).
    """
    total = cs.sum(0)
    share = cs / np.where(total > 0, total, 1.0)
    return ((cs <= EMPTY * c_ref) & (share < TRACE_SHARE) & (total <= DENSE * c_ref)
            & (arrive - cs <= ABSENT * c_ref))


def held_out(c_face, total_face, c_ref: float):
    """Faces of a dense mixture where a species is only a trace, or absent.

    There the dry step gives the species no velocity and no pressure correction (its floor
    mass would otherwise take the packing pressures' gradients). Absent species too: between
    two cells without it a face carries none of it in the step, but its floor-mass velocity
    took the gradient of the species' own packing pressure (5e5–1e6 m/s) and entered that
    species' packing rows through a packed receiving cell's weight (its arrival share): in the
    dry trace scene (large grains packed on packed fines, tests/fv/test_fv_species.py) the
    large grains' rows in the fines' top row and the fines' beside them switched between 0 and
    0.2–0.8 kPa every iteration, and the first step ended unconverged at 50 iterations (a
    limit cycle); holding those faces it converges in 20. Dry A1.6 (2 cm, to 0.6 s): 12 of 240
    steps unconverged against 18, 116 s against 138 s, x_F 0.4681 against 0.4677 m; dry A1.4
    and the A1.4 deposit-layering scene unchanged to the last digit. Elsewhere the species keeps
    the scheme's treatment without traces, its velocity reset only at the transport where the
    mixture is empty or the species absent: split species remain the monodisperse scheme, and
    a species entering the dilute front of another (no packing pressure there) is not stopped
    and released, which would leave its velocity to the LCP's residual in the cell it enters
    (its arrival share, from the iterate, zero).

    Args: as :func:`carried`.
    """
    present = total_face > DENSE * c_ref
    return present & ~carried(c_face, total_face, c_ref)


def kept(c_face, total_face, c_ref: float):
    """Faces where the transport keeps a species' velocity.

    The mixture is not empty, the species not absent and not held out (:func:`held_out`).

    Args: as :func:`carried`.
    """
    return ((total_face > EMPTY * c_ref) & (c_face > ABSENT * c_ref)
            & ~held_out(c_face, total_face, c_ref))


def species_limits(cs: np.ndarray, diameters, loose_packing: float, sigma: float):
    """Packing limits c*α (-) of every species and the mixture packing c* (-), per cell.

    Identical sizes: c*α = c − Σ_{β≠α} cβ and c* = c (2.51 for N species). Two sizes (small
    first): c1* of eq. 2.54 (Apollonian sifting below d1/d2 = 0.155), c2* = η c* − c1
    (2.52–2.53) and c* of eq. 2.50.

    Args:
        cs: volume fractions, shape (N, ...).
        diameters: the N grain diameters (m).
        loose_packing: loose packing c of the monosized grains (-).
        sigma: kinetic-sieving constant σ of eq. 2.53 (-).

    Returns:
        (limits of shape (N, ...), mixture packing c* of shape cs.shape[1:], its peak over
        compositions (a float)).
    """
    c = loose_packing
    if len(set(diameters)) == 1:
        lim = np.array(monodisperse_packing_limits(list(cs), c))
        return lim, np.full(cs.shape[1:], c), c
    c1, c2 = cs
    ratio = diameters[0] / diameters[1]
    c_mix = mixture_packing(ratio, large_fraction(c1, c2), c)
    eta = sieving_factor(c1, c2, ratio, sigma)
    lim = np.array([small_packing_limit(c1, c2, ratio, c), eta * c_mix - c1])
    return lim, c_mix, float(peak_mixture_packing(ratio, c))


class FVMixture(FVSolver):
    """The staggered FV scheme for N >= 2 solid species: dry, in a fluid at rest or moving.

    Attributes (besides those of :class:`FVSolver`, which hold mixture totals here: c = Σ cα,
    p = Σ pα, u and v the mass-weighted mixture velocity):
        cs: volume fractions, (N, nx, ny).
        us, vs: face velocities of every species (m/s), (N, nx + 1, ny) and (N, nx, ny + 1).
        ps: solid pressures (Pa), (N, nx, ny).
    """

    #: what a checkpoint holds: every species' fields and friction impulses (the joint ones
    #: of the solid–solid Coulomb force too); the mixture totals follow (:meth:`_sync`)
    STATE = (
        "cs",
        "us",
        "vs",
        "ps",
        "_lams",
        "_lam_joint",
        "t",
        "n",
        "dt",
        "_h",
        "_pe0",
        "_scale",
        "_energy_low",
        "fluid",
    )

    def __init__(self, scene: Scene):
        check_supported(scene)
        self.scene = scene
        num = scene.numerics.fv
        self.num = num
        self.grid = gr = Grid.for_channel(scene.geometry.length, scene.geometry.height, num.dx)
        self.dt = num.dt
        self._h = num.dt
        self.species = effective_species(scene)
        n = len(self.species)
        self.c_star = self.species[0].packing  # c of eq. 2.50 (check_supported: one value)
        fr = scene.physics.friction
        alpha = math.radians(scene.geometry.gravity_angle)
        g = scene.physics.gravity
        phi_w = scene.boundary.wall_friction_angle
        walls = scene.boundary.solid_wall
        self._params = []
        moving = scene.physics.fluid in MOVING_FLUIDS
        #: gravity of the moving fluid's momentum (m/s²)
        self.fluid_gravity = (g * math.sin(alpha), -g * math.cos(alpha))
        for sp_ in self.species:
            buoy = scene.fluid.density / sp_.density if scene.physics.fluid == "buoyancy" else 0.0
            gx = g * math.sin(alpha) * (1.0 - buoy)
            gy = -g * math.cos(alpha) * (1.0 - buoy)
            # the weight of the grains (energy, overburden, bed-link load): reduced in a moving
            # fluid, whose pressure carries γ0 g (as FVSolver)
            red = 1.0 - scene.fluid.density / sp_.density if moving else 1.0
            pw = sp_.friction_angle if phi_w is None else phi_w
            if walls == "no-slip":
                tw = math.inf
            elif not fr or walls == "free-slip":
                tw = 0.0
            else:
                tw = math.tan(math.radians(pw))
            self._params.append({
                "gamma": sp_.density, "gx": gx, "gy": gy, "weight_gx": gx * red,
                "weight_gy": gy * red,
                "tan_phi": math.tan(math.radians(sp_.friction_angle)) if fr else 0.0,
                "tan_phi_wall": tw,
            })
        self._diameters = [sp_.diameter for sp_ in self.species]
        # the Coulomb part of the solid–solid interaction (2.38), femgran.fv.interspecies
        self._pairs = pair_tangents([p["tan_phi"] for p in self._params])
        self._sigma = scene.physics.sieving_sigma
        xc, yc = gr.cell_centres()
        self.cs = np.array(initial_fractions(scene, xc, yc))
        self.us = np.zeros((n, gr.nx + 1, gr.ny))
        self.vs = np.zeros((n, gr.nx, gr.ny + 1))
        self.ps = np.zeros((n, gr.nx, gr.ny))
        self.t = 0.0
        self.n = 0
        self.fluid = None
        self._lcp_cache: dict = {}
        self._fric_cache: dict = {}
        self._lams = [(None, None)] * n
        self._sync()
        if moving:
            from femgran.fv.species_fluid import MixtureFluid

            self.fluid = MixtureFluid(self)
        self.masses0 = self.masses()
        self.mass0 = sum(self.masses0)
        # the species' weights for the energy budget's scale (FVSolver.step)
        self.gamma = self.mass0 / max(self.c.sum() * gr.cell_volume, 1e-300)
        self.weight_gx = sum(p["weight_gx"] * m for p, m in zip(self._params, self.masses0)) \
            / max(self.mass0, 1e-300)
        self.weight_gy = sum(p["weight_gy"] * m for p, m in zip(self._params, self.masses0)) \
            / max(self.mass0, 1e-300)

    # ------------------------------------------------------------------------------------------
    @contextmanager
    def _species(self, a: int, c=None):
        """Run the monodisperse helpers for species ``a`` (its density, gravity, friction, c)."""
        keys = ("gamma", "gx", "gy", "weight_gx", "weight_gy", "tan_phi", "tan_phi_wall", "c")
        saved = {k: getattr(self, k, None) for k in keys}
        for k, v in self._params[a].items():
            setattr(self, k, v)
        self.c = self.cs[a] if c is None else c
        try:
            yield
        finally:
            for k, v in saved.items():
                setattr(self, k, v)

    def _sync(self) -> None:
        """Mixture totals for output and the shared diagnostics."""
        self.c = self.cs.sum(axis=0)
        self.p = self.ps.sum(axis=0)
        gam = np.array([p["gamma"] for p in self._params])[:, None, None]
        mu, mv = gam * _to_u_all(self.cs), gam * _to_v_all(self.cs)
        self.u = (mu * self.us).sum(0) / np.maximum(mu.sum(0), 1e-300)
        self.v = (mv * self.vs).sum(0) / np.maximum(mv.sum(0), 1e-300)

    # -- diagnostics ---------------------------------------------------------------------------
    def species_names(self) -> list[str]:
        """Names of the simulated species."""
        return [sp_.name for sp_ in self.species]

    def masses(self) -> list[float]:
        """Mass of every species (kg per metre of depth)."""
        vol = self.grid.cell_volume
        return [float(p["gamma"] * c.sum() * vol) for p, c in zip(self._params, self.cs)]

    def mass(self) -> float:
        """Solid mass per metre of depth (kg/m), all species."""
        return float(sum(self.masses()))

    def species_fields(self):
        """Cell-centre x, y (m) and the species' volume fractions (N, nx, ny), for diagnostics."""
        xc, yc = self.grid.cell_centres()
        return xc, yc, self.cs

    def kinetic_energy(self) -> float:
        """Kinetic energy of all species per metre of depth (J/m), face masses by donor."""
        gr = self.grid
        ke = 0.0
        for p, c, u, v in zip(self._params, self.cs, self.us, self.vs):
            ui, vi = u[1:-1, :], v[:, 1:-1]
            mu = p["gamma"] * gr.upwind_u(c, ui) * gr.cell_volume
            mv = p["gamma"] * gr.upwind_v(c, vi) * gr.cell_volume
            ke += float(0.5 * (np.sum(mu * ui**2) + np.sum(mv * vi**2)))
        if self.fluid is not None:
            ke += self.fluid.kinetic_energy(gr, self.c)
        return ke

    def potential_energy(self) -> float:
        """Potential energy −Σα ∫ ρα gα·x dV per metre of depth (J/m), reduced weights."""
        xc, yc = self.grid.cell_centres()
        pe = 0.0
        for p, c in zip(self._params, self.cs):
            pe += float(-np.sum(p["gamma"] * c * (p["weight_gx"] * xc + p["weight_gy"] * yc)))
        return pe * self.grid.cell_volume

    def max_speed(self) -> float:
        """Largest face speed of any species where it is present (donor c above 1 % of c)."""
        gr = self.grid
        best = 0.0
        for c, u, v in zip(self.cs, self.us, self.vs):
            ui, vi = u[1:-1, :], v[:, 1:-1]
            mu = gr.upwind_u(c, ui) > 0.01 * self.c_star
            mv = gr.upwind_v(c, vi) > 0.01 * self.c_star
            su = np.abs(ui[mu]).max() if mu.any() else 0.0
            sv = np.abs(vi[mv]).max() if mv.any() else 0.0
            best = max(best, float(su), float(sv))
        return best

    def overshoot(self) -> float:
        """Largest excess of Σ cα over the loosest species limit, −max_α (c*α − cα).

        For identical species this is Σ cα − c, the monodisperse c − c*; with the Apollonian
        rule (2.54) a packing of large grains with filled interstices is not an overshoot.
        """
        lim, _, _ = species_limits(self.cs, self._diameters, self.c_star, self._sigma)
        return float((-(lim - self.cs).max(axis=0)).max())

    def corner_pressure(self) -> float:
        """Total solid pressure Σ pα in the bottom-left cell (Pa), thesis figure 5.9e."""
        return float(self.ps[:, 0, 0].sum())

    def describe(self) -> dict:
        """Run-contract metadata of the discretisation."""
        gr = self.grid
        n = len(self.species)
        out = {"cells": gr.n_cells, "dofs": n * (gr.n_cells * 2 + gr.n_u + gr.n_v),
               "grid": [gr.nx, gr.ny], "dx": gr.dx, "friction": self.num.friction,
               "species": n}
        if self.fluid is not None:
            out["dofs"] += self.fluid.dofs(gr)
            out["fluid"] = self.scene.physics.fluid
        return out

    # ------------------------------------------------------------------------------------------
    def _save(self):
        """Every species' state (the mixture totals follow from it, :meth:`_sync`)."""
        return (self.cs, self.us.copy(), self.vs.copy(), self.ps, list(self._lams), self.t,
                self.n)

    def _restored(self) -> None:
        self._sync()

    def _restore(self, state) -> None:
        self.cs, self.us, self.vs, self.ps, self._lams, self.t, self.n = state
        self._sync()

    def start_courant(self, dt: float) -> float:
        """The largest outflow Courant number at ``dt`` of any species' starting velocities."""
        gr = self.grid
        return max(float(np.max(np.where(
            c > COURANT_TRACE * self.c_star, _outflow_courant(gr, u[1:-1, :], v[:, 1:-1], dt),
            0.0)))
            for c, u, v in zip(self.cs, self.us, self.vs))

    def _step(self, dt: float) -> StepInfo:
        gr, num = self.grid, self.num
        self._h = dt
        n = len(self.species)
        info = StepInfo()
        tim = info.timings
        cs_old = self.cs
        vol = gr.cell_volume
        cu = np.array([gr.to_u(c) for c in cs_old])  # face means of every species
        cv = np.array([gr.to_v(c) for c in cs_old])
        share_u = cu / np.where(cu.sum(0) > 0, cu.sum(0), 1.0)
        share_v = cv / np.where(cv.sum(0) > 0, cv.sum(0), 1.0)
        c0u, c0v = 1.0 - cu.sum(0), 1.0 - cv.sum(0)  # void (fluid) fraction at the faces
        # faces that keep each species' velocity at the transport (kept), and those where it is
        # a trace in a dense mixture (held out): there its velocity is zero and takes no
        # pressure correction (as species_fluid)
        live_u, live_v = kept(cu, cu.sum(0), self.c_star), kept(cv, cv.sum(0), self.c_star)
        move_u = ~held_out(cu, cu.sum(0), self.c_star)
        move_v = ~held_out(cv, cv.sum(0), self.c_star)
        m_u, m_v, du, dv, fluxes, fric = [], [], [], [], [], []
        for a, p in enumerate(self._params):
            floor = MASS_FLOOR * p["gamma"] * self.c_star
            # the mass floor shared like the mass, so that identical species keep proportional
            # face masses everywhere (split invariance)
            fu = floor * np.maximum(share_u[a], FLOOR_SHARE)
            fv = floor * np.maximum(share_v[a], FLOOR_SHARE)
            m_u.append(np.maximum(p["gamma"] * cu[a], fu) * vol)
            m_v.append(np.maximum(p["gamma"] * cv[a], fv) * vol)
            du.append(np.where(move_u[a], vol * dt / m_u[a], 0.0))
            dv.append(np.where(move_v[a], vol * dt / m_v[a], 0.0))
            with self._species(a, cs_old[a]):
                fluxes.append(self._mass_fluxes(cs_old[a], self.us[a, 1:-1, :],
                                                self.vs[a, :, 1:-1]))
        projection = num.friction == "projection" and any(
            p["tan_phi"] > 0 or p["tan_phi_wall"] > 0 for p in self._params)
        u_old = [self.us[a, 1:-1, :].copy() for a in range(n)]
        v_old = [self.vs[a, :, 1:-1].copy() for a in range(n)]
        uk, vk = [u.copy() for u in u_old], [v.copy() for v in v_old]
        pk = self.ps.copy()
        p_load = []
        for a in range(n):
            with self._species(a, cs_old[a]):
                p_load.append(self._friction_pressure(pk[a]))
        lams = list(self._lams)
        p_pair = pk.copy()
        joint = projection and bool(self._pairs)
        lam_joint = getattr(self, "_lam_joint", (None, None))
        pred = None
        for k in range(1, num.max_iterations + 1):
            t0 = time.perf_counter()
            if pred is None:  # (iii) the predictors, linear in the projection mode
                pred = []
                for a in range(n):
                    with self._species(a, cs_old[a]):
                        u0, v0, _, _ = self._predict(m_u[a], m_v[a], u_old[a], v_old[a],
                                                     uk[a], vk[a], fluxes[a], p_load[a])
                    pred.append((np.where(move_u[a], u0, 0.0), np.where(move_v[a], v0, 0.0)))
            t1 = time.perf_counter()
            tim["predictor"] = tim.get("predictor", 0.0) + t1 - t0
            P = pk.sum(0)
            us_, vs_ = [], []
            if joint:  # own shear and interaction of all species, one QP (2.38, 2.49)
                us_, vs_, lam_joint, its = self._joint_friction(
                    pred, pk, P, du, dv, c0u, c0v, cu, cv, m_u, m_v, p_load, p_pair, cs_old,
                    lam_joint)
                us_ = [np.where(move_u[a], u, 0.0) for a, u in enumerate(us_)]
                vs_ = [np.where(move_v[a], v, 0.0) for a, v in enumerate(vs_)]
                info.friction_iterations += its
            for a in range(n if not joint else 0):
                gpu, gpv = self._pressure_response(a, pk[a], P, du[a], dv[a], c0u, c0v, cu, cv)
                u0, v0 = pred[a]
                us_a, vs_a = u0, v0
                if projection:
                    if len(fric) <= a:
                        fric.append((_chain_operator(gr.links_u(), m_u[a]),
                                     _chain_operator(gr.links_v(), m_v[a])))
                    lam_u, lam_v = lams[a]
                    with self._species(a, cs_old[a]):
                        us_a, lam_u, it_u = self._project_friction(
                            u0 - gpu, fric[a][0], gr.links_u(), p_load[a], lam_u)
                        vs_a, lam_v, it_v = self._project_friction(
                            v0 - gpv, fric[a][1], gr.links_v(), p_load[a], lam_v)
                    # a friction impulse moves no face that holds the species out (reset)
                    us_a = np.where(move_u[a], us_a, 0.0) + gpu
                    vs_a = np.where(move_v[a], vs_a, 0.0) + gpv
                    lams[a] = (lam_u, lam_v)
                    info.friction_iterations += it_u + it_v
                us_.append(us_a)
                vs_.append(vs_a)
            t2 = time.perf_counter()
            tim["friction"] = tim.get("friction", 0.0) + t2 - t1
            # (vi) the packing switch of all species at once
            p_new, lcp_it = self._pressure_lcp_species(us_, vs_, du, dv, uk, vk, pk, c0u, c0v,
                                                       cu, cv)
            info.lcp_iterations += lcp_it
            P = p_new.sum(0)
            change = 0.0
            un_, vn_ = [], []
            for a in range(n):
                gpu, gpv = self._pressure_response(a, p_new[a], P, du[a], dv[a], c0u, c0v, cu,
                                                   cv)
                un, vn = us_[a] - gpu, vs_[a] - gpv
                moving_u = gr.upwind_u(cs_old[a], un) > EMPTY * self.c_star
                moving_v = gr.upwind_v(cs_old[a], vn) > EMPTY * self.c_star
                change = max(change, float(np.abs(un - uk[a])[moving_u].max(initial=0.0)),
                             float(np.abs(vn - vk[a])[moving_v].max(initial=0.0)))
                un_.append(un)
                vn_.append(vn)
            tim["pressure"] = tim.get("pressure", 0.0) + time.perf_counter() - t2
            uk, vk, pk = un_, vn_, p_new
            p_pair = p_pair + num.relax_pressure * (pk - p_pair)
            for a in range(n):
                with self._species(a, cs_old[a]):
                    p_load[a] = p_load[a] + num.relax_pressure * (
                        self._friction_pressure(pk[a]) - p_load[a])
            info.iterations = k
            info.velocity_change = change
            if change < num.tol_velocity and k > 1:
                break
        else:
            info.converged = False
        # (viii) donor-cell transport of every species with its own corrected velocities
        t3 = time.perf_counter()
        cs_new = np.empty_like(cs_old)
        for a in range(n):
            # faces that do not keep the species carry no momentum of it: the mixture is empty
            # (the monodisperse rule, shared by identical species), the species absent or held out
            uk[a] = np.where(live_u[a], uk[a], 0.0)
            vk[a] = np.where(live_v[a], vk[a], 0.0)
            flux_u = uk[a] * gr.upwind_u(cs_old[a], uk[a])
            flux_v = vk[a] * gr.upwind_v(cs_old[a], vk[a])
            courant = np.where(cs_old[a] > COURANT_TRACE * self.c_star,
                               _outflow_courant(gr, uk[a], vk[a], dt), 0.0)
            if courant.max() > 1.0 + 1e-9:
                at = np.unravel_index(np.argmax(courant), courant.shape)
                raise _CourantExceeded(float(courant.max()), at,
                                       f"c[{self.species_names()[a]}]")
            cs_new[a] = cs_old[a] - dt / vol * gr.divergence(flux_u, flux_v)
        tim["transport"] = time.perf_counter() - t3
        self.t += dt
        self.n += 1
        self._check_species(cs_new, uk, vk, pk)
        info.substeps = 1
        self.cs = cs_new
        for a in range(n):
            self.us[a, 1:-1, :], self.vs[a, :, 1:-1] = uk[a], vk[a]
        self.ps = pk
        self._lams = lams
        self._lam_joint = lam_joint
        self._sync()
        self._check_energy()
        return info

    def _joint_friction(self, pred, pk, P, du, dv, c0u, c0v, cu, cv, m_u, m_v, p_load, p_pair,
                        cs_old, lam0):
        """Coulomb friction of all species as one QP (:mod:`femgran.fv.interspecies`), dry.

        Returns the species' velocities with the friction impulses (pressure responses added
        back), the impulses of both components and the QP iterations.
        """
        gr = self.grid
        n = len(self.species)
        resp = [self._pressure_response(a, pk[a], P, du[a], dv[a], c0u, c0v, cu, cv)
                for a in range(n)]
        out, lams, its = [], [], 0
        for comp, links, masses, lam in (("u", gr.links_u(), m_u, lam0[0]),
                                         ("v", gr.links_v(), m_v, lam0[1])):
            k = 0 if comp == "u" else 1
            vel = [pred[a][k] - resp[a][k] for a in range(n)]
            bounds = []
            for a in range(n):
                with self._species(a, cs_old[a]):
                    p_link = self._link_load(p_load[a], links)
                    tan = self._link_tan(links)
                finite = np.where(np.isinf(tan), 0.0, tan)
                bounds.append(np.where(np.isinf(tan), np.inf,
                                       self._h * finite * p_link * links.area))
            pairs = pair_bounds(links, cs_old, p_pair, self._pairs, self._h)
            minv = np.zeros((vel[0].size, n, n))
            for a in range(n):
                minv[:, a, a] = 1.0 / masses[a].ravel()
            changes, res = joint_friction(
                links, minv, list(range(n)), vel, bounds, pairs, x0=lam,
                cache=self._fric_cache.setdefault(comp, {}),
                grad_tol=FRICTION_TOL * self.num.tol_velocity,
                max_iterations=friction_iterations(self.grid))
            if not res.converged:
                raise SubSolveFailed(
                    f"friction projection of the species did not converge (KKT error"
                    f" {res.kkt_error:.2e})", self.t, self.n, "friction")
            its += res.iterations
            out.append([vel[a] + changes[a].reshape(vel[a].shape) + resp[a][k]
                        for a in range(n)])
            lams.append(res.x)
        return out[0], out[1], (lams[0], lams[1]), its

    def _pressure_response(self, a, p_a, P, du_a, dv_a, c0u, c0v, cu, cv):
        """Velocity change of species a per unit of the pressures: du (c0 ∂pα + cα ∂P) (2.38)."""
        gr = self.grid
        gu_a = (gr.grad_u() @ p_a.ravel()).reshape(du_a.shape)
        gv_a = (gr.grad_v() @ p_a.ravel()).reshape(dv_a.shape)
        gu_p = (gr.grad_u() @ P.ravel()).reshape(du_a.shape)
        gv_p = (gr.grad_v() @ P.ravel()).reshape(dv_a.shape)
        return (du_a * (c0u * gu_a + cu[a] * gu_p), dv_a * (c0v * gv_a + cv[a] * gv_p))

    def _arrival_shares(self, uk, vk):
        """Arrival shares Xα and held deficits Xα δα / c of the packing LCP.

        Xα is the species' share of the solids that will be in each cell: its content plus its
        inflow with the current iterate (a cell filled from upstream gets the donors' share).

        Returns:
            (shares Xα, deficits Xα δα / c), each of shape (N, nx, ny).
        """
        gr = self.grid
        cs, cref = self.cs, self.c_star
        n = len(self.species)
        lim, _, _ = species_limits(cs, self._diameters, cref, self._sigma)
        arrive = np.empty_like(cs)
        for a in range(n):
            fu = uk[a] * gr.upwind_u(cs[a], uk[a])
            fv = vk[a] * gr.upwind_v(cs[a], vk[a])
            inflow = np.zeros(cs.shape[1:])
            inflow[1:, :] += np.maximum(fu, 0) * gr.dy
            inflow[:-1, :] += np.maximum(-fu, 0) * gr.dy
            inflow[:, 1:] += np.maximum(fv, 0) * gr.dx
            inflow[:, :-1] += np.maximum(-fv, 0) * gr.dx
            arrive[a] = cs[a] + self._h / gr.cell_volume * inflow
        self._arrive = arrive  # read by the dry step's rows (pressureless)
        tot = arrive.sum(0)
        share = np.where(tot > 0, arrive / np.where(tot > 0, tot, 1.0), 1.0 / n)
        return share, share * _held_deficit(lim, cs) / cref

    def _pressure_lcp_species(self, hat_u, hat_v, du, dv, uk, vk, pk, c0u, c0v, cu, cv):
        """The joint packing switch of all species (module docstring), one sparse LCP."""
        gr = self.grid
        n = len(self.species)
        cs, cref, dt, vol = self.cs, self.c_star, self._h, gr.cell_volume
        share, deficit = self._arrival_shares(uk, vk)
        (Du_lo, Du_hi), (Dv_lo, Dv_hi) = gr.div_u_sides(), gr.div_v_sides()
        fl = gr.face_laplacian(n)
        blocks = [[None] * n for _ in range(n)]
        q = []
        for a in range(n):
            # a cell counts as packed for species a when its share of the deficit is within
            # (1 − PACKED) of its share (the monodisperse c >= PACKED c* for identical species)
            packed = (deficit[a] <= (1.0 - PACKED) * share[a]).astype(float)
            wu_lo, wu_hi = _species_weights(cs[a][:-1, :], cs[a][1:, :], packed[:-1, :],
                                            packed[1:, :], share[a][:-1, :], share[a][1:, :],
                                            uk[a], cref)
            wv_lo, wv_hi = _species_weights(cs[a][:, :-1], cs[a][:, 1:], packed[:, :-1],
                                            packed[:, 1:], share[a][:, :-1], share[a][:, 1:],
                                            vk[a], cref)
            # −Σ W diag(c) G with W = D_lo diag(ω_lo d) + D_hi diag(ω_hi d) (grid.FaceLaplacian)
            weights = (wu_lo * du[a], wu_hi * du[a], wv_lo * dv[a], wv_hi * dv[a])
            cross = fl.block(weights, (cu[a], cv[a]))
            own = fl.block(weights, (c0u, c0v))
            for b in range(n):
                blocks[a][b] = cross + own if a == b else cross
            r = deficit[a] * vol / dt
            q.append(r.ravel() + Du_lo @ (wu_lo * hat_u[a]).ravel()
                     + Du_hi @ (wu_hi * hat_u[a]).ravel() + Dv_lo @ (wv_lo * hat_v[a]).ravel()
                     + Dv_hi @ (wv_hi * hat_v[a]).ravel())
        q = np.concatenate(q)
        # rows scaled by 1/Xα: each species' row then has the monodisperse scale, and the
        # matrix is nearly symmetric (it is for identical species of uniform share)
        scale = 1.0 / np.maximum(share.reshape(n, -1), 1e-12).ravel()
        q = scale * q
        diag = fl.diagonal(blocks, scale)
        # rows that can carry pressure: with donor weights, and no trace in a dilute mixture
        cand = (diag > 1e-12 * diag.max(initial=0.0)) & ~pressureless(
            cs, self._arrive, cref).ravel()
        p = np.zeros(n * gr.n_cells)
        if not cand.any():
            return p.reshape(pk.shape), 0
        Lc = fl.matrix(blocks, scale=scale, rows=cand)
        lower, upper = np.zeros(cand.sum()), np.full(cand.sum(), np.inf)
        tol = PACKING_TOL * vol / dt
        res = solve_box_qp(Lc, q[cand], lower, upper, x0=pk.ravel()[cand], grad_tol=tol,
                           cache=self._lcp_cache, max_iterations=100)
        if not res.converged:
            # the tolerance is on the volume rates themselves; the row of a species of share
            # Xα << 1 (scaled by 1/Xα) asks 1/Xα times more (as the moving-fluid step)
            res = physical_kkt(Lc, q[cand], lower, upper, res, scale[cand], tol)
        if not res.converged:
            raise SubSolveFailed(
                f"packing complementarity of the species did not converge (KKT error"
                f" {res.kkt_error:.2e})", self.t, self.n, "p")
        p[cand] = res.x
        return p.reshape(pk.shape), res.iterations

    def _check_species(self, cs, us, vs, ps):
        """Finiteness and bounds of the new fields: cα >= 0, Σ cα <= the peak packing (2.50)."""
        gr = self.grid
        for a, name in enumerate(self.species_names()):
            for field_name, arr in ((f"c[{name}]", cs[a]), (f"u[{name}]", us[a]),
                                    (f"v[{name}]", vs[a]), (f"p[{name}]", ps[a])):
                if not np.all(np.isfinite(arr)):
                    bad = np.argwhere(~np.isfinite(arr))[0]
                    raise SolverDiverged("non-finite value", self.t, self.n, field_name,
                                         _where(gr, bad))
            if cs[a].min() < -BOUNDS_TOL * self.c_star:
                at = np.unravel_index(np.argmin(cs[a]), cs[a].shape)
                raise SolverDiverged(
                    f"negative volume fraction {cs[a].min():.3g}", self.t, self.n,
                    f"c[{name}]", _where(gr, at))
        _, _, peak = species_limits(cs, self._diameters, self.c_star, self._sigma)
        total = cs.sum(0)
        if total.max() - peak > BOUNDS_TOL * peak:
            at = np.unravel_index(np.argmax(total), total.shape)
            raise SolverDiverged(
                f"mixture volume fraction {total.max():.4f} above the largest packing"
                f" c* = {peak:.4g} beyond {BOUNDS_TOL:.0%}", self.t, self.n, "c", _where(gr, at))


def _held_deficit(lim: np.ndarray, cs: np.ndarray) -> np.ndarray:
    """Deficit c*α − cα of every species, negative only by the mixture's own overfill.

    A species beyond its limit while another species may still fill the cell (the large grains
    below η c*, eq. 2.52, in a mixture short of c*; or large grains at c whose interstices are
    filled, eq. 2.54) is held where it is — packed, incompressible — not pushed apart; only
    when every species is beyond its limit is the overfill, the least excess, pushed back (for
    identical species Σ cβ − c, as in the monodisperse scheme).
    """
    loosest = (lim - cs).max(axis=0)
    return np.maximum(lim - cs, np.minimum(loosest, 0.0))


def _to_u_all(cs):
    """Face means of every species at all u faces (walls: the wall cell's value)."""
    pad = np.concatenate([cs[:, :1, :], cs, cs[:, -1:, :]], axis=1)
    return 0.5 * (pad[:, 1:, :] + pad[:, :-1, :])


def _to_v_all(cs):
    """Face means of every species at all v faces (walls: the wall cell's value)."""
    pad = np.concatenate([cs[:, :, :1], cs, cs[:, :, -1:]], axis=2)
    return 0.5 * (pad[:, :, 1:] + pad[:, :, :-1])


def _species_weights(c_lo, c_hi, packed_lo, packed_hi, x_lo, x_hi, vel, c_ref):
    """Donor weights of a species at each face as seen by its low- and high-index cells.

    As the monodisperse weights (:func:`femgran.fv.solver._side_weights`), with the packed
    receiving cell's weight 1 replaced by the species' share of it, and a barrier's weight at a
    still face that of inflow (:func:`barrier_weight`).
    """
    forward = vel >= 0.0
    c_up = np.where(forward, c_lo, c_hi) / c_ref
    w_lo = np.where(forward, c_up, np.maximum(c_up, packed_lo * x_lo))
    w_hi = np.where(forward, np.maximum(c_up, packed_hi * x_hi), c_up)
    speed = np.abs(vel)
    return (barrier_weight(w_lo, c_lo / c_ref, c_hi / c_ref, packed_lo * x_lo, packed_lo, speed),
            barrier_weight(w_hi, c_hi / c_ref, c_lo / c_ref, packed_hi * x_hi, packed_hi, speed))


def barrier_weight(w, c_self, c_other, share, packed, speed, xp: XP = NP):
    """A cell's donor weight in a species' packing row, inflow where it is a barrier at rest.

    A barrier is a cell packed for the species that holds none of it (at most EMPTY c*, and
    less than PACKED times the weight it gives the species' inflow, max(c_other, share)): a
    packed cell of other species, as kinetic sieving holds large grains out of packed fines.
    Unlike the monodisperse weights, whose two orientations differ by at most 1 − PACKED in a
    packed cell, a barrier's row sees an inflowing face with that weight and an outflowing one
    with its content, zero. An active barrier leaves its face at rest up to round-off (1e-16
    m/s, either sign); with the donor from that sign the next iteration's barrier row lost the
    face, its pressure fell to 0 and the large grains came through at 0.2–0.7 m/s, a cycle over
    the fines' top rows (A1.6 in k–ε air, a = 3, 2 cm, Δt = 2.5 ms, to 0.5 s: 48 of 200 steps
    unconverged at 50 iterations, velocity changes of 0.19–0.70 m/s from 0.32 s on, 351 s). At
    a still face (``speed`` <= :data:`STILL`) a barrier therefore weighs the face as inflow: 6
    of 200 unconverged, the largest change 1.7 cm/s, 177 s; dry A1.6 to 0.5 s 4 of 200 against
    7 (the README's commands). The pressure it holds is the same either way while the face is
    at rest (its term in every row is ω u = 0); split species are never barriers (their packed
    cells hold their share), so they keep the monodisperse weights.

    Args:
        w: the weight from the face's sign (:func:`_species_weights`).
        c_self: the species' fraction in this cell (× 1/c*).
        c_other: the species' fraction in the cell across the face (× 1/c*).
        share: the weight of inflow into this cell when packed (packed × arrival share).
        packed: 1 where the cell counts as packed for the species, else 0.
        speed: |u| of the species at the face (m/s).
        xp: :data:`~femgran.closures.xp.NP` or :data:`~femgran.closures.xp.UFL`.
    """
    inflow = xp.maximum(c_other, share)
    barrier = xp.and_(xp.and_(xp.le(speed, STILL), xp.gt(packed, 0.5)),
                      xp.and_(xp.le(c_self, EMPTY), xp.lt(c_self, PACKED * inflow)))
    return xp.where(barrier, inflow, w)
