r"""N solid species in the FEniCSx backend, dry or with buoyancy (thesis §2.3–2.4, 2.47–2.54).

The FV backend's N-species scheme (:mod:`femgran.fv.species`) on RTCF1 / DQ0, as
:mod:`femgran.fem.solver` is its monodisperse scheme: every species α has its own volume
fraction cα (DQ0), velocity Uα (RTCF1 normal fluxes) and packing pressure pα (one component of
a DQ0 vector with N components). Per species the step is the monodisperse one — lumped facet
mass Mα = max(γα c̄α, floor) ΔV/|e|² (the floor shared like the mass, so identical species
keep proportional masses), the upwind momentum predictor with the species' own mass fluxes and
gravity (buoyancy reduced), Coulomb shear as the projection of :mod:`femgran.fem.friction`
loaded by the species' own pressure (or its overburden), and donor-cell transport. The
pressures enter through the packing pressure and the normal part of the solid–solid force
(2.38), −c0 ∇pα − cα ∇P with c0 = 1 − Σβ cβ and P = Σβ pβ:

    Uα = Ûα + Dα (c0,e Bᵀpα + c̄α,e BᵀP),   Dα = Δt/Mα,

with c0,e and c̄α,e the facet means. The packing switch (2.28) with the species limits c*α of
eqs. 2.51–2.54 is one joint bounded VI on all species' pressures (the DQ0 vector with N
components, one SNES ``vinewtonrsls``, :class:`~femgran.fem.lcp.BoundedVI`):

    pα >= 0  ⊥  (Δt/(|K| Xα)) [Xα δα |K|/(c Δt) + Σ_e ωα,K,e Uα,e(p1, …, pN)] >= 0,

with ωα the donor weights of the species' own transport (c_up,α/c, or the species' share Xα
of a packed receiving cell), Xα the species' share of the solids arriving in the cell (its
content plus its inflow for the last iterate), and δα the held deficit (a species beyond its
limit while another may still fill the cell is held: δα = 0). Rows are scaled by 1/Xα as the
FV's, so that for identical species each row is the monodisperse row and pα = Xα P with the
monodisperse P solves it: the split invariance of thesis §5.2.1 holds by construction. The
closures are :mod:`femgran.closures.packing`'s; :func:`species_limits` and
:func:`held_deficit` are the FV's rules on the owned cells.

The Coulomb part of the solid–solid force (2.38, tan φβα on the relative shear of two
species) is the FV's: bounded equal-and-opposite impulses on the relative link velocities of
every pair, solved with the species' own shear by the FV's Gauss–Seidel sweeps
(:mod:`femgran.fem.interspecies`); it vanishes where the species move alike (split species).

In a moving fluid (``physics.fluid = "laminar" | "k-epsilon"``) the step is
:mod:`femgran.fem.species_fluid`'s (the FV's :mod:`femgran.fv.species_fluid`): per-species
drag and buoyancy, the fluid momentum and the mixture constraint solved with the species'
pressures; the weights of the grains (overburden, bed-link load, potential energy) are then
reduced by γ0/γα, as the FV's.

Not modelled here (:func:`femgran.fem.solver.check_supported` refuses them): the collisional
stress and the tensor form's viscous step.
"""

from __future__ import annotations

import math
import time

import dolfinx.fem.petsc
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from femgran.closures.packing import (
    large_fraction,
    mixture_packing,
    monodisperse_packing_limits,
    peak_mixture_packing,
    sieving_factor,
    small_packing_limit,
)
from femgran.closures.xp import UFL
from femgran.fem import solver as fem_solver
from femgran.fem import terms
from femgran.fem.friction import LinkFriction
from femgran.fem.interspecies import JointFriction
from femgran.fem.lcp import BoundedVI, VIResult
from femgran.fem.mesh import channel_coordinates, rotation_matrix
from femgran.fem.solver import (
    FRICTION_TOL,
    MAX_ITERATIONS,
    MOVING,
    MOVING_FLUIDS,
    TOL_VELOCITY,
    FEMSolver,
    SubSolveFailed,
    _options,
    check_supported,
)
from femgran.fv.interspecies import pair_tangents
from femgran.fv.solver import (
    BOUNDS_TOL,
    EMPTY,
    MASS_FLOOR,
    PACKED,
    PACKING_TOL,
    SolverDiverged,
    StepInfo,
    check_energy,
)
from femgran.fv.species import barrier_weight, held_out, kept, pressureless
from femgran.initial import effective_species, initial_fractions
from femgran.meshing import channel_spec, structured_counts
from femgran.scene import Scene

__all__ = ["FEMMixture", "held_deficit", "species_limits"]

#: A species' facet content below this (relative to c) counts as absent (the FV's value).
ABSENT = 1.0e-12
#: Smallest share of the facet mass floor a species gets where it is (almost) absent (the
#: FV's value): keeps the friction operator C M⁻¹ Cᵀ conditioned.
FLOOR_SHARE = 1.0e-2
#: Smallest arrival share Xα a row is divided by.
SHARE_FLOOR = 1.0e-12


