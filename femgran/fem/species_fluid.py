r"""A moving ambient fluid with N solid species in the FEM backend (thesis 2.47–2.49, 2.39–2.46).

The FV reference's scheme (:mod:`femgran.fv.species_fluid`, whose docstring states the
equations) on the RTCF1 / DQ0 spaces of :mod:`femgran.fem.species`, built from the pieces of
the monodisperse fluid (:class:`femgran.fem.fluid.FluidPhase`: the fluid's transport and
viscosity forms, k–ε, the reference cell and the hydrostatic start, the joint VI with its MUMPS
fallback) with the 2×2 per-facet coupling made (N+1)×(N+1), fluid first:

(i)    Kβ (2.41–2.43) of every species from the last step's slip at the cell centres (own
       diameter dβ and fraction cβ, void 1 − Σ cβ), the mean of the two cells at a facet;
(ii–iii) the predictors of the fluid and all species as one PETSc MatNest with the arrow-shaped
       drag block [[A0 + M0/Δt + Σ κβ/Δt, −κβ/Δt], [−κβ/Δt, Aβ + Mβ/Δt + κβ/Δt]]
       (κβ = Kβ ΔV Δt/|e|², dof units), the last step's pressures on the right (fluid
       (1 − c̄) Bᵀp0, species c̄β Bᵀp0 + c0 Bᵀpβ + c̄β BᵀP, P = Σ pβ), BiCGStab with the exact
       inverse of every facet's (N+1)×(N+1) diagonal block as a shell PC; the responses of the
       last pressures are then removed with the per-facet R = Δt M⁻¹ B (B the map from the
       pressure differences to the forces above);
(iii)  Coulomb friction of all species (own shear and the interaction part of 2.38) by
       :class:`femgran.fem.interspecies.JointFriction` with the per-facet inverse mass
       matrix M⁻¹ among the species (an impulse on β moves α by M⁻¹[α, β] and the fluid by
       M⁻¹[0, β]); the friction loads follow the pressures for
       :data:`femgran.fv.species_fluid.FREE_LOAD_ITERATIONS` iterations and then stay;
(v–vi) the fluid pressure and all packing pressures as one bounded VI on an (N+1)-component
       DQ0 space: p0 free (zero in the reference cell) with the mixture rows
       Σ_e [(1 − c̄) U0 + Σβ ĉβ Uβ]_e = 0, pβ >= 0 ⊥ the species' packing rows of
       :class:`femgran.fem.species.FEMMixture` (limits 2.50–2.54, rows scaled by 1/Xβ), every
       velocity Uk = Ûk + Σj R[k, j] Bᵀpj;
(viii) donor-cell transport of every species with the face values the VI assumed (a facet whose
       donor flips from iterate to iterate takes min(c⁺, c⁻) for the rest of the step);
(x)    with k–ε, k and ε with the drag work summed over species (2.45–2.46).

Everything is on PETSc objects and owned values; every decision (convergence, frozen facets,
the VI fallback, Courant halving) is taken on collective reductions.
"""

from __future__ import annotations

import dataclasses
import time

import dolfinx.fem.petsc
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from femgran.closures.drag import drag_function, drag_work, slip_speed
from femgran.closures.xp import NP
from femgran.fem.facet_transport import assemble_transport
from femgran.fem.fluid import FluidPhase
from femgran.fem.joint import FacetJoint
from femgran.fem.lcp import PIVOTING, BoundedVI
from femgran.fem.solver import MAX_ITERATIONS, TOL_VELOCITY, SubSolveFailed
from femgran.fem.species import species_donor_weights, species_side_weights
from femgran.fv.fluid import FREE_DONOR_ITERATIONS, INITIAL_PRESSURE_STEPS, MIXTURE_TOL
from femgran.fv.solver import EMPTY, PACKING_TOL, SolverDiverged, StepInfo
from femgran.fv.species import carried
from femgran.fv.species_fluid import FREE_LOAD_ITERATIONS

__all__ = ["MixtureFluid"]


class _BlockInverse:
    """Shell preconditioner: the exact inverse of every facet's (N+1)×(N+1) diagonal block."""

    def __init__(self):
        self.inv = None  # (n_dofs, N+1, N+1)

    def apply(self, _pc, x, y):
        xs = np.stack([v.getArray(readonly=True) for v in x.getNestSubVecs()])
        out = np.einsum("fij,jf->if", self.inv, xs)
        for v, arr in zip(y.getNestSubVecs(), out):
            v.setArray(arr)


