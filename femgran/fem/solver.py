r"""The FEniCSx backend: the thesis's monodisperse model on RTCF1 / DQ0 (DESIGN.md §3.1).

Dry, with the buoyancy of a fluid at rest (``physics.fluid = "buoyancy"``: the solids' gravity
reduced to (γ − γ0)/γ g, no fluid unknowns), or in a moving fluid (``"laminar"`` or
``"k-epsilon"``: the two-phase model 2.25–2.27 with 2.14–2.16, whose step is
:mod:`femgran.fem.fluid`'s with :mod:`femgran.fem.turbulence`, mirroring :mod:`femgran.fv.fluid`).

Unknowns: the solid velocity u in lowest-order Raviart–Thomas on quadrilaterals (RTCF1, one
normal flux per facet: the staggered grid in UFL), the volume fraction c and the packing
pressure p in DQ0. Walls carry no normal flux (essential condition on the RT dofs of every
boundary facet); the solids slip along them.

One time step mirrors :mod:`femgran.fv.solver` (thesis §3.2, steps (i)–(xi)):

(iii) **predictor without pressure**, implicit upwind momentum transport of the staggered
      control volumes with the convective fluxes built from the facet mass fluxes
      G_e = γ c_up U_e (Patankar form a_P = Σ a_nb + m/Δt, :func:`~femgran.fem.terms.
      momentum_transport`) and gravity:

      (M/Δt + A(G)) Û = M (U°/Δt + I_h g),

      with the lumped facet mass M_e = ρ_e ΔV_e/|e|² (vertex quadrature of the RT mass),
      ρ_e the mean density γc of the two cells beside e, floored at 10⁻⁶ γ c*; with
      ``physics.collisions`` the collisional stress (2.21–2.24, :mod:`femgran.fem.collisions`)
      of the last step's velocities: Patankar conductances of μ_c in A(G), its transposed part
      and −∇p_c on the right;
(vi)  **the packing switch** as the LCP p >= 0 ⊥ (c* − c)ΔV/(c*Δt) + Σ_e ω_{K,e} U_e(p) >= 0
      with the SIMPLEC correction U = Û + D Bᵀp, D_e = Δt/M_e, B the DQ0 × RT divergence
      (``div(u) q dx``) and donor weights per side of each facet (:func:`~femgran.fem.terms.
      side_weights`), solved by PETSc SNES ``vinewtonrsls`` (:mod:`femgran.fem.lcp`). The
      weights follow the direction of the last iterate, so (vi) is repeated until the velocity
      changes by less than :data:`TOL_VELOCITY` (step (xi));
(viii) **donor-cell transport** of c with the corrected fluxes, explicit and conservative
      (DG0 upwind flux form), after velocities of facets with (almost) no material on either
      side (mean c of the two cells below 10⁻⁴ c*) are reset to zero — massless velocities
      grow without bound otherwise. With ``numerics.fem.inflow = "donor"`` (the FV's
      ``numerics.fv.inflow``) a packed cell weighs a fed donor's inflow at c_up/c* in (vi),
      and after the transport a facet whose donor is empty while its cells are not is held
      to its receiving cell's flux through the opposite facet (:meth:`FEMSolver._hold_unfed`).

Between (iii) and (vi), **Coulomb shear** in the thesis's component form (2.20) as bounded
impulses between neighbouring velocity dofs and to the walls (:mod:`femgran.fem.friction`),
for the pressure of the last iterate and loaded by it or, where larger, by the weight of the
grains above; it is repeated with (vi) in the iterations of step (xi). With
``physics.coulomb = "tensor"`` and ``numerics.fem.friction = "regularised"`` it is replaced by
the **frame-indifferent rheology** as an implicit viscous step (:mod:`femgran.fem.viscous`):
τ = 2ηD(u), η = (c/c*) clip(μ p/|γ̇|_reg, η_min, η_max) with μ = tan φ or μ(I), Picard-lagged
from the last iterate of step (xi), and Coulomb walls as a boundary term of the same law. With
``physics.coulomb = "thesis"`` and the regularised friction the same step carries the thesis's
component form in the lab frame (off-diagonal components only, τ_01 = μ p G_01/√(G_01² + δ²)),
which is not frame-indifferent.

``geometry.rotation`` θ turns the mesh about the origin (:func:`femgran.fem.mesh.channel_mesh`)
and gravity with it (R(θ)·g): the same problem in a lab frame turned by θ. The forms are written
with the lab coordinates; the structured helpers (column bins, overburden rows, corner cell,
initial column, diagnostics) use the channel's own coordinates Rᵀx of the cell centres, so the
diagnostics compare with the unrotated run. The VTX output is in the lab frame.

**Triangles** (``geometry.mesh = "unstructured"``, flat or sloped; dry, one species, no
collisions, the tensor form's viscous step or no friction): u in RT1, c and p in DG0, the same
forms for B, the donor weights, the packing LCP and the donor-cell transport (RT1's normal
component is ±1/|e| on its own facet and 0 on the others, as RTCF1's). What changes:

- **the facet mass** is the two-point (covolume, C-grid) mass M_e = (γ c_from h_from +
  γ c_to h_to)/|e| in dof units, h the distance from each cell's circumcentre to the facet
  (:meth:`FEMSolver._two_point_mass`): diagonal, so D = Δt/M and B D Bᵀ stay local. On a
  Delaunay mesh the circumcentres' segment is normal to the facet, so the RT interpolant of
  gravity, |e| g·n_e, is the discrete gradient of γ c* g·x at the circumcentres: a packed
  pile holds p = γ c* |g| (H − y_circumcentre) exactly, a uniform fall is exact, and each half
  carrying its own cell's density makes the packed cell under an empty one exact too.
  Measured on the 0.3 × 0.1 m frictionless layer (2 cm, 1 cm in the layer, 0.5 s,
  tests/fem/test_fem_triangles.py): p to 8e-13, speed 1.5e-13 m/s. **Not adopted**: the mean
  density of the two cells times d_e (the quadrilaterals' rule) leaves the surface cells
  0.5 ρ g (h_to − h_from) off hydrostatic, and the LCP's projection then drives a circulation
  that grows every step: speed 6e-5 m/s after one step, 1.4e-2 m/s at 0.5 s; cell centroids
  as the cell points (not run) are not normal to the facets, so gravity would not be a
  discrete gradient there and the same kind of circulation would follow; the
  structured ``"tri"`` mesh has d_e = 0 on the diagonals (the two triangles of a square share
  their circumcentre) and is refused; the consistent RT mass (option (b) of the issue) was
  not tried. A mesh whose column outline cuts cells leaves a jagged surface that a
  frictionless layer cannot hold (0.48 m/s at 0.5 s): the unstructured flat mesh follows the
  column outline (:func:`femgran.meshing._conforming_column`);
- **the momentum transport** is the upwind DG form of the advective operator
  (:func:`~femgran.fem.terms.momentum_transport_simplex`), not an M-matrix but zero on a
  uniform velocity;
- **the structured helpers**: a cell's own height below its centre along g and the fill of
  the cells across its upward facets replace the rows (:meth:`FEMSolver._build_cell_heights`),
  the bed's Coulomb term is loaded by the weight above from the column bins
  (:meth:`FEMSolver._bed_load`), the material velocity extrapolates the fuller cell's mean
  velocity (:meth:`femgran.fem.viscous.ViscousStep._build_material_simplex`). The bed load
  is cos²θ max(p_w, weight above) (p_w the wall vertex's p + half cell weight): on the rigid
  block of tests/fem/test_fem_triangles.py (26° bed) it slides at 0.750 and 2.636 m/s² on 30°
  and 40° against g (sin θ − cos θ tan φ_w) = 0.761 and 2.640; max(p_w, weight above)
  without cos²θ gave 0.713 and 2.376 (the isotropic p exceeds the normal stress of the weight
  on a slope); cos²θ times the weight above alone 0.772 and 2.655, and the same rest on 20°
  (kept: the max, which on a flat bed is the quadrilaterals' max(p, overburden)). On a jagged
  block (the mesh not following it) loaded by p alone the whole mass accelerated at 2.2 m/s²
  instead of 1.73 on 20° with a 10° bed (its ends collapsing too).

Solvers never print or open files: :meth:`FEMSolver.step` returns a
:class:`~femgran.fv.solver.StepInfo` and raises :class:`~femgran.fv.solver.SolverDiverged`.
"""

from __future__ import annotations

import math
import time

import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from femgran.checkpoint import Stateful
from femgran.closures.kinetic import viscosity_floor
from femgran.fem import facet_transport, terms
from femgran.fem.friction import LinkFriction, Overburden, wall_friction
from femgran.fem.lcp import BoundedVI, set_options
from femgran.fem.mesh import ColumnBins, channel_coordinates, channel_mesh, rotation_matrix
from femgran.fem.viscous import ViscousStep, cell_above, rheology_pressure
from femgran.fv.solver import (
    BOUNDS_TOL,
    COLLISIONAL_LIMIT,
    COURANT_TRACE,
    EMPTY,
    FRICTION_TOL,
    MASS_FLOOR,
    MOVING_FLUIDS,
    PACKED,
    PACKING_TOL,
    SolverDiverged,
    StepInfo,
    SubSolveFailed,
    _CourantExceeded,
    check_energy,
    halves,
)
from femgran.initial import effective_species, initial_fractions
from femgran.meshing import channel_spec, structured_counts
from femgran.model import mixture_errors
from femgran.scene import Scene, SceneError