def species_limits(cs: np.ndarray, diameters, loose_packing: float, sigma: float):
    """Packing limits c*α (-) of every species and the mixture's peak packing, per cell.

    Identical sizes: c*α = c − Σ_{β≠α} cβ (2.51 for N species). Two sizes (small first):
    c1* of eq. 2.54 (Apollonian sifting below d1/d2 = 0.155) and c2* = η c* − c1 (2.52–2.53)
    with c* of eq. 2.50 and η of eq. 2.53.

    Args:
        cs: volume fractions, shape (N, ncells) (-).
        diameters: the N grain diameters (m).
        loose_packing: loose packing c of the monosized grains (-).
        sigma: kinetic-sieving constant σ of eq. 2.53 (-).

    Returns:
        (limits of shape (N, ncells), the peak mixture packing over compositions (-)).
    """
    c = loose_packing
    if len(set(diameters)) == 1:
        return np.array(monodisperse_packing_limits(list(cs), c)), c
    c1, c2 = cs
    ratio = diameters[0] / diameters[1]
    c_mix = mixture_packing(ratio, large_fraction(c1, c2), c)
    eta = sieving_factor(c1, c2, ratio, sigma)
    lim = np.array([small_packing_limit(c1, c2, ratio, c), eta * c_mix - c1])
    return lim, float(peak_mixture_packing(ratio, c))


def held_deficit(lim: np.ndarray, cs: np.ndarray) -> np.ndarray:
    """Deficit c*α − cα of every species, negative only by the mixture's own overfill (-).

    A species beyond its limit while another may still fill the cell is held (deficit 0);
    only when every species is beyond its limit is the least excess pushed back (for
    identical species Σ cβ − c, the monodisperse overfill).
    """
    loosest = (lim - cs).max(axis=0)
    return np.maximum(lim - cs, np.minimum(loosest, 0.0))


def species_side_weights(c, u_dir, n, c_ref: float, packed_share, packed):
    """Donor weights of a species on each facet as seen by its + and − cells (UFL).

    :func:`femgran.fem.terms.side_weights` with the packed receiving cell's weight 1
    replaced by the species' share Xα of it (``packed_share`` = Xα where the species counts
    as packed, else 0; ``packed`` 1 there, else 0; DQ0 functions), and a barrier's weight at a
    still facet that of inflow (the FV's :func:`femgran.fv.species.barrier_weight`).
    """
    un = ufl.dot(u_dir("+"), n("+"))
    return species_donor_weights(un, abs(un), c("+") / c_ref, c("-") / c_ref,
                                 packed_share("+"), packed_share("-"), packed("+"), packed("-"))


def species_donor_weights(un, speed, cp, cm, share_plus, share_minus, packed_plus, packed_minus,
                          xp=UFL):
    """:func:`species_side_weights` for UFL expressions or facet arrays (``xp``).

    :func:`femgran.fem.terms.donor_weights` from the sign of ``un``, then each side's
    :func:`femgran.fv.species.barrier_weight` with the facet's ``speed`` |u·n| (m/s).
    """
    wp, wm = terms.donor_weights(un, cp, cm, share_plus, share_minus, xp)
    return (barrier_weight(wp, cp, cm, share_plus, packed_plus, speed, xp),
            barrier_weight(wm, cm, cp, share_minus, packed_minus, speed, xp))


def donor_inflow(c, u, q, n, m):
    """Donor-cell inflow of c into each cell, Σ_e max(inflow, 0) c_up (m²/s) (UFL form)."""
    un = ufl.dot(u("+"), n("+"))  # from + to −
    c_up = ufl.conditional(ufl.ge(un, 0.0), c("+"), c("-"))
    return (ufl.max_value(un, 0.0) * q("-") + ufl.max_value(-un, 0.0) * q("+")) * c_up * m.dS


def _species_params(scene: Scene, sp) -> dict:
    """Density, gravity (buoyancy-reduced), weight and friction coefficients of a species."""
    alpha = math.radians(scene.geometry.gravity_angle)
    g = scene.physics.gravity
    buoy = scene.fluid.density / sp.density if scene.physics.fluid == "buoyancy" else 0.0
    gx = g * math.sin(alpha) * (1.0 - buoy)
    gy = -g * math.cos(alpha) * (1.0 - buoy)
    # the grains' weight (overburden, bed-link load, potential energy): reduced in a moving
    # fluid, whose pressure carries γ0 g (the FV's weight_g)
    red = 1.0 - scene.fluid.density / sp.density if scene.physics.fluid in MOVING_FLUIDS else 1.0
    fr = scene.physics.friction
    phi_w = scene.boundary.wall_friction_angle
    phi_w = sp.friction_angle if phi_w is None else phi_w
    if not fr or scene.boundary.solid_wall == "free-slip":
        tan_w = 0.0
    else:
        tan_w = math.tan(math.radians(phi_w))
    return {"gamma": sp.density, "gx": gx, "gy": gy, "weight_gx": gx * red,
            "weight_gy": gy * red,
            "tan_phi": math.tan(math.radians(sp.friction_angle)) if fr else 0.0,
            "tan_phi_wall": tan_w}