class MixtureFluid(FluidPhase):
    """The ambient fluid coupled to the N species of a :class:`~femgran.fem.species.FEMMixture`.

    Attributes: as :class:`~femgran.fem.fluid.FluidPhase` (u0, p0, mixture_residual,
    turbulence, pivoting_solves); ``diameters`` the N grain diameters (m);
    ``semismooth_solves`` the pressure solves that needed the semismooth VI; ``frozen`` the
    last step's frozen facets of every species (local RT dofs).
    """

    def __init__(self, mixture):
        s = mixture
        self.diameter = None  # one per species
        self.diameters = list(s._diameters)
        self._build_fluid(s)
        n = s.n_species
        self.nb = nb = n + 1
        msh, V, m = s.mesh, s.V, s.m
        nrm = ufl.FacetNormal(msh)
        # the joint pressure problem on (p0, p1..pN): an (N+1)-component DQ0
        self.Qb = fem.functionspace(msh, ("DQ", 0, (nb,)))
        P, T = ufl.TrialFunction(self.Qb), ufl.TestFunction(self.Qb)
        # coef[k][j] per facet: the row-k volume rate per unit jump of p_j (k = 0 the mixture);
        # the forms' coefficients (the solver assembles from arrays: femgran.fem.joint)
        self.coef = [[fem.Function(V) for _ in range(nb)] for _ in range(nb)]
        self.w_mix = fem.Function(V)  # (1 − c̄) Û0 + Σβ ĉβ Ûβ per facet
        jumps = [P[j]("+") - P[j]("-") for j in range(nb)]

        def k(f):
            return abs(ufl.dot(f("+"), nrm("+")))

        sc = s.scale
        rows = [sc("+") * T[0]("+") - sc("-") * T[0]("-")]
        for a in range(n):
            wp, wm = species_side_weights(s.cs[a], s._uks[a], nrm, s.c_star, s._packed_share[a],
                                          s._packed[a])
            rs = s._row_scale[a]
            rows.append(wp * rs("+") * T[a + 1]("+") - wm * rs("-") * T[a + 1]("-"))
        op = sum(rows[i] * sum(k(self.coef[i][j]) * jumps[j] for j in range(nb))
                 for i in range(nb))
        self.f_joint = fem.form(op * m.dS)
        rhs = ufl.dot(self.w_mix("+"), nrm("+")) * rows[0] * m.dS
        for a in range(n):
            rhs = (rhs + s._room[a] / s.vol * T[a + 1] * m.dx
                   + ufl.dot(s._uhats[a]("+"), nrm("+")) * rows[a + 1] * m.dS)
        self.f_joint_rhs = fem.form(rhs)
        # the same from the facet arrays (the forms define them: tests/fem/test_joint.py)
        self.joint = FacetJoint(s, self.Qb)
        self._build_block_solvers()
        self._build_geometry()
        xc = s.x_centre.x.array.reshape(-1, 2)
        ref_x = self._ref_centre
        self.p0.x.array[:] = self.gamma0 * (s.gx * (xc[:, 0] - ref_x[0])
                                            + s.gy * (xc[:, 1] - ref_x[1]))

    def _build_block_solvers(self) -> None:
        s, nb = self.s, self.nb
        self.A0 = dolfinx.fem.petsc.create_matrix(self.f_momentum0)
        self.As = [dolfinx.fem.petsc.create_matrix(s.f_momentum) for _ in range(nb - 1)]
        if self.transport0 is not None:  # the forms from facet arrays (facet_transport)
            self.transport0.attach(self.A0)
            for A in self.As:
                s.transport.attach(A)
        self._kd = {}
        blocks = [[None] * nb for _ in range(nb)]
        blocks[0][0] = self.A0
        for a in range(1, nb):
            blocks[a][a] = self.As[a - 1]
            for i, j in ((0, a), (a, 0)):
                K = PETSc.Mat().createAIJ(s.A.getSizes(), nnz=(1, 0), comm=s.comm)
                K.setUp()
                K.setDiagonal(s._diag)
                K.assemble()
                self._kd[i, j] = K
                blocks[i][j] = K
        self.N = PETSc.Mat().createNest(blocks, comm=s.comm)
        self._rhs = PETSc.Vec().createNest([s.A.createVecLeft() for _ in range(nb)],
                                           comm=s.comm)
        self._sol = PETSc.Vec().createNest([s.A.createVecRight() for _ in range(nb)],
                                           comm=s.comm)
        self._block = _BlockInverse()
        self._coupled_solvers(self._block)
        self._vi_semismooth = None  # vinewtonssls with MUMPS, built when both LUs failed
        self.semismooth_solves = 0
        self._bt_vec = s.B.createVecRight()

    # ------------------------------------------------------------------------------------------
    def kinetic_energy(self) -> float:
        """½ Σ_e γ0 (1 − Σβ c̄β) ΔV_e u0_e² per metre of depth (J/m)."""
        s = self.s
        nv = s._nv
        cbar = sum(0.5 * (s0 + s1) for s0, s1 in s._sides)[:nv]
        U = self.u0.x.array[:nv]
        return 0.5 * self.gamma0 * s._sum((1.0 - cbar) * s.mass_geometric[:nv] * U**2)

    def _initialise_pressures(self) -> None:
        """Pressures consistent with the initial state, by steps whose motion is discarded.

        As :meth:`femgran.fv.species_fluid.MixtureFluid._initialise_pressures`: the pressures
        and the friction impulses (the FV's joint impulses, the next solve's warm start, which
        decides where its Gauss–Seidel sweeps stop) are kept, the motion is not.
        """
        s = self.s
        for _ in range(INITIAL_PRESSURE_STEPS):
            state = s._save()
            self._step(check=False)
            p, p0 = s.p_species.x.array.copy(), self.p0.x.array.copy()
            lams, mus = list(s._lams), list(s._mus)
            s._restore(state)
            s.p_species.x.array[:], self.p0.x.array[:] = p, p0
            s._lams, s._mus = lams, mus
            s._sync()
        self._initialised = True

    # ------------------------------------------------------------------------------------------
    def _drag_species(self):
        """Kβ at the facets (mean of the two cells) from the last step's slip, per species."""
        s = self.s
        self._u0cell.interpolate(self.u0)
        wc = self._u0cell.x.array.reshape(-1, 2)
        c = s.c.x.array
        out = []
        for a, d in enumerate(self.diameters):
            self._ucell.interpolate(s.us[a])
            slip = slip_speed(wc, self._ucell.x.array.reshape(-1, 2))
            k_cell = drag_function(s.cs[a].x.array, 1.0 - c, slip, d, self.gamma0, self.mu0)
            k_from, k_to = self._cells_to_facets(k_cell)
            out.append(0.5 * (k_from + k_to))
        return out

    def _drag_work(self, c_old):
        """Σβ Kβ |u0 − uβ|² of the new velocities at the cells (the FV's old fractions)."""
        s = self.s
        self._u0cell.interpolate(self.u0)
        wc = self._u0cell.x.array.reshape(-1, 2)
        ks, slips = [], []
        for a, d in enumerate(self.diameters):
            self._ucell.interpolate(s.us[a])
            slip = slip_speed(wc, self._ucell.x.array.reshape(-1, 2))
            ks.append(drag_function(c_old[a], 1.0 - sum(c_old), slip, d, self.gamma0, self.mu0))
            slips.append(slip)
        return drag_work(ks, slips)

    def _step(self, check: bool = True) -> StepInfo:
        s = self.s
        info = StepInfo()
        tim = info.timings
        t0 = time.perf_counter()
        n, nb = s.n_species, self.nb
        nv, nq, dt = s._nv, s._nq, s.dt
        inner = s.inner
        sides = s._sides
        cbar = [0.5 * (s0 + s1) for s0, s1 in sides]
        total = sum(cbar)
        o = 1.0 - total
        masses = s._species_masses(cbar)
        m0 = np.where(inner > 0, self.gamma0 * o * s.mass_geometric, 1.0)
        ks = self._drag_species()
        # faces that carry each species: not empty, not a trace (as the FV, fv.species.carried)
        live = [carried(cbar[a], total, s.c_star) & (inner > 0) for a in range(n)]
        kappa = [np.where(live[a], ks[a] * s.mass_geometric * dt, 0.0) for a in range(n)]
        # the per-facet mass-and-drag matrix M (fluid first), its inverse and the response R
        L = inner.size
        M = np.zeros((L, nb, nb))
        M[:, 0, 0] = m0 + sum(kappa)
        for a in range(n):
            M[:, 0, a + 1] = M[:, a + 1, 0] = -kappa[a]
            M[:, a + 1, a + 1] = masses[a] + kappa[a]
        minv_full = np.linalg.inv(M)
        minv = minv_full.copy()
        for a in range(n):  # a pressure does not move a facet that carries no species
            dead = ~live[a]
            minv[dead, a + 1, :] = 0.0
            minv[dead, :, a + 1] = 0.0
        B = np.zeros((L, nb, nb))
        B[:, 0, 0] = o
        for a in range(n):
            B[:, a + 1, 0] = cbar[a]
            for b in range(n):
                B[:, a + 1, b + 1] = cbar[a] + (o if a == b else 0.0)
        R = dt * np.einsum("fij,fjk->fik", minv, B) * inner[:, None, None]
        U_old = [u.x.array.copy() for u in s.us]
        W_old = self.u0.x.array.copy()
        c_old = [c.x.array[:nq].copy() for c in s.cs]
        c_tot_local = s.c.x.array.copy()
        if self.turbulence is not None:
            self._set_viscosity(c_tot_local)
        bt0 = self._bt(self.p0.x.array[:nq])
        pk = s.p_species.x.array[: nq * n].reshape(nq, n).copy()
        bts = [self._bt(pk[:, a]) for a in range(n)]
        # (ii–iii) the coupled predictors
        X = self._predict_all(masses, m0, kappa, live, U_old, W_old, cbar, o, bt0, bts)

        def respond(bt_list):  # Σj R[k, j] Bᵀpj per constituent k
            g = np.stack(bt_list, axis=1)
            return list(np.einsum("fkj,fj->kf", R, g))

        back = respond([bt0] + bts)
        hat = [X[k] - back[k] for k in range(nb)]  # pressure-free (fluid first)
        uk, wk = [u.copy() for u in U_old], W_old.copy()
        p0k = self.p0.x.array[:nq].copy()
        frozen = [np.zeros(wk.shape, bool) for _ in range(n)]
        joint = s.joint if s.joint is not None else s._fluid_joint
        if joint is not None:
            half_weight = [0.5 * par["gamma"] * c * (-par["weight_gy"]) * s._dy
                           for par, c in zip(s._params, c_old)]
            p_load = [s._species_load(a, pk[:, a], c_old[a]) for a in range(n)]
            p_pair = pk.copy()
            cross = (minv_full[:, 1:, 1:] * inner[:, None, None])[:nv]
            for a, fr in enumerate(s.frictions):
                if fr is not None:
                    fr.set_masses(cross[:, a, a])
            joint.set_masses([cross[:, a, a] for a in range(n)], cross)
            lams, mus = list(s._lams), list(s._mus)
        tim["predictor"] = time.perf_counter() - t0
        tim["friction"] = tim["pressure"] = 0.0
        btk = [bt0] + bts
        for it in range(1, MAX_ITERATIONS + 1):
            t1 = time.perf_counter()
            cur = list(hat)
            if joint is not None:  # (iii) Coulomb friction for the current pressures
                gp = respond(btk)
                vel = [(hat[a + 1] + gp[a + 1])[:nv] for a in range(n)]
                own_loads = [None if fr is None else fr.link_load(p_load[a], half_weight[a])
                             for a, fr in enumerate(joint.own)]
                pair_loads = joint.pair_loads(c_old, [p_pair[:, a] for a in range(n)])
                changes, lams, mus, its, _ = joint.solve(vel, own_loads, pair_loads, dt, lams,
                                                         mus, s._friction_checked)
                info.friction_iterations += its
                imp = joint.impulses
                d0 = sum(minv_full[:nv, 0, b + 1] * inner[:nv] * imp[b] for b in range(n))
                w = s._u_fric.x
                for a in range(n):
                    w.array[:nv] = vel[a] + changes[a]
                    w.scatter_forward()
                    cur[a + 1] = np.where(live[a], w.array, 0.0) - gp[a + 1]
                w.array[:nv] = (hat[0] + gp[0])[:nv] + d0
                w.scatter_forward()
                cur[0] = w.array - gp[0]
            t2 = time.perf_counter()
            tim["friction"] += t2 - t1
            # (v–vi) fluid and packing pressures together, donor cells of the last iterate
            for a in range(n):
                s._uks[a].x.array[:] = uk[a]
                s._uhats[a].x.array[:] = cur[a + 1]
            faces_k = [self._donor(sides[a], uk[a], frozen[a]) for a in range(n)]
            p0n, pn, lcp_it = self._pressures_all(cur, faces_k, o, R, p0k, pk, c_old)
            info.lcp_iterations += lcp_it
            btk = [self._bt(p0n)] + [self._bt(pn[:, a]) for a in range(n)]
            resp = respond(btk)
            new = [cur[k] + resp[k] for k in range(nb)]
            wn, un = new[0], new[1:]
            tim["pressure"] += time.perf_counter() - t2
            change = s._max((np.abs(wn - wk) / s.length)[:nv])
            du_total = np.zeros_like(wn)
            faces_n = []
            for a in range(n):
                lo, hi = self._lo_hi(sides[a])
                donor = np.where(np.where(self._from_low, un[a], -un[a]) >= 0.0, lo, hi)
                moving = (donor > EMPTY * s.c_star)[:nv]
                change = max(change, s._max((np.abs(un[a] - uk[a]) / s.length)[:nv][moving]))
                faces_n.append(self._donor(sides[a], un[a], frozen[a]))
                du_total = du_total + (faces_n[a] - faces_k[a]) * un[a]
            flipped = s._max(np.abs(self._outflow(du_total)) * dt / s.vol.x.array[:nq])
            if flipped > MIXTURE_TOL and it >= FREE_DONOR_ITERATIONS:
                for a in range(n):
                    frozen[a] |= np.abs((faces_n[a] - faces_k[a]) * un[a]) > 0.0
                info.frozen_faces = int(sum(s._sum(f[:nv].astype(float)) for f in frozen))
            uk, wk, pk, p0k = un, wn, pn, p0n
            if joint is not None and it < FREE_LOAD_ITERATIONS:
                p_pair = pk.copy()
                p_load = [s._species_load(a, pk[:, a], c_old[a]) for a in range(n)]
            info.iterations, info.velocity_change = it, change
            if change < TOL_VELOCITY and it > 1 and flipped <= MIXTURE_TOL:
                break
        else:
            info.converged = False
        # (viii) donor-cell transport of every species with the face values the VI assumed
        t3 = time.perf_counter()
        old = s._save()
        uk = [np.where(live[a], uk[a], 0.0) for a in range(n)]
        if check:  # Courant halving (FEMSolver.step); not in the discarded initial steps
            for a in range(n):
                s._courant(uk[a], old[0][a])
        faces = [self._donor(sides[a], uk[a], frozen[a]) for a in range(n)]
        self.frozen = frozen  # the step's frozen facets of every species (diagnostics)
        for a in range(n):
            outflow = self._outflow(faces[a] * uk[a])
            c = s.cs[a].x
            c.array[:nq] = c.array[:nq] - dt * outflow / s.vol.x.array[:nq]
            c.scatter_forward()
            s.us[a].x.array[:] = uk[a]
        self.mixture_residual = s._max(
            np.abs(self._outflow(o * wk + sum(f * u for f, u in zip(faces, uk))))
            * dt / s.vol.x.array[:nq])
        s.p_species.x.array[: nq * n] = pk.ravel()
        s.p_species.x.scatter_forward()
        self.u0.x.array[:] = wk
        self.p0.x.array[:nq] = p0k
        self.p0.x.scatter_forward()
        s._sides = [s._sides_of(c) for c in s.cs]
        s._sync()
        tim["transport"] = time.perf_counter() - t3
        s.t += dt
        s.n += 1
        if check:
            try:
                s._check()
                self._check()
                if self.turbulence is not None:  # (x) k–ε with the new velocities
                    t4 = time.perf_counter()
                    total_sides = (sum(x[0] for x in sides), sum(x[1] for x in sides))
                    self.turbulence.advance(c_tot_local, total_sides, self._drag_work(old[0]))
                    tim["turbulence"] = time.perf_counter() - t4
            except SolverDiverged:
                s._restore(old)
                raise
        if joint is not None:
            s._lams, s._mus = lams, mus
        tim["checks"] = time.perf_counter() - t3 - tim["transport"] - tim.get("turbulence", 0.0)
        return info

    # -- sub-steps --------------------------------------------------------------------------------
    def _predict_all(self, masses, m0, kappa, live, U_old, W_old, cbar, o, bt0, bts):
        """(ii–iii) the coupled predictors of the fluid and all species (local arrays)."""
        s = self.s
        n, nv, dt, inner = s.n_species, s._nv, s.dt, s.inner
        bt_total = sum(bts)
        k_dt = [(inner * k / dt)[:nv] for k in kappa]
        diag = np.zeros((nv, self.nb, self.nb))
        rhs = []
        for a, par in enumerate(s._params):
            A = self.As[a]
            U = U_old[a]
            s.G.x.array[:] = par["gamma"] * s._upwind(s._sides[a], U) * U
            s.g_centre.interpolate(s.G)
            s.g_vertex.x.array[:] = s._assemble(s.f_g_vertex) / s._lumped_p1
            assemble_transport(A, s.transport, s.f_momentum, s.bc)
            s._diag.setArray((inner * masses[a] / dt)[:nv] + k_dt[a])
            A.setDiagonal(s._diag, addv=PETSc.InsertMode.ADD_VALUES)
            diag[:, a + 1, a + 1] = A.getDiagonal().getArray(readonly=True)
            diag[:, 0, a + 1] = diag[:, a + 1, 0] = -k_dt[a]
            s._diag.setArray(-k_dt[a])
            self._kd[0, a + 1].setDiagonal(s._diag)
            self._kd[a + 1, 0].setDiagonal(s._diag)
            rhs.append(inner * (masses[a] * (U / dt + s._gravity[a]) + cbar[a] * bt0
                                + o * bts[a] + cbar[a] * bt_total))
        # the fluid: its mass flux, transport and lagged transposed stress
        self.g0.x.array[:] = self.gamma0 * o * W_old * inner
        self.g0_centre.interpolate(self.g0)
        self.g0_vertex.x.array[:] = s._assemble(self.f_g0_vertex) / s._lumped_p1
        A0 = self.A0
        assemble_transport(A0, self.transport0, self.f_momentum0, s.bc)
        s._diag.setArray((inner * m0 / dt)[:nv] + sum(k_dt))
        A0.setDiagonal(s._diag, addv=PETSc.InsertMode.ADD_VALUES)
        diag[:, 0, 0] = A0.getDiagonal().getArray(readonly=True)
        self.N.assemble()
        self._block.inv = np.linalg.inv(diag)
        self.viscous.update_shear()
        transpose = s._assemble(self.f_transpose)
        b0 = inner * (m0 * (W_old / dt + s._gravity[0]) + transpose + o * bt0)
        rvec, svec = self._rhs.getNestSubVecs(), self._sol.getNestSubVecs()
        for r, x, b, g in zip(rvec, svec, [b0] + rhs, [W_old] + U_old):
            r.setArray(b[:nv])
            x.setArray(g[:nv])
        self.ksp.setInitialGuessNonzero(True)
        self.ksp.solve(self._rhs, self._sol)
        reason = self.ksp.getConvergedReason()
        if reason < 0:
            raise SolverDiverged(f"coupled momentum predictor: KSP diverged (reason {reason})",
                                 s.t, s.n, "u0")
        xs = [self._local(x.getArray(readonly=True)) for x in self._sol.getNestSubVecs()]
        return [xs[0] * inner] + [np.where(live[a], xs[a + 1], 0.0) for a in range(n)]

    def _pressures_all(self, cur, faces, o, R, p0k, pk, c_old):
        """(v–vi) the fluid and all packing pressures as one bounded VI (module docs)."""
        s = self.s
        n, nb, nq = s.n_species, self.nb, s._nq
        s._packing_coefficients(c_old)
        # K[i][j]: the row-i volume rate per unit jump of p_j (the values of ``coef`` in f_joint)
        Rf = R[self.joint.facets]
        of, ff = self.joint.facet_values(o), [self.joint.facet_values(f) for f in faces]
        K = np.empty((nb, nb, Rf.shape[0]))
        K[0] = (of[:, None] * Rf[:, 0, :] + sum(ff[a][:, None] * Rf[:, a + 1, :]
                                                  for a in range(n))).T
        K[1:] = np.moveaxis(Rf[:, 1:, :], 0, 2)
        self.w_mix.x.array[:] = o * cur[0] + sum(f * u for f, u in zip(faces, cur[1:]))
        J = self.J
        rows = self._joint_rows()
        self.joint.assemble_matrix(K, *rows)
        diag = J.getDiagonal().getArray(readonly=True).reshape(nq, nb)[:, 1:]
        dmax = s._max(diag.ravel())
        candidates = diag > 1e-12 * dmax
        qq = self._joint_rhs(rows).reshape(nq, nb)
        # rows without donor weights cannot carry pressure (an absent species): held at 0,
        # with F = 1 > 0 there, which keeps them out of SNES VI's reduced (inactive) set
        qq[:, 1:] = np.where(candidates, qq[:, 1:], 1.0)
        self.vi.q.setArray(qq.ravel())
        lower = np.zeros((nq, nb))
        upper = np.full((nq, nb), PETSc.INFINITY)
        lower[:, 0] = -PETSc.INFINITY
        upper[:, 1:] = np.where(candidates, PETSc.INFINITY, 0.0)
        x = np.zeros((nq, nb))
        x[:, 0], x[:, 1:] = p0k, np.where(candidates, pk, 0.0)
        if self._ref is not None:
            lower[self._ref, 0] = upper[self._ref, 0] = 0.0
            x[self._ref, 0] = 0.0
        x, lower, upper = x.ravel(), lower.ravel(), upper.ravel()
        # the tolerance is on the volume rates themselves; the rows of a species were scaled
        # by 1/Xβ, which for a species of share Xβ << 1 asks 1/Xβ times more (the FV's
        # lcp.physical_kkt): a VI stopped above it is judged on the unscaled rows
        weights = np.ones((nq, nb))
        for a in range(n):
            weights[:, a + 1] = s.scale.x.array[:nq] / s._row_scale[a].x.array[:nq]
        res = self._solve_vi(x, lower, upper, weights.ravel())
        if not res.converged:
            raise SubSolveFailed(
                f"fluid and species pressures not converged: error {res.error:.2e} after"
                f" {res.iterations} SNES VI iterations (reason {res.reason})", s.t, s.n, "p0")
        x = x.reshape(nq, nb)
        return x[:, 0].copy(), x[:, 1:].copy(), res.iterations

    def _joint_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Row factors of the joint rows (mixture, each species) in the + and − cells.

        ``f_joint``'s: Δt/|K| for the mixture, ωα Δt/(|K| Xα) for species α (its donor weights
        with the packed share, :func:`femgran.fem.species.species_side_weights`), with the FV's
        low-cell donor where the species' u_k is zero (:meth:`FluidPhase._joint_rows`) and a
        barrier's weight at a still facet that of inflow (the dofs are fluxes u·n |e|).
        """
        s, joint = self.s, self.joint
        sc_p, sc_m = joint.cell_values(s.scale.x.array)
        length = joint.facet_values(s.length)
        plus, minus = [sc_p], [sc_m]
        for a in range(s.n_species):
            c_p, c_m = joint.cell_values(s.cs[a].x.array)
            share_p, share_m = joint.cell_values(s._packed_share[a].x.array)
            rs_p, rs_m = joint.cell_values(s._row_scale[a].x.array)
            packed_p, packed_m = joint.cell_values(s._packed[a].x.array)
            speed = np.abs(joint.facet_values(s._uks[a].x.array)) / length
            wp, wm = species_donor_weights(self._joint_direction(s._uks[a]), speed,
                                           c_p / s.c_star, c_m / s.c_star, share_p, share_m,
                                           packed_p, packed_m, NP)
            plus.append(wp * rs_p)
            minus.append(wm * rs_m)
        return np.array(plus), np.array(minus)

    def _joint_rhs(self, rows) -> np.ndarray:
        """The joint right-hand side (``f_joint_rhs``) on the owned cells, interleaved."""
        s, joint, nq = self.s, self.joint, self.s._nq
        flux = np.array([joint.facet_values(self.w_mix.x.array)]
                        + [joint.facet_values(u.x.array) for u in s._uhats])
        cell = np.array([np.zeros(nq)] + [r.x.array[:nq] for r in s._room])
        return joint.assemble_vector(flux, *rows, cell)

    def _solve_vi(self, x, lower, upper, weights):
        """The joint VI from ``x`` (in place): PETSc's LU, then MUMPS, then the semismooth VI.

        Reduced-space Newton with PETSc's LU, then with MUMPS, then the semismooth SNES VI with
        MUMPS, each from the guess.

        A solve stopped above the tolerance is accepted when its natural residual on the
        unscaled rows (``weights``), after one refinement step on its free set (:meth:`_refine`),
        is below it. Where fine grains are locked to the fluid the mixture and packing rows are
        nearly dependent (A2.4 in water at 2 cm: condition 4e9 on the free set); there the
        reduced-space Newton cycled (100 iterations at a natural residual of 6e-6, with LU and
        with MUMPS) and the semismooth one converged in 2 iterations.
        """
        guess = x.copy()
        prefix, opts = self._vi_options
        for stage in ("lu", "mumps", "semismooth"):
            if stage == "mumps":
                if self._vi_pivoting is None:
                    self._vi_pivoting = BoundedVI(
                        self.J, prefix + "pivoting_",
                        {**opts, **PIVOTING}, tol=PACKING_TOL)
                vi = self._vi_pivoting
                self.pivoting_solves += 1
            elif stage == "semismooth":
                if self._vi_semismooth is None:
                    self._vi_semismooth = BoundedVI(
                        self.J, prefix + "semismooth_",
                        {**opts, **PIVOTING, "snes_type": "vinewtonssls"},
                        tol=PACKING_TOL)
                vi = self._vi_semismooth
                self.semismooth_solves += 1
            else:
                vi = self.vi
            if vi is not self.vi:
                self.vi.q.copy(vi.q)
                x[:] = guess
            res = vi.solve(x, lower, upper)
            if res.converged:
                return res
            error = self._physical_residual(x, lower, upper, weights)
            if error > PACKING_TOL:  # one refinement step on the free set, as the FV's
                self._refine(x, lower, upper)
                error = self._physical_residual(x, lower, upper, weights)
            res = dataclasses.replace(res, error=error, converged=error <= PACKING_TOL)
            if res.converged:
                return res
        return res

    def _refine(self, x, lower, upper) -> None:
        """One step of iterative refinement on the free set of ``x`` (in place; MUMPS LU).

        The FV's :func:`femgran.fv.lcp.physical_kkt`: the active set is kept and
        J_ff δ = −F_f removes what the VI's Newton steps left (reduced systems of condition
        4e9 on A2.4 in water, where the reduced-space VI stalls at 3e-5).
        """
        comm = self.s.comm
        vi = self.vi
        vi.x.setArray(x)
        vi._residual(None, vi.x, vi.f)
        f = vi.f.getArray(readonly=True)
        free = (x > lower) & (x < upper)
        start = self.J.getOwnershipRange()[0]
        rows = PETSc.IS().createGeneral((np.nonzero(free)[0] + start).astype(PETSc.IntType),
                                        comm=comm)
        sub = self.J.createSubMatrix(rows, rows)
        rhs, delta = sub.createVecLeft(), sub.createVecRight()
        rhs.setArray(-f[free])
        ksp = PETSc.KSP().create(comm)
        ksp.setOperators(sub)
        ksp.setType(PETSc.KSP.Type.PREONLY)
        ksp.getPC().setType(PETSc.PC.Type.LU)
        ksp.getPC().setFactorSolverType("mumps")
        ksp.solve(rhs, delta)
        if ksp.getConvergedReason() >= 0:
            x[free] += delta.getArray(readonly=True)
        for obj in (ksp, rhs, delta, sub, rows):
            obj.destroy()

    def _physical_residual(self, x, lower, upper, weights) -> float:
        """The VI's natural residual with every row multiplied by ``weights`` (all ranks)."""
        vi = self.vi
        vi.x.setArray(x)
        vi._residual(None, vi.x, vi.f)
        f = vi.f.getArray(readonly=True)
        d = self.J.getDiagonal().getArray(readonly=True)
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            nat = d * x - np.clip(d * x - f, d * lower, d * upper)
        nat = np.where(d > 0, nat, np.where(lower < upper, f, 0.0))
        local = float(np.max(np.abs(nat * weights), initial=0.0))
        return self.s.comm.allreduce(local, op=MPI.MAX)