__all__ = [
    "FEMSolver",
    "SubSolveFailed",
    "check_supported",
    "viscous_rheology",
    "SUBSTEPS",
    "TOL_VELOCITY",
    "MAX_ITERATIONS",
]

#: Convergence of the donor-direction iterations of step (xi): velocity change (m/s).
TOL_VELOCITY = 1.0e-3
#: Largest number of those iterations per step.
MAX_ITERATIONS = 50
#: Picard updates of the tensor form's viscosity in the first iterations of step (xi); in the
#: later ones η and β stay and only the packing iterates (:meth:`FEMSolver._viscous_step`).
PICARD_ITERATIONS = 3
#: Speeds below this after the viscous step are round-off of its direct solve (m/s).
ROUND_OFF_SPEED = 1.0e-12
#: Facet fluxes of a constant field below this fraction of |v||e| are round-off of the mesh
#: coordinates (:meth:`FEMSolver._flux_of`): gmsh's facets are tilted by up to ~1e-12
#: (measured on the 2 cm channel: fluxes of 1.3e-12 |g||e| on vertical facets), a rotation adds
#: 1e-16.
ROUND_OFF_FLUX = 1.0e-10
#: Speed diagnostics count facets whose donor holds more than this fraction of c*.
MOVING = 0.01

#: Sub-steps with a PETSc solver: options prefix and default options. A scene overrides them
#: with ``numerics.fem.petsc_options = {predictor = {...}, packing = {...}}``.
SUBSTEPS: dict[str, tuple[str, dict]] = {
    # the predictor matrix is a diagonally dominant M-matrix (a_P = Σ a_nb + m/Δt): BiCGStab
    # with point Jacobi converges in a few dozen iterations and is the same method on any
    # number of ranks
    "predictor": (
        "femgran_predictor_",
        {
            "ksp_type": "bcgs",
            "pc_type": "jacobi",
            "ksp_rtol": 1.0e-12,
            "ksp_atol": 1.0e-30,
            "ksp_max_it": 2000,
        },
    ),
    "packing": ("femgran_packing_", {}),  # over femgran.fem.lcp.DEFAULT_OPTIONS
    # over femgran.fem.lcp.DEFAULT_OPTIONS; the link chains' reduced systems factor faster in
    # the dof order than nested dissection (serial PETSc LU; MUMPS orders its own): friction
    # 13.0–15.1 s against 16.5–19.7 s on the 1 cm a = 3 dry column to 0.15 s, same answer to
    # 1e-15 m (loaded machine)
    "friction": ("femgran_friction_", {"pc_factor_mat_ordering_type": "natural"}),
    "rheology": ("femgran_rheology_", {}),  # over femgran.fem.viscous.DEFAULT_OPTIONS
    # the two phases' coupled predictor (femgran.fem.fluid): BiCGStab, right-preconditioned by
    # the exact 2×2 per-facet inverse (a shell PC), stopping on the true residual as the FV's
    "fluid_predictor": (
        "femgran_fluid_predictor_",
        {
            "ksp_type": "bcgs",
            "ksp_pc_side": "right",
            "ksp_norm_type": "unpreconditioned",
            "ksp_rtol": 1.0e-12,
            "ksp_atol": 1.0e-30,
            "ksp_max_it": 2000,
        },
    ),
    # the joint (p0, p) VI (femgran.fem.fluid), over femgran.fem.lcp.DEFAULT_OPTIONS
    "fluid_pressure": ("femgran_fluid_pressure_", {}),
}


def check_supported(scene: Scene) -> None:
    """Raise :class:`SceneError` for scene features the FEM backend does not model (yet)."""
    errors = []
    sp = scene.species[0] if scene.species else None
    if scene.physics.fluid in MOVING_FLUIDS and viscous_rheology(scene):
        errors.append(
            f"physics.fluid: {scene.physics.fluid!r} runs with the thesis's Coulomb projection"
            " only in the fem backend, not with the tensor form's viscous step; use --set"
            " physics.coulomb=thesis --set numerics.fem.friction=projection"
        )
    if scene.physics.fluid in MOVING_FLUIDS and scene.geometry.rotation != 0:
        errors.append(
            f"geometry.rotation: the fem backend's moving fluid ({scene.physics.fluid!r}) runs"
            " on the unrotated channel only; use geometry.rotation=0 (geometry.gravity_angle"
            " tilts gravity), or physics.fluid=buoyancy"
        )
    if scene.physics.collisions and scene.geometry.rotation != 0:
        errors.append(
            "geometry.rotation: the fem backend's collisional stress (the fluid's staggered"
            " viscosity) runs on the unrotated channel only; use geometry.rotation=0, or"
            " physics.collisions=false"
        )
    if scene.physics.collisions and viscous_rheology(scene):
        errors.append(
            "physics.collisions: the collisional stress runs with the thesis's Coulomb"
            " projection only in the fem backend, not with the tensor form's viscous step; use"
            " --set physics.collisions=false, or --set physics.coulomb=thesis --set"
            " numerics.fem.friction=projection"
        )
    species = effective_species(scene)
    if len(species) > 1:
        errors += _species_errors(scene, species)
    if scene.physics.rheology != "coulomb" and not viscous_rheology(scene):
        errors.append(
            f"physics.rheology: {scene.physics.rheology!r} needs the regularised friction in"
            " the fem backend: --set physics.coulomb=tensor --set"
            " numerics.fem.friction=regularised (or physics.rheology=coulomb)"
        )
    errors += _mesh_errors(scene)
    num = scene.numerics.fem
    if num.element != "rt0-dg0":
        errors.append(f"numerics.fem.element: only 'rt0-dg0' is implemented, got {num.element!r}")
    if num.transport != "donor":
        errors.append(f"numerics.fem.transport: only 'donor' is implemented, got {num.transport!r}")
    if scene.boundary.solid_wall == "no-slip" and (
        not viscous_rheology(scene) or scene.geometry.mesh == "unstructured"
    ):
        errors.append(
            "boundary.solid_wall: 'no-slip' runs only with the viscous step (either Coulomb"
            " form) on the structured channel in the fem backend (--set"
            " numerics.fem.friction=regularised); or use --set boundary.solid_wall=free-slip"
        )
    # the thesis's component form runs as the projection along the mesh links or, regularised,
    # as the lab-frame viscous step (femgran.fem.viscous); the tensor form only regularised
    if (
        sp is not None
        and any(wall_friction(scene))
        and not viscous_rheology(scene)
        and scene.geometry.mesh != "unstructured"
    ):  # triangles: _mesh_errors
        if scene.physics.coulomb != "thesis":
            errors.append(
                f"physics.coulomb: the fem backend's friction projection is the thesis's"
                f" component form only, got {scene.physics.coulomb!r}; use --set"
                " physics.coulomb=thesis, or the tensor form with --set"
                " numerics.fem.friction=regularised"
            )
    for key, opts in num.petsc_options.items():
        if key not in SUBSTEPS and key not in {pre for pre, _ in SUBSTEPS.values()}:
            errors.append(
                f"numerics.fem.petsc_options.{key}: unknown sub-step, expected one of"
                f" {', '.join(SUBSTEPS)}"
            )
        elif not isinstance(opts, dict):
            errors.append(
                f"numerics.fem.petsc_options.{key}: must be a table of PETSc options, got {opts!r}"
            )
    if errors:
        raise SceneError(errors, scene.name)


def _mesh_errors(scene: Scene) -> list[str]:
    """What the fem backend does not model on its meshes (module docs: the triangle path)."""
    g, errors = scene.geometry, []
    if g.mesh == "tri":
        errors.append(
            "geometry.mesh: the fem backend's two-point facet mass needs distinct circumcentres"
            " on the two sides of every facet; the structured 'tri' mesh splits squares into"
            " two triangles that share one (d_e = 0 on the diagonals); use --set"
            " geometry.mesh=unstructured (or quad on the flat channel)"
        )
    if g.mesh == "quad" and g.slope > 0:
        errors.append(
            "geometry.slope: the fem backend's lumped RTCF1 scheme needs rectangular cells, and"
            " the sloped channel's quadrilaterals over the reach are trapezoids; use --set"
            " geometry.mesh=unstructured for a sloped channel"
        )
    if g.mesh != "unstructured":
        return errors
    what = "the fem backend on triangles (geometry.mesh = 'unstructured')"
    if scene.physics.fluid in MOVING_FLUIDS:
        errors.append(
            f"physics.fluid: {scene.physics.fluid!r} does not run in {what}; use"
            " physics.fluid=none or buoyancy, or geometry.mesh=quad"
        )
    if scene.physics.collisions:
        errors.append(
            f"physics.collisions: the collisional stress does not run in {what}; use"
            " --set physics.collisions=false"
        )
    if len(effective_species(scene)) > 1:
        errors.append(
            f"species: several species do not run in {what}; use one species, or geometry.mesh=quad"
        )
    if scene.physics.friction and not viscous_rheology(scene):
        errors.append(
            f"numerics.fem.friction: the friction projection acts on the links of the"
            f" structured grid, not in {what}; use --set physics.coulomb=tensor --set"
            " numerics.fem.friction=regularised (or physics.friction=false)"
        )
    if g.rotation != 0:
        errors.append(f"geometry.rotation: {what} runs unrotated only; use geometry.rotation=0")
    if scene.numerics.fem.inflow != "packed":
        errors.append(
            f"numerics.fem.inflow: the donor rule holds a facet to its cell's opposite facet,"
            f" which triangles do not have, so it does not run in {what}; use --set"
            " numerics.fem.inflow=packed, or geometry.mesh=quad"
        )
    return errors