class FEMMixture(FEMSolver):
    """The RTCF1/DQ0 scheme for N >= 2 solid species, dry or in a fluid (module docs).

    :class:`FEMSolver` hands over to this class when the scene has several (or split)
    species. Attributes of :class:`FEMSolver` hold mixture totals here: c = Σ cα, p = Σ pα,
    u the mass-weighted mixture flux (output and the shared diagnostics).

    Attributes:
        species: the simulated species (:func:`femgran.initial.effective_species`).
        cs: volume fraction of every species (DQ0 functions).
        us: velocity of every species (RTCF1 normal fluxes, m²/s).
        p_species: the packing pressures (Pa), a DQ0 vector with one component per species.
    """

    #: what a checkpoint holds: every species' dof values and friction impulses (of the
    #: solid–solid pairs too); the facet sides and mixture totals follow (:meth:`_restored`)
    STATE = ("cs", "us", "p_species", "_lams", "_mus", "t", "n", "dt", "_energy_low", "fluid")

    #: the mixtures assemble their transport operators from the UFL forms: from facet arrays
    #: (equal to 4e-16) the split-species test's corner pressure near arrest, which jumps by 20 %
    #: from step to step, differed from the monodisperse run's by 2.5e-5 of its peak at F = 0.25
    #: against the test's 1e-5 (7e-7 with UFL; a 1-ulp change of the UFL path's mass fluxes moved
    #: it by up to 1.3e-5 per step): that bound sits at the round-off sensitivity, not decided here
    FACET_TRANSPORT = False

    def __init__(self, scene: Scene, comm: MPI.Comm = MPI.COMM_WORLD):
        check_supported(scene)
        self.scene = scene
        self.comm = comm
        self.dt = scene.numerics.fem.dt
        self.species = effective_species(scene)
        n = self.n_species = len(self.species)
        self._params = [_species_params(scene, sp) for sp in self.species]
        self._diameters = [sp.diameter for sp in self.species]
        self._sigma = scene.physics.sieving_sigma
        self.c_star = self.species[0].packing  # c of eq. 2.50 (check_supported: one value)
        # the base's single-species forms (mass, potential energy) are not used; the species'
        # own quantities replace them
        first = self._params[0]
        self.gamma, self.gx, self.gy = first["gamma"], first["gx"], first["gy"]
        self.weight_gx, self.weight_gy = first["weight_gx"], first["weight_gy"]
        self.t, self.n = 0.0, 0
        self.frame = rotation_matrix(scene.geometry.rotation)
        self.spec = channel_spec(scene)
        # the solver module's (one seam)
        meshdata = fem_solver.channel_mesh(self.spec, comm, scene.geometry.rotation)
        self.mesh = msh = meshdata.mesh
        self.V = fem.functionspace(msh, ("RTCF", 1))
        self.Q = fem.functionspace(msh, ("DQ", 0))
        W = fem.functionspace(msh, ("DQ", 0, (2,)))
        P1 = fem.functionspace(msh, ("Q", 1, (2,)))
        self.Qn = fem.functionspace(msh, ("DQ", 0, (n,)))
        self._nv = self.V.dofmap.index_map.size_local
        self._nq = self.Q.dofmap.index_map.size_local
        self._build_state(W, P1)
        self._build_forms()
        self._build_geometry()
        self._build_solvers()
        self._build_overburden()
        self.friction = self.viscous = self.fluid = None
        self.tan_phi = max(p["tan_phi"] for p in self._params)
        self.tan_phi_wall = max(p["tan_phi_wall"] for p in self._params)
        self._build_species(meshdata.facet_tags)
        if scene.physics.fluid in MOVING_FLUIDS:  # femgran.fem.species_fluid
            from femgran.fem.species_fluid import MixtureFluid

            self._fluid_joint = None  # the species' own shear, coupled through the fluid
            if self.joint is None and any(self.frictions):
                self._fluid_joint = JointFriction(self.frictions, [], None,
                                                  self.length[: self._nv],
                                                  self._horizontal, self.comm)
            self.fluid = MixtureFluid(self)
        self._reference_state()

    # ------------------------------------------------------------------------------------------
    # set-up
    def _build_species(self, facet_tags) -> None:
        V, Q, n = self.V, self.Q, self.n_species
        names = self.species_names()
        xc = channel_coordinates(self.x_centre.x.array.reshape(-1, 2), self.frame)
        fr = initial_fractions(self.scene, *xc.T)
        self.cs = []
        for name, c0 in zip(names, fr):
            c = fem.Function(Q, name=f"c_{name}")
            c.x.array[:] = c0
            self.cs.append(c)
        self.us = [fem.Function(V, name=f"u_flux_{name}") for name in names]
        self._uks = [fem.Function(V) for _ in range(n)]  # last iterate: donor directions
        self._uhats = [fem.Function(V) for _ in range(n)]  # the VI's predicted velocities
        self._k_own = [fem.Function(V) for _ in range(n)]  # Dα c0 per facet
        self._k_cross = [fem.Function(V) for _ in range(n)]  # Dα c̄α per facet
        self._packed_share = [fem.Function(Q) for _ in range(n)]
        self._packed = [fem.Function(Q) for _ in range(n)]  # 1 where packed for the species
        self._row_scale = [fem.Function(Q) for _ in range(n)]  # Δt/(|K| Xα)
        self._room = [fem.Function(Q) for _ in range(n)]  # δα/c (scaled by 1/Xα)
        self.p_species = fem.Function(self.Qn, name="p_species")
        self.c.x.array[:] = sum(c.x.array for c in self.cs)
        # the gravity of each species, ∫_e gα·n ds (gα in the lab frame of geometry.rotation)
        self._gravity = [self._flux_of(self.lab((p["gx"], p["gy"]))) for p in self._params]
        # the channel's horizontal velocity dofs: the facets across its x axis (flux of its e_x
        # through them larger than of its e_y; walls included)
        across = []
        for e in ((1.0, 0.0), (0.0, 1.0)):
            g = fem.Function(V)
            vx, vy = self.lab(e)
            g.interpolate(lambda x, vx=vx, vy=vy: np.vstack([np.full_like(x[0], vx),
                                                              np.full_like(x[0], vy)]))
            across.append(np.abs(g.x.array[: self._nv]))
        horizontal = self._horizontal = across[0] > across[1]
        # forms, compiled once
        m, nrm = self.m, ufl.FacetNormal(self.mesh)
        q = ufl.TestFunction(Q)
        self.f_outflow_s = [fem.form(terms.donor_outflow(c, u, q, nrm, m))
                            for c, u in zip(self.cs, self.us)]
        self.f_inflow_s = [fem.form(donor_inflow(c, u, q, nrm, m))
                           for c, u in zip(self.cs, self._uks)]
        P, T = ufl.TrialFunction(self.Qn), ufl.TestFunction(self.Qn)
        jumps = [P[b]("+") - P[b]("-") for b in range(n)]
        total_jump = sum(jumps)
        op, rhs = 0, 0
        for a in range(n):
            wp, wm = species_side_weights(self.cs[a], self._uks[a], nrm, self.c_star,
                                          self._packed_share[a], self._packed[a])
            sc = self._row_scale[a]
            rows = wp * sc("+") * T[a]("+") - wm * sc("-") * T[a]("-")
            k_own = abs(ufl.dot(self._k_own[a]("+"), nrm("+")))
            k_cross = abs(ufl.dot(self._k_cross[a]("+"), nrm("+")))
            op = op + rows * (k_own * jumps[a] + k_cross * total_jump) * m.dS
            rhs = (rhs + self._room[a] / self.vol * T[a] * m.dx
                   + ufl.dot(self._uhats[a]("+"), nrm("+")) * rows * m.dS)
        self.f_joint = fem.form(op)
        self.f_joint_rhs = fem.form(rhs)
        self.L_joint = dolfinx.fem.petsc.create_matrix(self.f_joint)
        prefix, opts = _options(self.scene, "packing")
        self.vi_joint = BoundedVI(self.L_joint, prefix, opts, tol=PACKING_TOL, cached=True)
        # per-species friction projection (thesis component form, own tan φα)
        self.frictions = []
        prefix, opts = _options(self.scene, "friction")
        for p in self._params:
            if p["tan_phi"] > 0 or p["tan_phi_wall"] > 0:
                self.frictions.append(LinkFriction(
                    self._P1, V, self.bc, m, facet_tags, p["tan_phi"], p["tan_phi_wall"],
                    prefix, opts, tol=FRICTION_TOL * TOL_VELOCITY, frame=self.frame))
            else:
                self.frictions.append(None)
        # the Coulomb part of the solid–solid force (2.38): pairs with tan φαβ > 0
        pairs = pair_tangents([p["tan_phi"] for p in self._params])
        self.joint = None
        if pairs:
            self.joint = JointFriction(
                self.frictions, pairs,
                lambda tan: LinkFriction(self._P1, V, self.bc, m, facet_tags, tan, 0.0, prefix,
                                         opts, tol=FRICTION_TOL * TOL_VELOCITY,
                                         frame=self.frame),
                self.length[: self._nv], horizontal, self.comm)
        self._mus = [None] * len(pairs)
        self._u_fric = fem.Function(V)
        self._lams = [None] * n
        self._sides = [self._sides_of(c) for c in self.cs]

    def _reference_state(self) -> None:
        self._ke0 = self.kinetic_energy()
        self._pe0 = self.potential_energy() + self._ke0
        self._energy_low = self._pe0  # the energy check's lowest E (a new start)
        self.masses0 = self.masses()
        self.mass0 = sum(self.masses0)
        weight = sum(abs(p["weight_gy"]) * mm for p, mm in zip(self._params, self.masses0))
        self._energy_scale = weight * self.scene.h0 + self._ke0
        gamma = max(p["gamma"] for p in self._params)
        self._cell_mass = gamma * self.c_star * self._max(self.vol.x.array[: self._nq])

    def set_fractions(self, fraction) -> None:
        """Replace every species' volume fraction by ``fraction(x, y)`` at the cell centres.

        ``fraction`` returns one row per species (shape (N, points)); the facet sides, the
        mixture totals and the mass and energy references of the checks are taken anew.
        """
        for a, c in enumerate(self.cs):
            c.interpolate(lambda x, a=a: np.asarray(fraction(x[0], x[1]), dtype=float)[a])
        self._sides = [self._sides_of(c) for c in self.cs]
        self._sync()
        self._reference_state()

    def _sides_of(self, c) -> tuple[np.ndarray, np.ndarray]:
        """Fractions of a DQ0 field in the cells each facet's positive direction leaves/enters."""
        out = []
        for cells in self._sides_cells:
            w = self._work_v.x
            w.array[: self._nv] = c.x.array[cells]
            w.scatter_forward()
            out.append(w.array.copy())
        return out[0], out[1]

    # ------------------------------------------------------------------------------------------
    def _save(self):
        """The state a step changes (Courant halving, :meth:`FEMSolver.step`)."""
        fluid = self.fluid._save() if self.fluid is not None else None
        return ([c.x.array.copy() for c in self.cs], [u.x.array.copy() for u in self.us],
                self.p_species.x.array.copy(), self._sides, list(self._lams), self.t, self.n,
                list(self._mus), fluid)

    def _restored(self) -> None:
        self._sides = [self._sides_of(c) for c in self.cs]
        self._sync()
        self._set_dt(self.dt)

    def _restore(self, state) -> None:
        cs, us, p, self._sides, lams, self.t, self.n, mus, fluid = state
        self._mus = list(mus)
        if fluid is not None:
            self.fluid._restore(fluid)
        for c, arr in zip(self.cs, cs):
            c.x.array[:] = arr
        for u, arr in zip(self.us, us):
            u.x.array[:] = arr
        self.p_species.x.array[:] = p
        self._lams = lams
        self._sync()

    def start_courant(self, dt: float) -> float:
        """The largest outflow Courant number at ``dt`` of any species' starting velocities."""
        return max(self._courant_number(u.x.array, c.x.array, dt)[0]
                   for c, u in zip(self.cs, self.us))

    def _single_step(self) -> StepInfo:
        """One step of the current Δt; raises :class:`SolverDiverged` on failure."""
        if self.fluid is not None:  # a moving fluid: femgran.fem.species_fluid
            return self.fluid.step()
        info = StepInfo()
        tim = info.timings
        n, nq, nv, dt = self.n_species, self._nq, self._nv, self.dt
        t0 = time.perf_counter()
        sides = self._sides  # of the old fractions
        cbar = [0.5 * (s0 + s1) for s0, s1 in sides]
        total = sum(cbar)
        c0 = 1.0 - total  # void fraction at the facets
        U0 = []
        masses = self._species_masses(cbar)
        # facets that keep each species' velocity at the transport (kept), and those where it is
        # a trace in a dense mixture (held out): there its velocity is zero and takes no
        # pressure correction (the FV's rules)
        live = [kept(cbar[a], total, self.c_star) for a in range(n)]
        move = [~held_out(cbar[a], total, self.c_star) for a in range(n)]
        for a, par in enumerate(self._params):
            mass = masses[a]
            U = self.us[a].x.array
            self.G.x.array[:] = par["gamma"] * self._upwind(sides[a], U) * U
            self.g_centre.interpolate(self.G)
            self.g_vertex.x.array[:] = self._assemble(self.f_g_vertex) / self._lumped_p1
            self._predict(mass, U, self._gravity[a])
            U0.append(np.where(move[a], self.u_hat.x.array, 0.0))
            d = np.where(move[a], self.inner * dt / mass, 0.0)
            self._k_own[a].x.array[:] = d * c0
            self._k_cross[a].x.array[:] = d * cbar[a]
        t1 = time.perf_counter()
        tim["predictor"] = t1 - t0
        uk = [u.x.array.copy() for u in self.us]
        pk = self.p_species.x.array[: nq * n].reshape(nq, n).copy()
        c_old = [c.x.array[:nq].copy() for c in self.cs]
        half_weight = [0.5 * par["gamma"] * c * (-par["weight_gy"]) * self._dy
                       for par, c in zip(self._params, c_old)]
        p_load = [self._species_load(a, pk[:, a], c_old[a]) for a in range(n)]
        minv = [(self.inner / mass)[:nv] for mass in masses]
        for a, fr in enumerate(self.frictions):
            if fr is not None:
                fr.set_masses(minv[a])
        if self.joint is not None:
            self.joint.set_masses(minv)
        lams, mus = list(self._lams), list(self._mus)
        tim["friction"] = 0.0
        for k in range(1, MAX_ITERATIONS + 1):
            bt_total = self._bt(pk.sum(axis=1))
            for a in range(n):
                self._uks[a].x.array[:] = uk[a]
            if self.joint is not None:  # own shear and interaction of all species (2.38)
                tf = time.perf_counter()
                lams, mus, its = self._joint_friction(U0, pk, bt_total, p_load, half_weight,
                                                      c_old, lams, mus, move)
                info.friction_iterations += its
                tim["friction"] += time.perf_counter() - tf
            for a in range(n if self.joint is None else 0):
                us = U0[a]
                fr = self.frictions[a]
                if fr is not None:
                    tf = time.perf_counter()
                    gp = self._response(a, self._bt(pk[:, a]), bt_total)
                    self._u_fric.x.array[:] = U0[a] + gp
                    lams[a], res = fr.project(self._u_fric.x.petsc_vec,
                                              fr.link_load(p_load[a], half_weight[a]), dt,
                                              lams[a])
                    if not res.converged:
                        raise SubSolveFailed(
                            f"friction projection of species {self.species[a].name} not"
                            f" converged: natural residual {res.error:.2e} m/s after"
                            f" {res.iterations} SNES VI iterations (reason {res.reason})",
                            self.t, self.n, f"friction[{self.species[a].name}]")
                    self._u_fric.x.scatter_forward()
                    # a friction impulse moves no facet that holds the species out (reset)
                    us = np.where(move[a], self._u_fric.x.array, 0.0) - gp
                    info.friction_iterations += res.iterations
                    tim["friction"] += time.perf_counter() - tf
                self._uhats[a].x.array[:] = us
            pk, lcp_it = self._joint_packing(pk, c_old)
            info.lcp_iterations += lcp_it
            bt_total = self._bt(pk.sum(axis=1))
            change = 0.0
            for a in range(n):
                un = self._uhats[a].x.array + self._response(a, self._bt(pk[:, a]), bt_total)
                moving = (self._upwind(sides[a], un) > EMPTY * self.c_star)[:nv]
                change = max(change, self._max((np.abs(un - uk[a]) / self.length)[:nv][moving]))
                uk[a] = un
                p_load[a] = self._species_load(a, pk[:, a], c_old[a])
            info.iterations, info.velocity_change = k, change
            if change < TOL_VELOCITY and k > 1:
                break
        else:
            info.converged = False
        t2 = time.perf_counter()
        tim["pressure"] = t2 - t1 - tim["friction"]
        # (viii) donor-cell transport of every species with its corrected velocities
        old = ([c.x.array.copy() for c in self.cs], [u.x.array.copy() for u in self.us],
               self.p_species.x.array.copy(), self._sides)
        for a in range(n):
            self.us[a].x.array[:] = np.where(live[a], uk[a], 0.0)
        for a in range(n):
            self._courant(self.us[a].x.array, old[0][a])
        for a in range(n):
            outflow = self._assemble(self.f_outflow_s[a])
            self.cs[a].x.array[:] = self.cs[a].x.array - dt * outflow / self.vol.x.array
        self.p_species.x.array[: nq * n] = pk.ravel()
        self.p_species.x.scatter_forward()
        self._sides = [self._sides_of(c) for c in self.cs]
        self._sync()
        t3 = time.perf_counter()
        tim["transport"] = t3 - t2
        self.t += dt
        self.n += 1
        try:
            self._check()
        except SolverDiverged:
            for c, arr in zip(self.cs, old[0]):
                c.x.array[:] = arr
            for u, arr in zip(self.us, old[1]):
                u.x.array[:] = arr
            self.p_species.x.array[:] = old[2]
            self._sides = old[3]
            self._sync()
            raise
        self._lams, self._mus = lams, mus
        tim["checks"] = time.perf_counter() - t3
        return info

    # -- sub-steps --------------------------------------------------------------------------------
    def _species_masses(self, cbar) -> list[np.ndarray]:
        """Lumped facet mass of every species, max(γα c̄α, floor) ΔV_e/|e|² (1 on walls).

        The floor MASS_FLOOR γα c is shared like the mass (the species' share of c̄, at least
        FLOOR_SHARE), so identical species keep proportional masses.
        """
        total = sum(cbar)
        masses = []
        for a, par in enumerate(self._params):
            share = cbar[a] / np.where(total > 0, total, 1.0)
            floor = MASS_FLOOR * par["gamma"] * self.c_star * np.maximum(share, FLOOR_SHARE)
            rho = np.maximum(par["gamma"] * cbar[a], floor)
            masses.append(np.where(self.inner > 0, rho * self.mass_geometric, 1.0))
        return masses

    def _response(self, a: int, bt_own: np.ndarray, bt_total: np.ndarray) -> np.ndarray:
        """Pressure correction of species a, Dα (c0 Bᵀpα + c̄α BᵀP) (2.38), local array."""
        return self._k_own[a].x.array * bt_own + self._k_cross[a].x.array * bt_total

    def _joint_friction(self, U0, pk, bt_total, p_load, half_weight, c_old, lams, mus, move):
        """Own shear and interaction impulses of all species (:mod:`femgran.fem.interspecies`).

        Sets the predicted velocities of the packing VI (``_uhats``; zero on the facets that
        hold a species out, ``move`` false) and returns the own and the pair impulses and the VI
        iterations.
        """
        n, nv, dt = self.n_species, self._nv, self.dt
        gps = [self._response(a, self._bt(pk[:, a]), bt_total) for a in range(n)]
        own_loads = [None if fr is None else fr.link_load(p_load[a], half_weight[a])
                     for a, fr in enumerate(self.frictions)]
        pair_loads = self.joint.pair_loads(c_old, [pk[:, a] for a in range(n)])
        vel = [(U0[a] + gps[a])[:nv] for a in range(n)]
        changes, lams, mus, its, _ = self.joint.solve(vel, own_loads, pair_loads, dt, lams, mus,
                                                      self._friction_checked)
        w = self._u_fric.x
        for a in range(n):
            w.array[:nv] = vel[a] + changes[a]
            w.scatter_forward()
            self._uhats[a].x.array[:] = np.where(move[a], w.array, 0.0) - gps[a]
        return lams, mus, its

    def _friction_checked(self, res: VIResult, what: str) -> None:
        """Raise :class:`SolverDiverged` for a friction VI of the joint solve not converged."""
        if res.converged:
            return
        names = "/".join(self.species[int(a)].name for a in what.split("/"))
        kind = "interaction" if "/" in what else "own shear"
        raise SubSolveFailed(
            f"friction projection ({kind}) of {names} not converged: natural residual"
            f" {res.error:.2e} m/s after {res.iterations} SNES VI iterations (reason"
            f" {res.reason})", self.t, self.n, f"friction[{names}]")

    def _species_load(self, a: int, p_owned, c_owned) -> np.ndarray:
        """Friction pressure of species a: pα, or its overburden where larger (Pa)."""
        par = self._params[a]
        return np.maximum(p_owned,
                          self._overburden(par["gamma"] * c_owned * (-par["weight_gy"])))

    def _joint_packing(self, pk: np.ndarray, c_old) -> tuple[np.ndarray, int]:
        """(vi) the joint packing VI of all species for the current iterate (module docs)."""
        self._packing_coefficients(c_old)
        # no pressure of a trace in a dilute mixture (the FV's rule): cell-major, as pk
        held = pressureless(np.array(c_old), self._arrive, self.c_star).T.ravel()
        return self._joint_packing_solve(pk, self.L_joint, held)

    def _packing_coefficients(self, c_old) -> None:
        """Arrival shares Xα, packed shares, row scales and held deficits of the packing rows.

        From the step's old fractions and the last iterate's directions (``_uks``); read by the
        packing rows of :meth:`_joint_packing` and of :mod:`femgran.fem.species_fluid`.
        """
        n, nq = self.n_species, self._nq
        vol = self.vol.x.array[:nq]
        cs = np.array(c_old)
        # the species' share of the solids arriving in each cell (content plus inflow)
        arrive = np.array([c + self.dt * self._assemble(f)[:nq] / vol
                           for c, f in zip(c_old, self.f_inflow_s)])
        self._arrive = arrive  # read by the dry step's rows (pressureless)
        tot = arrive.sum(axis=0)
        # a cell receiving only round-off of solids (e.g. 1e-36, where split species' fluxes
        # differ in the last bit) counts as empty: a share computed from round-off can be 0 and
        # make the cell incompressible for a species beside a donor of it
        some = tot > ABSENT * self.c_star
        share = np.where(some, arrive / np.where(some, tot, 1.0), 1.0 / n)
        lim, _ = species_limits(cs, self._diameters, self.c_star, self._sigma)
        deficit = share * held_deficit(lim, cs) / self.c_star
        div = np.maximum(share, SHARE_FLOOR)
        for a in range(n):
            packed = deficit[a] <= (1.0 - PACKED) * share[a]
            for f, values in ((self._packed_share[a], np.where(packed, share[a], 0.0)),
                              (self._packed[a], packed.astype(float)),
                              (self._row_scale[a], self.dt / (vol * div[a])),
                              (self._room[a], deficit[a] / div[a])):
                f.x.array[:nq] = values
                f.x.scatter_forward()

    def _joint_packing_solve(self, pk, L, held=None):
        """Assemble and solve the joint packing VI with the coefficients set.

        ``held``: rows held at p = 0 besides those without donor weights (cell-major, as pk).
        """
        n, nq = self.n_species, self._nq
        L.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(L, self.f_joint)
        L.assemble()
        q = dolfinx.fem.assemble_vector(self.f_joint_rhs)
        q.scatter_reverse(dolfinx.la.InsertMode.add)
        diag = L.getDiagonal().getArray(readonly=True)
        dmax = self._max(diag)
        # rows without donor weights cannot carry pressure (an absent species): held at p = 0,
        # with F = 1 > 0 there, which keeps them out of SNES VI's reduced (inactive) set
        candidates = diag > 1.0e-12 * dmax
        if held is not None:
            candidates &= ~held
        self.vi_joint.q.setArray(np.where(candidates, q.array[: nq * n], 1.0))
        x = np.where(candidates, pk.ravel(), 0.0)
        res = self.vi_joint.solve(x, np.zeros_like(x), np.where(candidates, PETSc.INFINITY, 0.0))
        if not res.converged:
            raise SubSolveFailed(
                f"packing complementarity of the species not reached: error {res.error:.2e}"
                f" after {res.iterations} SNES VI iterations (reason {res.reason})",
                self.t, self.n, "p")
        return x.reshape(nq, n), res.iterations

    def _sync(self) -> None:
        """Mixture totals c, p and the mass-weighted flux u, for output and diagnostics."""
        n, nq = self.n_species, self._nq
        self.c.x.array[:] = sum(c.x.array for c in self.cs)
        self.p.x.array[:nq] = self.p_species.x.array[: nq * n].reshape(nq, n).sum(axis=1)
        self.p.x.scatter_forward()
        w = [p["gamma"] * 0.5 * (s0 + s1) for p, (s0, s1) in zip(self._params, self._sides)]
        tot = sum(w)
        self.u.x.array[:] = sum(wa * u.x.array for wa, u in zip(w, self.us)) / np.where(
            tot > 0, tot, 1.0)

    # -- checks ---------------------------------------------------------------------------------
    def _check(self) -> None:
        nq, nv, n = self._nq, self._nv, self.n_species
        for a, name in enumerate(self.species_names()):
            for field, arr in ((f"c[{name}]", self.cs[a].x.array[:nq]),
                               (f"u[{name}]", self.us[a].x.array[:nv]),
                               (f"p[{name}]", self.p_species.x.array[a: nq * n: n])):
                bad = self.comm.allreduce(int(np.count_nonzero(~np.isfinite(arr))), op=MPI.SUM)
                if bad:
                    raise SolverDiverged(f"{bad} non-finite values", self.t, self.n, field)
            c = self.cs[a].x.array[:nq]
            lo = -self._max(-c, -np.inf)
            if lo < -BOUNDS_TOL * self.c_star:
                raise SolverDiverged(
                    f"negative volume fraction {lo:.3g}", self.t, self.n, f"c[{name}]",
                    self._where(c, np.argmin))
        cs = np.array([c.x.array[:nq] for c in self.cs])
        _, peak = species_limits(cs, self._diameters, self.c_star, self._sigma)
        total = cs.sum(axis=0)
        hi = self._max(total, -np.inf)
        if hi - peak > BOUNDS_TOL * peak:
            raise SolverDiverged(
                f"mixture volume fraction {hi:.4f} above the largest packing c* = {peak:.4g}"
                f" beyond {BOUNDS_TOL:.0%}", self.t, self.n, "c", self._where(total, np.argmax))
        check_energy(self, self._energy_scale, self._cell_mass)

    # ------------------------------------------------------------------------------------------
    # diagnostics (collective)
    def species_names(self) -> list[str]:
        """Names of the simulated species."""
        return [sp.name for sp in self.species]

    def masses(self) -> list[float]:
        """Mass of every species (kg per metre of depth)."""
        nq = self._nq
        vol = self.vol.x.array[:nq]
        return [self._sum(p["gamma"] * c.x.array[:nq] * vol)
                for p, c in zip(self._params, self.cs)]

    def mass(self) -> float:
        """Solid mass of all species (kg per metre of depth)."""
        return float(sum(self.masses()))

    def species_fields(self):
        """Cell-centre x, y (m) and the species' fractions (N, nx, ny) on the structured grid.

        Gathered on every rank (the diagnostics of :mod:`femgran.run` are computed on all).
        """
        counts = structured_counts(self.spec)
        shape = (counts["nx"], counts["ny"])
        idx = (self.bins.index, self._overburden.row)
        out = np.zeros((self.n_species + 2,) + shape)
        for k, arr in enumerate([self._xc[:, 0], self._xc[:, 1]]
                                + [c.x.array[: self._nq] for c in self.cs]):
            np.add.at(out[k], idx, arr)
        total = np.empty_like(out)
        self.comm.Allreduce(out, total, op=MPI.SUM)
        return total[0], total[1], total[2:]

    def kinetic_energy(self) -> float:
        """Kinetic energy of all species, ½ Σα Σ_e γα cα,up ΔV_e Uα,e² (J/m)."""
        nv = self._nv
        ke = 0.0
        for p, s, u in zip(self._params, self._sides, self.us):
            U = u.x.array[:nv]
            c_up = self._upwind(tuple(x[:nv] for x in s), U)
            ke += 0.5 * p["gamma"] * np.sum(c_up * self.mass_geometric[:nv] * U**2)
        ke = self.comm.allreduce(float(ke), op=MPI.SUM)
        if self.fluid is not None:
            ke += self.fluid.kinetic_energy()
        return ke

    def potential_energy(self) -> float:
        """Potential energy −Σα ∫ ρα gα·x dV per metre of depth (J/m), buoyancy-reduced g."""
        nq = self._nq
        x, y = self._xc[:, 0], self._xc[:, 1]
        vol = self.vol.x.array[:nq]
        pe = sum(-np.sum(p["gamma"] * c.x.array[:nq] * (p["weight_gx"] * x + p["weight_gy"] * y)
                         * vol)
                 for p, c in zip(self._params, self.cs))
        return self.comm.allreduce(float(pe), op=MPI.SUM)

    def max_speed(self) -> float:
        """Largest facet speed of any species where it is present (donor c above 1 % of c)."""
        nv = self._nv
        best = 0.0
        for s, u in zip(self._sides, self.us):
            U = u.x.array[:nv]
            c_up = self._upwind(tuple(x[:nv] for x in s), U)
            speed = np.abs(U) / self.length[:nv]
            best = max(best, float(np.max(np.where(c_up > MOVING * self.c_star, speed, 0.0),
                                          initial=0.0)))
        return self.comm.allreduce(best, op=MPI.MAX)

    def overshoot(self) -> float:
        """Largest excess of Σ cα over the loosest species limit, −max_α (c*α − cα)."""
        cs = np.array([c.x.array[: self._nq] for c in self.cs])
        lim, _ = species_limits(cs, self._diameters, self.c_star, self._sigma)
        return self._max(-(lim - cs).max(axis=0), initial=-np.inf)

    def describe(self) -> dict:
        """Run-contract metadata of the discretisation."""
        out = super().describe()
        nv = self.V.dofmap.index_map.size_global
        nq = self.Q.dofmap.index_map.size_global
        out["dofs"] = self.n_species * (nv + 2 * nq)
        out["species"] = self.n_species
        out["friction"] = "projection" if any(self.frictions) else "none"
        if self.fluid is not None:
            out["dofs"] += self.fluid.dofs()
        return out