def _species_errors(scene: Scene, species) -> list[str]:
    """What the fem backend's N-species path (:mod:`femgran.fem.species`) does not model."""
    errors = []
    if scene.physics.collisions:
        errors.append(
            "physics.collisions: the collisional stress is monodisperse in the fem backend (as"
            " in the fv); use --set physics.collisions=false with several species"
        )
    if scene.numerics.fem.inflow != "packed":
        errors.append(
            "numerics.fem.inflow: several species have the packed inflow weight only (as in the"
            " fv); use --set numerics.fem.inflow=packed"
        )
    if viscous_rheology(scene):
        errors.append(
            "numerics.fem.friction: several species need the thesis's friction projection in"
            " the fem backend; use --set physics.coulomb=thesis --set"
            " numerics.fem.friction=projection"
        )
    return errors + mixture_errors(species)


def viscous_rheology(scene: Scene) -> bool:
    """Whether a scene runs its Coulomb form as an implicit viscous step (:mod:`.viscous`).

    ``numerics.fem.friction = "regularised"``: the tensor form, or the thesis's component form
    in the lab frame (``physics.coulomb``).
    """
    return scene.numerics.fem.friction == "regularised"


def _options(scene: Scene, substep: str) -> tuple[str, dict]:
    """PETSc prefix and options of a sub-step: defaults, then the scene's overrides."""
    prefix, defaults = SUBSTEPS[substep]
    given = scene.numerics.fem.petsc_options
    return prefix, {**defaults, **given.get(substep, {}), **given.get(prefix, {})}


class FEMSolver(Stateful):
    """The RTCF1/DQ0 finite-element scheme for a monodisperse scene, dry or in a fluid.

    Args:
        scene: a validated scene (checked by :func:`check_supported` before any mesh is built).
        comm: MPI communicator of the mesh and solvers.

    Attributes:
        mesh: the DOLFINx mesh; V, Q: the RTCF1 and DQ0 spaces.
        c, p, u: volume fraction, packing pressure (Pa) and velocity (RT normal fluxes, m^2/s).
        fluid: the ambient fluid (:class:`~femgran.fem.fluid.FluidPhase`) for
            ``physics.fluid = "laminar"`` or ``"k-epsilon"``, else None (no fluid unknowns,
            no fluid solve).
        t: simulated time (s); n: steps taken; dt: time step (s).
    """

    #: what a checkpoint holds (femgran.checkpoint): the local (owned + ghost) dof values, the
    #: friction impulses (the next solve's warm start) and the clock; the facet fractions
    #: follow from c (:meth:`_restored`)
    STATE = ("c", "u", "p", "_lam", "t", "n", "dt", "_energy_low", "fluid")

    #: the transport operators from facet arrays (:mod:`femgran.fem.facet_transport`) on
    #: quadrilaterals; the mixtures keep the UFL assembly (:class:`~femgran.fem.species.FEMMixture`)
    FACET_TRANSPORT = True

    def __new__(cls, scene: Scene, comm: MPI.Comm = MPI.COMM_WORLD):
        """Several (or split) species are solved by :class:`~femgran.fem.species.FEMMixture`."""
        if cls is FEMSolver and len(effective_species(scene)) > 1:
            from femgran.fem.species import FEMMixture

            cls = FEMMixture
        return super().__new__(cls)

    def __init__(self, scene: Scene, comm: MPI.Comm = MPI.COMM_WORLD):
        check_supported(scene)
        self.scene = scene
        self.comm = comm
        num = scene.numerics.fem
        self.dt = num.dt
        sp = scene.species[0]
        self.gamma, self.c_star = sp.density, sp.packing
        alpha = math.radians(scene.geometry.gravity_angle)
        g = scene.physics.gravity
        # buoyancy only (physics.fluid = "buoyancy"), as the FV backend: the fluid is at rest
        # with a hydrostatic pressure, ∇p0 = γ0 g, so −c ∇p0 leaves the solids the reduced
        # weight c (γ − γ0) g (thesis 2.9 with u0 = 0, no drag); the inertia stays γ c
        fluid = scene.physics.fluid
        buoy = scene.fluid.density / self.gamma if fluid == "buoyancy" else 0.0
        # gx, gy and the weight's components are in the channel's own frame (the structured
        # helpers read them); the lab frame of geometry.rotation θ has R(θ)·g (self.frame)
        self.gx = g * math.sin(alpha) * (1.0 - buoy)
        self.gy = -g * math.cos(alpha) * (1.0 - buoy)
        # the gravity of the grains' weight (potential energy, overburden, bed-link load): the
        # momentum's, but reduced in a moving fluid, whose pressure carries γ0 g
        red = 1.0 - scene.fluid.density / self.gamma if fluid in MOVING_FLUIDS else 1.0
        self.weight_gx, self.weight_gy = self.gx * red, self.gy * red
        self.t, self.n = 0.0, 0

        self.frame = rotation_matrix(scene.geometry.rotation)
        self.spec = channel_spec(scene)
        meshdata = channel_mesh(self.spec, comm, scene.geometry.rotation)
        self.mesh = meshdata.mesh
        msh = self.mesh
        self.V = fem.functionspace(msh, ("RT" if self.simplex else "RTCF", 1))
        self.Q = fem.functionspace(msh, ("DQ", 0))
        W = fem.functionspace(msh, ("DQ", 0, (2,)))
        P1 = fem.functionspace(msh, ("P" if self.simplex else "Q", 1, (2,)))
        self._nv = self.V.dofmap.index_map.size_local
        self._nq = self.Q.dofmap.index_map.size_local
        self._build_state(W, P1)
        self._build_forms()
        self._build_geometry()
        self._build_solvers()
        self.tan_phi, self.tan_phi_wall = wall_friction(scene)
        self.friction = None
        self.viscous = None
        self.picard = PICARD_ITERATIONS
        if viscous_rheology(scene):
            self._build_viscous(meshdata.facet_tags)
        elif self.tan_phi > 0 or self.tan_phi_wall > 0:
            self._build_friction(meshdata.facet_tags)
        self._lam = None  # friction impulses of the last step (warm start)
        self.fluid = None  # the ambient fluid's unknowns and sub-steps (laminar, k-epsilon)
        if scene.physics.fluid in MOVING_FLUIDS:
            from femgran.fem.fluid import FluidPhase

            self.fluid = FluidPhase(self)
        self._reference_state()

    @property
    def simplex(self) -> bool:
        """Triangles (RT1, the two-point facet mass) instead of rectangles (RTCF1, lumped)."""
        return self.mesh.topology.cell_type == dolfinx.mesh.CellType.triangle

    def _reference_state(self) -> None:
        """Derived state of c, and the mass and energy references of the checks."""
        self._c_sides = self._facet_fractions()
        self._ke0 = self.kinetic_energy()
        self._pe0 = self.potential_energy() + self._ke0
        self._energy_low = self._pe0  # the energy check's lowest E (a new start)
        self.mass0 = self.masses()[0]
        self._energy_scale = self.mass0 * abs(self.weight_gy) * self.scene.h0 + self._ke0
        self._cell_mass = self.gamma * self.c_star * self._max(self.vol.x.array[: self._nq])

    def set_fractions(self, fraction) -> None:
        """Replace the volume fraction by ``fraction(x, y)`` at the cell centres (m → 1).

        For initial states the scene cannot describe (a heap, a layer with a cut cell); the
        mass and energy references of the checks are taken anew. (x, y) are the channel's own
        coordinates (those of an unrotated channel, whatever ``geometry.rotation``).
        """
        self.c.interpolate(lambda x: np.asarray(fraction(*self._channel_points(x)), dtype=float))
        self._reference_state()

    # ------------------------------------------------------------------------------------------
    # set-up
    def _build_state(self, W, P1) -> None:
        V, Q = self.V, self.Q
        self.c = fem.Function(Q, name="c")
        self.p = fem.Function(Q, name="p_solid")
        self.u = fem.Function(V, name="u_flux")
        self.u_hat = fem.Function(V)  # predictor
        self.u_k = fem.Function(V)  # last iterate: donor directions of the LCP weights
        self.G = fem.Function(V)  # facet mass fluxes γ c_up U (kg/s per m)
        self.D = fem.Function(V)  # SIMPLEC d per facet, Δt/M (dof units)
        self.ones = fem.Function(V)
        self.ones.x.array[:] = 1.0
        self.g_centre = fem.Function(W)
        self.g_vertex = fem.Function(P1)
        self.x_centre = fem.Function(W)
        self.x_centre.interpolate(lambda x: x[:2])
        self.vol = fem.Function(Q)  # |K| (m^2)
        self.scale = fem.Function(Q)  # Δt/|K|: LCP rows in fractions of c* per step
        self._dt_c = fem.Constant(self.mesh, PETSc.ScalarType(self.dt))  # Δt in the forms
        self._u_out = fem.Function(V)  # the velocity the transport uses (Courant number)
        self.c.interpolate(lambda x: initial_fractions(self.scene, *self._channel_points(x))[0])
        self._work_v = fem.Function(V)
        self._p_work = fem.Function(Q)
        self._P1 = P1

    def _build_forms(self) -> None:
        V, Q = self.V, self.Q
        m = self.m = terms.Measures(self.mesh)
        n = ufl.FacetNormal(self.mesh)
        v, uu = ufl.TestFunction(V), ufl.TrialFunction(V)
        q, pp = ufl.TestFunction(Q), ufl.TrialFunction(Q)
        c, ones = self.c, self.ones
        positive = ufl.gt(ufl.dot(ones("+"), n("+")), 0.0)  # dof direction is + → −
        self.f_inv_length = fem.form(terms.facet_probe(1.0, v, ones, n, m, exterior=1.0))
        # the cells each facet's positive direction leaves and enters, as global cell numbers
        # (read once; the fractions on both sides are then gathers, not assemblies)
        imap = Q.dofmap.index_map
        cell = fem.Function(Q)
        cell.x.array[:] = imap.local_to_global(
            np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
        )
        self._cell_number = cell
        self.f_cell_from = fem.form(
            terms.facet_probe(
                ufl.conditional(positive, cell("+"), cell("-")), v, ones, n, m, exterior=cell
            )
        )
        self.f_cell_to = fem.form(
            terms.facet_probe(
                ufl.conditional(positive, cell("-"), cell("+")), v, ones, n, m, exterior=cell
            )
        )
        self.f_mass_geometric = fem.form(ufl.inner(uu, v) * m.dx_vertex)
        psi = ufl.TestFunction(self._P1)
        self.f_g_vertex = fem.form(ufl.inner(self.G, psi) * m.dx_vertex)
        self.f_lumped_p1 = fem.form(ufl.inner(ufl.as_vector((1.0, 1.0)), psi) * m.dx_vertex)
        self.collisions = None  # the collisional stress (physics.collisions), .collisions
        if self.scene.physics.collisions:
            from femgran.fem.collisions import CollisionalStress

            self.collisions = CollisionalStress(self)
            self.f_momentum = fem.form(self.collisions.transport(uu, v))
        elif self.simplex:
            self.f_momentum = fem.form(terms.momentum_transport_simplex(uu, v, self.G, n, m))
        else:
            self.f_momentum = fem.form(
                terms.momentum_transport(uu, v, self.g_centre, self.g_vertex, self.x_centre, n, m)
            )
        weights = terms.side_weights(c, self.u_k, n, self.c_star, PACKED, self._inflow_empty)
        room = (self.c_star - c) / (self.c_star * self._dt_c)
        self.f_packing = fem.form(terms.packing_operator(pp, q, self.D, weights, self.scale, n, m))
        self.f_packing_rhs = fem.form(
            terms.packing_rhs(self.u_hat, q, weights, room, self.scale, n, m)
        )
        self.f_outflow = fem.form(terms.donor_outflow(c, self.u, q, n, m))
        self.f_out_rate = fem.form(terms.outflow_rate(self._u_out, q, n, m))
        self.f_divergence = fem.form(ufl.div(uu) * q * m.dx)
        self.f_volume = fem.form(q * m.dx)
        self.f_mass = fem.form(self.gamma * c * m.dx)
        x = ufl.SpatialCoordinate(self.mesh)
        wx, wy = self.lab((self.weight_gx, self.weight_gy))
        self.f_potential = fem.form(-self.gamma * c * (wx * x[0] + wy * x[1]) * m.dx)

    def _build_geometry(self) -> None:
        V = self.V
        tdim = self.mesh.topology.dim
        self.mesh.topology.create_connectivity(tdim - 1, tdim)
        walls = dolfinx.mesh.exterior_facet_indices(self.mesh.topology)
        wall_dofs = fem.locate_dofs_topological(V, tdim - 1, walls)
        self.bc = fem.dirichletbc(fem.Function(V), wall_dofs)  # no flux through walls
        self.inner = np.ones(V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts)
        self.inner[wall_dofs] = 0.0
        self.length = 1.0 / self._assemble(self.f_inv_length)  # |e| (m)
        self._sides_cells = tuple(self._facet_cells(f) for f in (self.f_cell_from, self.f_cell_to))
        self._opposite = self._opposite_facets() if self._inflow_empty is not None else None
        if self.simplex:
            self.mass_geometric = self._two_point_mass()  # d_e/|e|
        else:
            M = dolfinx.fem.petsc.assemble_matrix(self.f_mass_geometric)
            M.assemble()
            self.mass_geometric = self._owned_to_local(M.getDiagonal(), V)  # ΔV_e/|e|^2
            M.destroy()
        self.vol.x.array[:] = self._assemble(self.f_volume)
        self.scale.x.array[:] = self.dt / self.vol.x.array
        lumped = dolfinx.fem.assemble_vector(self.f_lumped_p1)
        lumped.scatter_reverse(dolfinx.la.InsertMode.add)
        lumped.scatter_forward()
        self._lumped_p1 = lumped.array.copy()
        self.gravity_flux = self._flux_of(self.lab((self.gx, self.gy)))  # ∫_e g·n ds
        # the structured helpers (bins, overburden rows, corner, diagnostics) read the
        # channel's own coordinates Rᵀx of the cell centres
        xc = channel_coordinates(self.x_centre.x.array.reshape(-1, 2)[: self._nq], self.frame)
        self._xc = xc
        self.bins = ColumnBins(self.spec.length, self.spec.h, xc[:, 0], self.comm)
        self.B = dolfinx.fem.petsc.assemble_matrix(self.f_divergence)
        self.B.assemble()
        # the bottom-left cell: owner rank and local index, for corner_pressure
        key = xc[:, 0] + xc[:, 1] if xc.size else np.array([np.inf])
        k = int(np.argmin(key))
        best = self.comm.allreduce((float(key[k]), self.comm.rank), op=MPI.MINLOC)
        self._corner = (best[1], k)

    @property
    def _inflow_empty(self) -> float | None:
        """EMPTY (relative to c*) with the donor inflow rule, ``numerics.fem.inflow``; else None."""
        return EMPTY if self.scene.numerics.fem.inflow == "donor" else None

    def _opposite_facets(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """For each owned facet and each of its two cells (from, to): the cell's opposite facet.

        The held facets of the donor inflow rule (:meth:`_hold_unfed`) need a cell's own motion
        across a facet: the flux through the facet on its other side. RTCF1 has one dof per
        facet in the order of the reference quadrilateral's facets (0: y = 0, 1: x = 0,
        2: x = 1, 3: y = 1), so the opposite of local facet i is 3 − i; checked here on the
        facet midpoints. Returns, per side, the opposite facets' local dofs and the sign that
        turns their dof into the cell's outflow.
        """
        msh, V, Q = self.mesh, self.V, self.Q
        dofs = V.dofmap.list  # (cells, 4)
        cell_of_q = np.empty(Q.dofmap.list.shape[0], dtype=np.int64)
        cell_of_q[Q.dofmap.list[:, 0]] = np.arange(Q.dofmap.list.shape[0])
        # the global number of the cell each facet's positive direction leaves (ghosts too)
        frm = np.rint(self._assemble(self.f_cell_from) * self.length).astype(np.int64)
        number = Q.dofmap.index_map.local_to_global(
            np.arange(Q.dofmap.list.shape[0], dtype=np.int32))
        msh.topology.create_connectivity(2, 1)
        c2f = msh.topology.connectivity(2, 1).array.reshape(-1, 4)
        mid = dolfinx.mesh.compute_midpoints(msh, 2, np.arange(c2f.shape[0], dtype=np.int32))
        fmid = dolfinx.mesh.compute_midpoints(msh, 1, c2f.ravel().astype(np.int32))
        fmid = fmid.reshape(-1, 4, 3)
        if not np.allclose(fmid[:, 0] + fmid[:, 3], 2 * mid) or not np.allclose(
            fmid[:, 1] + fmid[:, 2], 2 * mid):
            raise RuntimeError("fem mesh: the facets 3 − i are not opposite to the facets i")
        nv = self._nv
        out = []
        for cells in self._sides_cells:
            rows = dofs[cell_of_q[cells]]
            pos = np.argmax(rows == np.arange(nv)[:, None], axis=1)
            opp = rows[np.arange(nv), 3 - pos]
            out.append((opp, np.where(frm[opp] == number[cells], 1.0, -1.0)))
        return tuple(out)

    def _hold_unfed(self) -> None:
        """The facets that carry no material held to their cell's motion (the FV's ``_hold_unfed``).

        With the donor inflow rule only: a facet whose donor (for its flux's sign, in the
        fractions after the transport) holds at most EMPTY c* while its two cells hold more
        carries nothing; its speed is limited to the receiving cell's outflow speed through its
        opposite facet when that goes the same way, else to zero. No speed is raised.
        """
        if self._opposite is None:
            return
        nv, empty = self._nv, EMPTY * self.c_star
        U = self.u.x.array
        u, length = U[:nv], self.length[:nv]
        c_from, c_to = (a[:nv] for a in self._c_sides)
        donor = np.where(u >= 0.0, c_from, c_to)
        unfed = (donor <= empty) & (0.5 * (c_from + c_to) > empty) & (u != 0.0)
        unfed &= self.inner[:nv] > 0
        (opp_from, out_from), (opp_to, out_to) = self._opposite
        into_to = u > 0.0  # the receiving cell: "to" for a positive flux
        opp = np.where(into_to, opp_to, opp_from)
        beyond = np.where(into_to, out_to, out_from) * U[opp] / self.length[opp]
        # compared as fluxes (dof units): through speeds, sign(u) held length could exceed |u|
        # by an ulp
        held = np.minimum(np.maximum(beyond, 0.0) * length, np.abs(u))
        U[:nv] = np.where(unfed, np.sign(u) * held, u)
        self.u.x.scatter_forward()

    def _two_point_mass(self) -> np.ndarray:
        """Geometric two-point facet mass d_e/|e| on triangles (local array; 1 on walls).

        d_e = (x_to − x_from)·n_e, the distance between the circumcentres of the two cells
        beside e along its normal (the covolume / C-grid mass M_e = |e| (ρ_from h_from +
        ρ_to h_to) in dof units, module docs), split at the facet into the two half
        distances h_from, h_to from each circumcentre to the facet (``_half_mass``, /|e|), so
        that each half carries its own cell's density: a packed cell under an empty one then
        holds its exact hydrostatic pressure γ c* |g| h at its circumcentre. A half is
        clipped to [0.05, 0.95] d_e (an obtuse angle opposite the facet puts the
        circumcentre beyond it). On a Delaunay mesh the segment joining the circumcentres is
        normal to the facet and d_e > 0. An edge of the embedded column outline need not be
        Delaunay (a constrained edge: d_e <= 0 possible); there d_e is floored at 0.1 of the
        normal distance of the two centroids (``two_point_floored`` in :meth:`describe`; 1
        of 6884 facets of ``sloped-set1`` at h = 2 cm, 2 of the 1 cm dam break), which
        breaks the exact hydrostatics on that facet only. The structured ``"tri"`` mesh, with
        d_e = 0 on every diagonal, is refused before (:func:`check_supported`).
        """
        msh, Q, nv = self.mesh, self.Q, self._nv
        x = msh.geometry.x[:, :2]
        cells = x[msh.geometry.dofmaps[0]]
        a, b, c = cells[:, 0], cells[:, 1], cells[:, 2]
        d = 2.0 * (
            a[:, 0] * (b[:, 1] - c[:, 1])
            + b[:, 0] * (c[:, 1] - a[:, 1])
            + c[:, 0] * (a[:, 1] - b[:, 1])
        )
        aa, bb, cc = (np.einsum("ij,ij->i", z, z) for z in (a, b, c))
        centre = np.column_stack(
            [
                (aa * (b[:, 1] - c[:, 1]) + bb * (c[:, 1] - a[:, 1]) + cc * (a[:, 1] - b[:, 1]))
                / d,
                (aa * (c[:, 0] - b[:, 0]) + bb * (a[:, 0] - c[:, 0]) + cc * (b[:, 0] - a[:, 0]))
                / d,
            ]
        )
        by_dof = np.empty_like(centre)
        by_dof[Q.dofmap.list[:, 0]] = centre
        # unit normal of every facet in its dof direction (from → to): RT dofs of e_x, e_y
        normal = np.column_stack(
            [self._flux_of((1.0, 0.0), snap=False), self._flux_of((0.0, 1.0), snap=False)]
        )[:nv]
        normal /= self.length[:nv, None]
        frm, to = self._sides_cells
        dist = np.einsum("ij,ij->i", by_dof[to] - by_dof[frm], normal)
        self.cell_points = by_dof[: self._nq]  # circumcentres of the owned cells (m)
        inner = self.inner[:nv] > 0
        centroid = np.empty_like(centre)
        centroid[Q.dofmap.list[:, 0]] = cells.mean(axis=1)
        floor = 0.1 * np.einsum("ij,ij->i", centroid[to] - centroid[frm], normal)
        floored = inner & (dist < floor)
        self.two_point_floored = self.comm.allreduce(int(np.count_nonzero(floored)), op=MPI.SUM)
        dist = np.where(floored, floor, dist)
        mid = self._flux_of_field(lambda x: x[:2])[:nv] / self.length[:nv]  # x_mid·n_e
        half = np.clip(mid - np.einsum("ij,ij->i", by_dof[frm], normal), 0.05 * dist, 0.95 * dist)
        halves = []
        for part in (half, dist - half):
            self._work_v.x.array[:nv] = np.where(inner, part, 0.5) / self.length[:nv]
            self._work_v.x.scatter_forward()
            halves.append(self._work_v.x.array.copy())
        self._half_mass = tuple(halves)
        return np.where(self.inner > 0, halves[0] + halves[1], 1.0)

    def _build_solvers(self) -> None:
        self.A = dolfinx.fem.petsc.create_matrix(self.f_momentum)
        # f_momentum assembled from facet arrays on quadrilaterals (the form defines it and is
        # the check, tests/fem/test_facet_transport.py); None: the UFL assembly
        self.transport = None
        if facet_transport.ENABLED and not self.simplex and self.FACET_TRANSPORT:
            visc = self.collisions.viscosity if self.collisions is not None else None
            self.transport = facet_transport.FacetTransport(
                self, self.g_centre, self.g_vertex, visc
            )
            self.transport.attach(self.A)
        self._diag = self.A.createVecLeft()
        self._rhs = self.A.createVecLeft()
        self._sol = self.A.createVecRight()
        prefix, opts = _options(self.scene, "predictor")
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(self.A)
        set_options(prefix, opts, ksp.setFromOptions)
        self.ksp = ksp
        self.L = dolfinx.fem.petsc.create_matrix(self.f_packing)
        prefix, opts = _options(self.scene, "packing")
        self.lcp = BoundedVI(self.L, prefix, opts, tol=PACKING_TOL, cached=True)
        self._bt_p = self.B.createVecRight()

    def _build_friction(self, facet_tags) -> None:
        prefix, opts = _options(self.scene, "friction")
        self.friction = LinkFriction(
            self._P1,
            self.V,
            self.bc,
            self.m,
            facet_tags,
            self.tan_phi,
            self.tan_phi_wall,
            prefix,
            opts,
            tol=FRICTION_TOL * TOL_VELOCITY,
            frame=self.frame,
        )
        self._build_overburden()
        self._u_fric = fem.Function(self.V)

    def _build_viscous(self, facet_tags) -> None:
        """The tensor form's implicit viscous step (:mod:`femgran.fem.viscous`)."""
        scene, sp = self.scene, self.scene.species[0]
        num = scene.numerics.fem
        eta_min = num.viscosity_floor
        if eta_min is None:  # grain scale ρ √g d^(3/2) with the packed bulk density
            eta_min = float(
                viscosity_floor(self.gamma * self.c_star, sp.diameter, scene.physics.gravity)
            )
        params = {
            "coulomb": scene.physics.coulomb,
            "mu_s": self.tan_phi,
            "mu_wall": self.tan_phi_wall,
            "rheology": scene.physics.rheology if self.tan_phi > 0 else "coulomb",
            "dmu": scene.physics.mu_i.dmu,
            "i0": scene.physics.mu_i.i0,
            "diameter": sp.diameter,
            "grain_density": self.gamma,
            "c_star": self.c_star,
            "eta_min": eta_min,
            "eta_max": num.viscosity_cap,
            "delta": num.sign_width,
            "h": self.spec.h,
            "dt": self.dt,
            "wall": scene.boundary.solid_wall,
        }
        prefix, opts = _options(scene, "rheology")
        self.viscous = ViscousStep(self.V, self.bc, self.m, facet_tags, params, prefix, opts)
        self._build_overburden()
        self._u_fric = fem.Function(self.V)

    def _build_overburden(self) -> None:
        if self.simplex:
            self._build_cell_heights()
            return
        counts = structured_counts(self.spec)
        dy = self.spec.height / counts["ny"]
        row = np.clip((self._xc[:, 1] / dy).astype(np.int64), 0, counts["ny"] - 1)
        self._overburden = Overburden(
            self.bins.index, row, (counts["nx"], counts["ny"]), dy, self.comm
        )
        self._dy = dy
        self._half_dy = 0.5 * dy  # centre to base of a cell (m)
        self._weight_g = -self.weight_gy  # |g| of the weight along the rows (m/s²)

    def _build_cell_heights(self) -> None:
        """On triangles: each cell's depth below its centre and the fill of the cells above.

        Without rows or columns the structured helpers are replaced by cell-local ones, along
        the weight's direction ĝ = g/|g| (lab frame): the half height ``_half_dy`` of a cell,
        max over its vertices of ĝ·(x_v − x_K) (centroid to lowest vertex; Δy/2 on a
        rectangle), and the fraction "above" a cell, the mean c of the neighbours across its
        facets that face up (n·ĝ < 0), weighted by |e| (n·(−ĝ)), 0 across the top wall
        (:meth:`_cells_above`).
        """
        msh = self.mesh
        g = self.lab((self.weight_gx, self.weight_gy))
        self._weight_g = float(np.hypot(*g))
        down = g / self._weight_g
        x = msh.geometry.x[:, :2]
        nq = self._nq
        cells = x[msh.geometry.dofmaps[0]]
        order = self.Q.dofmap.list[:, 0]
        depth = np.empty(len(order))
        centre = cells.mean(axis=1)
        depth[order] = np.max(np.einsum("ijk,k->ij", cells - centre[:, None, :], down), axis=1)
        self._half_dy = depth[:nq]
        n = ufl.FacetNormal(msh)
        q = ufl.TestFunction(self.Q)
        up = ufl.as_vector([float(-down[0]), float(-down[1])])
        wp = ufl.max_value(ufl.dot(n("+"), up), 0.0)
        wm = ufl.max_value(ufl.dot(n("-"), up), 0.0)
        m = self.m
        self.f_above = fem.form((wp * self.c("-") * q("+") + wm * self.c("+") * q("-")) * m.dS)
        self._up_length = self._assemble(
            fem.form(
                (wp * q("+") + wm * q("-")) * m.dS + ufl.max_value(ufl.dot(n, up), 0.0) * q * m.ds
            )
        )[:nq]

    def _bed_load(self, c: np.ndarray) -> np.ndarray:
        """The weight above the owned bed vertices on triangles, as a normal stress (Pa).

        The grains' weight per unit horizontal length in the vertex's column bin
        (:class:`~femgran.fem.mesh.ColumnBins`, width ≈ h: Σ γ c |g| |K| / Δx of the cells whose
        centroid is in it) times the bed's cos²θ at the vertex (n_y², the normal component
        per unit bed length): ρ g H cos²θ under a layer of vertical thickness H. It replaces
        the structured overburden rows; it is smoothed over a bin (a block's end, a steep
        front) and quasi-static. The viscous step loads the bed by the larger of it and
        p + the half cell's weight.
        """
        weight = (
            self.bins.integrate(self.gamma * c * self._weight_g * self.vol.x.array[: self._nq])
            / self.bins.dx
        )
        vx = channel_coordinates(self.viscous.vertex_x, self.frame)[:, 0]
        index = np.clip((vx / self.bins.dx).astype(np.int64), 0, self.bins.n - 1)
        return weight[index]

    def _cells_above(self) -> np.ndarray:
        """Mean c across the upward-facing facets of every owned cell (triangles)."""
        return self._assemble(self.f_above)[: self._nq] / self._up_length

    def _friction_pressure(self, p_owned: np.ndarray) -> np.ndarray:
        """Pressure that loads friction (Pa, owned cells): p, or the overburden where larger.

        The tensor form's viscosity is loaded by p, or in loose surface cells by the weight of
        their own grains (:func:`femgran.fem.viscous.rheology_pressure`): the overburden,
        twice the mean stress at a free face, holds the collapsing column.
        """
        c = self.c.x.array[: self._nq]
        rho_g = self.gamma * c * (-self.weight_gy)
        if self.viscous is not None and self.simplex:
            return rheology_pressure(
                p_owned,
                self._cells_above(),
                self.gamma * c * self._weight_g,
                2.0 * self._half_dy,
                self.c_star,
            )
        if self.viscous is not None:
            return rheology_pressure(
                p_owned, cell_above(self._overburden, c), rho_g, self._dy, self.c_star
            )
        return np.maximum(p_owned, self._overburden(rho_g))

    # ------------------------------------------------------------------------------------------
    # the lab frame of geometry.rotation
    def lab(self, vector) -> np.ndarray:
        """Lab components R·v of a vector ``v`` given in the channel's own frame."""
        return self.frame @ np.asarray(vector, dtype=float)

    def _channel_points(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Channel coordinates (x, y) of interpolation points ``x`` (3, n) in the lab frame."""
        xy = channel_coordinates(x.T, self.frame)
        return xy[:, 0], xy[:, 1]

    def _flux_of_field(self, field) -> np.ndarray:
        """∫_e v·n ds of the field ``v = field(x)`` (RT interpolation) on every local facet."""
        g = fem.Function(self.V)
        g.interpolate(field)
        return g.x.array * self.inner

    def _flux_of(self, vector, snap: bool = True) -> np.ndarray:
        """∫_e v·n ds of a constant lab vector v on every local facet (|v| m), 0 on walls.

        Where v is parallel to the facet the flux is round-off of the coordinates (gmsh's
        slightly tilted facets, a ``geometry.rotation``): it is snapped to the exact zero, so
        that a column under vertical gravity gets no sideways push on any frame.
        """
        g = fem.Function(self.V)
        vx, vy = (float(v) for v in vector)
        g.interpolate(lambda x: np.vstack([np.full_like(x[0], vx), np.full_like(x[0], vy)]))
        flux = g.x.array * self.inner
        if not snap:
            return flux
        small = np.abs(flux) < ROUND_OFF_FLUX * math.hypot(vx, vy) * self.length
        return np.where(small, 0.0, flux)

    # ------------------------------------------------------------------------------------------
    # small helpers on local (owned + ghost) arrays
    def _owned_to_local(self, vec: PETSc.Vec, space) -> np.ndarray:
        f = fem.Function(space)
        f.x.array[: space.dofmap.index_map.size_local] = vec.getArray(readonly=True)
        f.x.scatter_forward()
        return f.x.array.copy()

    def _assemble(self, form) -> np.ndarray:
        b = dolfinx.fem.assemble_vector(form)
        b.scatter_reverse(dolfinx.la.InsertMode.add)
        b.scatter_forward()
        return b.array.copy()

    def _facet_cells(self, form) -> np.ndarray:
        """Local cell index on one side of every owned facet, from a probe of cell numbers."""
        number = np.rint(self._assemble(form)[: self._nv] * self.length[: self._nv])
        local = self.Q.dofmap.index_map.global_to_local(number.astype(np.int64))
        if np.any(local < 0):  # an owned facet always has both its cells (shared-facet ghosts)
            raise RuntimeError("fem mesh: a cell beside an owned facet is not on this rank")
        return local

    def _facet_fractions(self) -> tuple[np.ndarray, np.ndarray]:
        """Fractions c of the cells each facet's positive direction leaves and enters."""
        out = []
        for cells in self._sides_cells:
            w = self._work_v.x
            w.array[: self._nv] = self.c.x.array[cells]
            w.scatter_forward()
            out.append(w.array.copy())
        return out[0], out[1]

    @staticmethod
    def _upwind(sides, U) -> np.ndarray:
        c_from, c_to = sides
        return np.where(U >= 0.0, c_from, c_to)

    def _max(self, local: np.ndarray, initial: float = 0.0) -> float:
        return self.comm.allreduce(float(np.max(local, initial=initial)), op=MPI.MAX)

    def _sum(self, local: np.ndarray) -> float:
        return self.comm.allreduce(float(np.sum(local)), op=MPI.SUM)

    # ------------------------------------------------------------------------------------------
    # diagnostics of the state (collective)
    def species_names(self) -> list[str]:
        """Names of the simulated species."""
        return [self.scene.species[0].name]

    def masses(self) -> list[float]:
        """Mass of every simulated species (kg per metre of depth)."""
        return [self.comm.allreduce(fem.assemble_scalar(self.f_mass), op=MPI.SUM)]

    def deposit_profile(self) -> tuple[np.ndarray, np.ndarray]:
        """Bin-centre x (m) and deposit thickness h(x) = ∫ c dy / c* (m), bins of width ≈ h."""
        cv = self.c.x.array[: self._nq] * self.vol.x.array[: self._nq]
        return self.bins.x.copy(), self.bins.integrate(cv) / (self.bins.dx * self.c_star)

    def kinetic_energy(self) -> float:
        """Kinetic energy per metre of depth (J/m).

        ½ Σ_e γ c_up ΔV_e u_e² (facet masses by donor), with a fluid plus
        ½ Σ_e γ0 (1 − c̄) ΔV_e u0_e².
        """
        nv = self._nv
        U = self.u.x.array[:nv]
        c_up = self._upwind(tuple(s[:nv] for s in self._c_sides), U)
        ke = 0.5 * self.gamma * self._sum(c_up * self.mass_geometric[:nv] * U**2)
        if self.fluid is not None:
            ke += self.fluid.kinetic_energy()
        return ke

    def potential_energy(self) -> float:
        """Potential energy −∫ ρ g·x dV per metre of depth (J/m), relative to the origin."""
        return self.comm.allreduce(fem.assemble_scalar(self.f_potential), op=MPI.SUM)

    def max_speed(self) -> float:
        """Largest facet normal speed where material moves (donor c above 1 % of c*) (m/s)."""
        nv = self._nv
        U = self.u.x.array[:nv]
        c_up = self._upwind(tuple(s[:nv] for s in self._c_sides), U)
        speed = np.abs(U) / self.length[:nv]
        return self._max(np.where(c_up > MOVING * self.c_star, speed, 0.0))

    def overshoot(self) -> float:
        """Largest c − c* (<= 0 when no cell is overfilled)."""
        return self._max(self.c.x.array[: self._nq], initial=-np.inf) - self.c_star

    def corner_pressure(self) -> float:
        """Packing pressure in the bottom-left cell (Pa)."""
        rank, k = self._corner
        value = float(self.p.x.array[k]) if self.comm.rank == rank else 0.0
        return self.comm.allreduce(value, op=MPI.SUM)

    def describe(self) -> dict:
        """Run-contract metadata of the discretisation."""
        nv = self.V.dofmap.index_map.size_global
        nq = self.Q.dofmap.index_map.size_global
        if self.simplex:
            element, grid = "rt0-dg0 (RT1 velocity on triangles, DG0 c and p)", None
        else:
            counts = structured_counts(self.spec)
            element = "rt0-dg0 (RTCF1 velocity, DQ0 c and p)"
            grid = [counts["nx"], counts["ny"]]
        out = {
            "cells": nq,
            "dofs": nv + 2 * nq,
            "element": element,
            "mesh": self.scene.geometry.mesh,
            "two_point_floored": getattr(self, "two_point_floored", None),
            "h": self.spec.h,
            "grid": grid,
            "ranks": self.comm.size,
            "friction": (
                "projection"
                if self.friction is not None
                else "regularised"
                if self.viscous is not None
                else "none"
            ),
            "coulomb": self.scene.physics.coulomb,
            "rotation": self.scene.geometry.rotation,
        }
        if self.fluid is not None:
            out["dofs"] += self.fluid.dofs()
            out["fluid"] = self.scene.physics.fluid
        return out

    def paraview_writer(self, out):
        """VTX (ADIOS2 BP4) and VTK (.pvd) time series of c, p and the cell-centre velocity."""
        from femgran.fem.output import FEMParaView

        return FEMParaView(self, out)

    # ------------------------------------------------------------------------------------------
    def step(self) -> StepInfo:
        """Advance one time step Δt; raises :class:`SolverDiverged` on failure.

        When the corrected velocities would take more from a cell than it holds (outflow
        Courant number above 1, which would make c negative), the step is redone as two half
        steps, recursively ``numerics.fem.max_halvings`` times, as the FV backend does (0:
        never; the run then stops with the Courant number in the message). A step whose
        packing or friction VI does not converge (:class:`SubSolveFailed`) is halved alike. A
        step (or half step) whose starting velocities already exceed the Courant limit
        (:meth:`start_courant`) is split without being tried, as in the FV backend.
        """
        if self.fluid is not None and not self.fluid._initialised:
            self.fluid._initialise_pressures()  # before any state is saved for a redo
        base = self.dt
        try:
            return self._advance(base, 0)
        finally:
            self._set_dt(base)

    def _advance(self, dt: float, level: int) -> StepInfo:
        halvings = self.scene.numerics.fem.max_halvings
        if level < halvings and (self.start_courant(dt) > 1.0 + 1e-9
                                 or self.start_collisional(dt) > COLLISIONAL_LIMIT):
            return halves(self, dt, level)  # the velocities already exceed a limit
        self._set_dt(dt)
        state = self._save()
        t0 = time.perf_counter()
        try:
            return self._single_step()
        except (_CourantExceeded, SubSolveFailed) as exc:
            rejected = time.perf_counter() - t0  # the attempt's work, redone as two halves
            if level >= halvings:
                if isinstance(exc, SubSolveFailed):
                    raise SolverDiverged(
                        f"{exc.detail}, even at Δt/{2**level}",
                        exc.t,
                        exc.step,
                        exc.field,
                        exc.where,
                    ) from None
                raise SolverDiverged(
                    f"outflow Courant number {exc.courant:.3g} > 1 even at Δt/{2**level}",
                    self.t,
                    self.n,
                    "c",
                    exc.cell,
                ) from None
            self._restore(state)
            info = halves(self, dt, level)
            info.timings["rejected"] = info.timings.get("rejected", 0.0) + rejected
            return info

    def start_courant(self, dt: float) -> float:
        """The outflow Courant number at ``dt`` of the velocities the next step starts from."""
        return self._courant_number(self.u.x.array, self.c.x.array, dt)[0]

    def start_collisional(self, dt: float) -> float:
        """The collisional pressure's step number Θ at ``dt`` of the state the step starts from.

        As the FV backend's (:meth:`femgran.fv.solver.FVSolver.start_collisional`); 0 without
        the collisional stress.
        """
        return self.collisions.number(dt) if self.collisions is not None else 0.0

    def _set_dt(self, dt: float) -> None:
        """Δt of the next (sub)step, in the solver and in its compiled forms."""
        self.dt = dt
        self._dt_c.value = dt
        self.scale.x.array[:] = dt / self.vol.x.array

    def _save(self):
        """The state a step changes, to redo it as two half steps (Courant halving)."""
        fluid = self.fluid._save() if self.fluid is not None else None
        return (
            self.c.x.array.copy(),
            self.u.x.array.copy(),
            self.p.x.array.copy(),
            self._c_sides,
            self._lam,
            self.t,
            self.n,
            fluid,
        )

    def _restored(self) -> None:
        self._c_sides = self._facet_fractions()
        self._set_dt(self.dt)

    def layout(self) -> dict[str, np.ndarray]:
        """This rank's part of the mesh: its local cells and a checksum of their centres."""
        xc = self.x_centre.x.array
        return {
            "cells": np.array(xc.size // 2),
            "centres": np.array(np.dot(xc, np.arange(1, xc.size + 1) % 7 + 1.0)),
        }

    def _restore(self, state) -> None:
        """Go back to a state from :meth:`_save`."""
        c, u, p, self._c_sides, self._lam, self.t, self.n, fluid = state
        self.c.x.array[:], self.u.x.array[:], self.p.x.array[:] = c, u, p
        if fluid is not None:
            self.fluid._restore(fluid)

    def _courant(self, U: np.ndarray, c_old: np.ndarray) -> None:
        """Raise :class:`_CourantExceeded` where the transport would empty a cell too fast.

        That is, where the facet velocities ``U`` (local array) would take more than a cell
        holds in one step: outflow Courant number above 1.
        """
        worst, courant = self._courant_number(U, c_old, self.dt)
        if worst > 1.0 + 1e-9:
            raise _CourantExceeded(worst, self._where(courant, np.argmax))

    def _courant_number(self, U: np.ndarray, c: np.ndarray, dt: float):
        """The outflow Courant number at ``dt`` of the facet velocities ``U`` (local array).

        Returns its largest value over the cells holding material (above ``COURANT_TRACE`` c*,
        all ranks) and its values at the owned cells.
        """
        self._u_out.x.array[:] = U
        rate = self._assemble(self.f_out_rate)[: self._nq]
        held = c[: self._nq] > COURANT_TRACE * self.c_star  # not the traces (as the FV)
        courant = np.where(held, dt * rate / self.vol.x.array[: self._nq], 0.0)
        return self._max(courant, initial=0.0), courant

    def _single_step(self) -> StepInfo:
        """One step of the current Δt (:meth:`step` halves it where the transport needs)."""
        if self.fluid is not None:  # both phases: femgran.fem.fluid
            return self.fluid.step()
        info = StepInfo()
        tim = info.timings
        t0 = time.perf_counter()
        sides = self._c_sides  # of c_old
        mass = self._face_mass(sides)
        self._mass_fluxes(sides, mass)
        source = self.collisions.update() if self.collisions is not None else None
        self._predict(mass, source=source)
        t1 = time.perf_counter()
        tim["predictor"] = t1 - t0
        # SIMPLEC: velocity per unit pressure difference, exact for a uniform correction
        self.D.x.array[:] = self.inner * self.dt / mass
        U0 = self.u_hat.x.array.copy()
        uk = self.u.x.array.copy()
        pk = self.p.x.array[: self._nq].copy()
        lam = self._lam
        friction, viscous = self.friction, self.viscous
        if friction is not None or viscous is not None:
            half_weight = self.gamma * self.c.x.array[: self._nq] * self._weight_g * self._half_dy
            p_load = self._friction_pressure(pk)
        if friction is not None:
            friction.set_masses((self.inner / mass)[: self._nv])
        tim["friction"] = 0.0
        for k in range(1, MAX_ITERATIONS + 1):
            self.u_k.x.array[:] = uk
            us = U0
            if friction is not None:  # Coulomb shear for the current pressure field
                tf = time.perf_counter()
                gp = self._correction(pk)
                self._u_fric.x.array[:] = U0 + gp
                lam, res = friction.project(
                    self._u_fric.x.petsc_vec, friction.link_load(p_load, half_weight), self.dt, lam
                )
                if not res.converged:
                    raise SubSolveFailed(
                        f"friction projection not converged: natural residual {res.error:.2e}"
                        f" m/s after {res.iterations} SNES VI iterations (reason {res.reason})",
                        self.t,
                        self.n,
                        "friction",
                    )
                self._u_fric.x.scatter_forward()
                us = self._u_fric.x.array - gp  # the friction impulse, without the pressure
                info.friction_iterations += res.iterations
                tim["friction"] += time.perf_counter() - tf
            if viscous is not None:  # the tensor form: implicit viscous step, η of the iterate
                tf = time.perf_counter()
                us = self._viscous_step(U0, uk, pk, p_load, half_weight, mass, k <= self.picard)
                info.friction_iterations += 1
                tim["friction"] += time.perf_counter() - tf
            self.u_hat.x.array[:] = us  # the LCP's predicted velocity
            un, pk, lcp_it = self._pressure(us, pk)
            info.lcp_iterations += lcp_it
            if friction is not None or viscous is not None:
                p_load = self._friction_pressure(pk)
            moving = self._upwind(sides, un) > EMPTY * self.c_star
            change = self._max((np.abs(un - uk) / self.length)[: self._nv][moving[: self._nv]])
            uk = un
            info.iterations, info.velocity_change = k, change
            if change < TOL_VELOCITY and k > 1:
                break
        else:
            info.converged = False
        t2 = time.perf_counter()
        tim["pressure"] = t2 - t1 - tim["friction"]
        # (viii) donor-cell transport with the corrected velocities
        old = (
            self.c.x.array.copy(),
            self.u.x.array.copy(),
            self.p.x.array.copy(),
            sides,
            self._lam,
        )
        # facets with (almost) no material on either side carry no momentum: reset them, or
        # massless velocities grow without bound; a facet with material on one side keeps its
        # velocity (the upper half of a falling top cell moves with it), as in the FV scheme
        self.u.x.array[:] = np.where(0.5 * (sides[0] + sides[1]) > EMPTY * self.c_star, uk, 0.0)
        self._courant(self.u.x.array, old[0])
        self.p.x.array[: self._nq] = pk
        self.p.x.scatter_forward()
        outflow = self._assemble(self.f_outflow)
        self.c.x.array[:] = self.c.x.array - self.dt * outflow / self.vol.x.array
        self._c_sides = self._facet_fractions()
        self._hold_unfed()
        t3 = time.perf_counter()
        tim["transport"] = t3 - t2
        self.t += self.dt
        self.n += 1
        try:
            self._check()
        except SolverDiverged:
            self.c.x.array[:], self.u.x.array[:], self.p.x.array[:], self._c_sides = old[:4]
            self._lam = old[4]
            raise
        self._lam = lam
        tim["checks"] = time.perf_counter() - t3
        return info

    # -- sub-steps --------------------------------------------------------------------------------
    def _face_mass(self, sides) -> np.ndarray:
        """Lumped facet mass M_e = max(mean γc, floor) ΔV_e/|e|² (dof units); 1 on walls."""
        if self.simplex:  # each half of the two-point mass with its own cell's density
            a, b = self._half_mass
            mass = self.gamma * (sides[0] * a + sides[1] * b)
            mass = np.maximum(mass, MASS_FLOOR * self.gamma * self.c_star * self.mass_geometric)
            return np.where(self.inner > 0, mass, 1.0)
        rho = 0.5 * self.gamma * (sides[0] + sides[1])
        rho = np.maximum(rho, MASS_FLOOR * self.gamma * self.c_star)
        return np.where(self.inner > 0, rho * self.mass_geometric, 1.0)

    def _mass_fluxes(self, sides, mass) -> None:
        """Facet mass fluxes G = γ c_up U of the old state, at cell centres and at vertices."""
        U = self.u.x.array
        self.G.x.array[:] = self.gamma * self._upwind(sides, U) * U
        if self.simplex:  # the simplex transport reads G itself
            return
        self.g_centre.interpolate(self.G)
        self.g_vertex.x.array[:] = self._assemble(self.f_g_vertex) / self._lumped_p1

    def _predict(self, mass, U_old=None, gravity_flux=None, source=None) -> None:
        """(iii) (M/Δt + A(G)) Û = M (U°/Δt + I_h g) + S, walls Û = 0.

        ``U_old`` and ``gravity_flux`` (local arrays) default to u and the solids' gravity; a
        species of :class:`~femgran.fem.species.FEMMixture` passes its own. ``source`` S: the
        explicit collisional force (:meth:`.collisions.CollisionalStress.update`), or None;
        with collisions A(G) holds their conductances.
        """
        U_old = self.u.x.array if U_old is None else U_old
        gravity_flux = self.gravity_flux if gravity_flux is None else gravity_flux
        A = self.A
        facet_transport.assemble_transport(A, self.transport, self.f_momentum, self.bc)
        nv = self._nv
        m_dt = (self.inner * mass / self.dt)[:nv]
        self._diag.setArray(m_dt)
        A.setDiagonal(self._diag, addv=PETSc.InsertMode.ADD_VALUES)
        rhs = self.inner * mass * (U_old / self.dt + gravity_flux)
        if source is not None:
            rhs = rhs + source
        self._rhs.setArray(rhs[:nv])
        self.ksp.solve(self._rhs, self._sol)
        reason = self.ksp.getConvergedReason()
        if reason < 0:
            raise SolverDiverged(
                f"momentum predictor: KSP diverged (reason {reason})", self.t, self.n, "u"
            )
        self.u_hat.x.array[:nv] = self._sol.getArray(readonly=True)
        self.u_hat.x.scatter_forward()

    def _viscous_step(self, U0, uk, pk, p_load, half_weight, mass, update: bool) -> np.ndarray:
        """(M/Δt + K(η) + W(β)) (U + G p) = M (Û + G p)/Δt.

        The pressure correction G p = D Bᵀp of the last iterate is added before and removed
        after the viscous solve (as for the friction projection): the viscosity then acts on
        the velocity the packing will leave, not on the predictor's uniform fall.

        η and β are those of the last iterate (u_k, p_k), updated (``update``) in the first
        :data:`PICARD_ITERATIONS` iterations of step (xi) and then frozen, so that the later
        iterations converge the packing with one factorisation. Measured on the launched
        block (tests/fem/test_tensor_rheology.py, deceleration against g tan φ = 4.785
        m/s²): one update per step (η of the last time step) 5.82 — material newly reaching
        the bed sticks with β = μp/δ_w and drags the block through η_max; 2 updates 4.81,
        3: 4.77, 5: 4.74; updating in every iteration 4.77 but the Picard iterates of the
        regularised law then oscillate at the block's ends and step (xi) runs to its 50
        iterations (10× the cost).
        """
        gp = self._correction(pk)
        nv = self._nv
        m_dt = (self.inner * mass / self.dt)[:nv]
        if update:
            self._u_fric.x.array[:] = uk
            # the walls' Coulomb term is loaded by the weight above (the bed's normal
            # stress) as the projection's: by p, a launched block decelerates at 3.85 m/s²
            # instead of g tan φ = 4.78 (its dilating ends carry no p)
            c = self.c.x.array[: self._nq]
            p_bed = None
            if self.simplex:  # no columns: the load of η, and the weight above at the bed
                p_wall, p_bed = p_load, self._bed_load(c)
            else:
                p_wall = np.maximum(pk, self._overburden(self.gamma * c * (-self.weight_gy)))
            self.viscous.update(self._u_fric, p_load, c, half_weight, m_dt, p_wall, p_bed)
        sol, reason = self.viscous.solve(m_dt * (U0 + gp)[:nv])
        if reason < 0:
            raise SolverDiverged(
                f"viscous step: KSP diverged (reason {reason})", self.t, self.n, "u"
            )
        self._u_fric.x.array[:nv] = sol
        self._u_fric.x.scatter_forward()
        us = self._u_fric.x.array - gp
        # the direct solve leaves round-off (1e-17 m/s) where the velocity is zero, e.g. on a
        # facet between a resting cell and an empty one; its sign would pick the donor of the
        # packing weights and of the transport, so that runs differing by round-off (serial
        # and parallel LU) part at a discrete event: snap it to the exact zero
        return np.where(np.abs(us) < ROUND_OFF_SPEED * self.length, 0.0, us)

    def _pressure(self, U_hat, p_owned) -> tuple[np.ndarray, np.ndarray, int]:
        """(vi) the packing LCP for the weights of the current iterate; returns U(p), p."""
        L = self.L
        L.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(L, self.f_packing)
        L.assemble()
        q = self._assemble(self.f_packing_rhs)
        self.lcp.q.setArray(q[: self._nq])
        # cells with no donor weight beside them cannot carry pressure: held at p = 0
        candidates = L.getDiagonal().getArray(readonly=True) > 0.0
        p_owned = p_owned.copy()
        res = self.lcp.solve(
            p_owned, np.zeros_like(p_owned), np.where(candidates, PETSc.INFINITY, 0.0)
        )
        if not res.converged:
            raise SubSolveFailed(
                f"packing complementarity not reached: error {res.error:.2e} after"
                f" {res.iterations} SNES VI iterations (reason {res.reason})",
                self.t,
                self.n,
                "p",
            )
        return U_hat + self._correction(p_owned), p_owned, res.iterations

    def _correction(self, p_owned: np.ndarray) -> np.ndarray:
        """SIMPLEC velocity correction D Bᵀp of the owned pressures (local array)."""
        return self.D.x.array * self._bt(p_owned)

    def _bt(self, p_owned: np.ndarray) -> np.ndarray:
        """Bᵀp per facet for the owned cell pressures (Pa): the force −ΔV ∇p (local array)."""
        self._p_work.x.array[: self._nq] = p_owned
        self._p_work.x.scatter_forward()
        self.B.multTranspose(self._p_work.x.petsc_vec, self._bt_p)
        self._work_v.x.array[: self._nv] = self._bt_p.getArray(readonly=True)
        self._work_v.x.scatter_forward()
        return self._work_v.x.array.copy()

    # -- checks ---------------------------------------------------------------------------------
    def _check(self) -> None:
        nq, nv = self._nq, self._nv
        for name, arr in (
            ("c", self.c.x.array[:nq]),
            ("u", self.u.x.array[:nv]),
            ("p", self.p.x.array[:nq]),
        ):
            bad = self.comm.allreduce(int(np.count_nonzero(~np.isfinite(arr))), op=MPI.SUM)
            if bad:
                raise SolverDiverged(f"{bad} non-finite values", self.t, self.n, name)
        c = self.c.x.array[:nq]
        hi, lo = self._max(c, -np.inf), -self._max(-c, -np.inf)
        if hi - self.c_star > BOUNDS_TOL * self.c_star:
            raise SolverDiverged(
                f"volume fraction {hi:.4f} above the packing c* = {self.c_star:g} beyond"
                f" {BOUNDS_TOL:.0%}",
                self.t,
                self.n,
                "c",
                self._where(c, np.argmax),
            )
        if lo < -BOUNDS_TOL * self.c_star:
            raise SolverDiverged(
                f"negative volume fraction {lo:.3g} (time step too large for the donor-cell"
                " transport?)",
                self.t,
                self.n,
                "c",
                self._where(c, np.argmin),
            )
        check_energy(self, self._energy_scale, self._cell_mass)

    def _where(self, values: np.ndarray, pick) -> str:
        """Centre of the cell where ``pick`` (argmax/argmin) is reached, over all ranks."""
        if values.size:
            k = int(pick(values))
            local = (float(values[k]) * (1 if pick is np.argmax else -1), self._xc[k].tolist())
        else:
            local = (-np.inf, [np.nan, np.nan])
        _, (x, y) = max(self.comm.allgather(local), key=lambda item: item[0])
        return f"cell at x = {x:.4f} m, y = {y:.4f} m"
