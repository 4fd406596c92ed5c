"""Which terms a scene switches on, its dimensionless groups, and ``femgran advise``.

"Model no more than a scene needs": :func:`active_terms` lists the labelled terms of the thesis's
equations that a scene's switches turn on (a dry scene has no fluid unknowns at all), and
:func:`advise` recommends the smallest model for a scene from its dimensionless groups (thesis
chapter 4) and the thesis's measured findings (chapter 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from femgran.closures import scales
from femgran.scene import Scene

__all__ = ["Term", "active_terms", "groups", "Advice", "advise", "mixture_errors"]


@dataclass(frozen=True)
class Term:
    """A labelled term of the governing equations."""

    label: str
    equation: str
    active: bool


def active_terms(scene: Scene) -> list[Term]:
    """The terms of eqs. 2.47–2.49 with whether the scene switches them on."""
    ph = scene.physics
    fluid = scene.has_fluid
    moving_fluid = fluid and ph.fluid in ("laminar", "k-epsilon")
    several = len(scene.species) > 1 or scene.initial.split is not None
    return [
        Term("gravity", "ρα g", True),
        Term("packing pressure (switch)", "−∇pα, 2.19/2.28", True),
        Term(f"Coulomb friction ({ph.coulomb}, {ph.rheology})", "2.20/2.29", ph.friction),
        Term("collisional stress", "2.21–2.24", ph.collisions),
        Term("buoyancy", "−cα ∇p0, 2.39", fluid),
        Term("drag", "Kα (u0 − uα), 2.41–2.43", moving_fluid),
        Term("fluid momentum and viscous stress", "2.48", moving_fluid),
        Term("k–ε turbulence", "2.44–2.46", fluid and ph.fluid == "k-epsilon"),
        Term("solid–solid interaction", "2.38", several),
        Term("kinetic sieving", f"2.53, σ = {ph.sieving_sigma:g}", scene.binary),
    ]


def groups(scene: Scene) -> dict:
    """Dimensionless groups of the scene (thesis 4.5, 4.9) and Stokes numbers per species."""
    g, h0 = scene.physics.gravity, scene.h0
    out: dict = {"aspect_ratio": scene.aspect_ratio, "reduced_gravity": scene.reduced_gravity}
    if 1.0 <= scene.aspect_ratio <= 16.0:
        out["h_e_over_h0_fit"] = float(scales.equivalent_height_ratio(scene.aspect_ratio))
    if scene.fluid is None:
        return out
    f = scene.fluid
    g1 = scene.species[0].density
    g_red = (g1 - f.density) / g1 * g
    out["De"] = float(scales.density_number(g1, f.density))
    out["Re0"] = float(scales.fluid_reynolds_number(h0, f.density, f.viscosity, g_red))
    out["species"] = [
        {
            "name": sp.name,
            "Ar": float(scales.archimedes_number(sp.diameter, sp.density, f.density,
                                                 f.viscosity, g)),
            "St_flow": float(scales.stokes_number(sp.diameter, sp.density, f.viscosity, h0,
                                                  g_red)),
            "St_grain": float(scales.avalanche_stokes_number(sp.diameter, sp.density,
                                                             f.density, f.viscosity,
                                                             gravity=g)),
            "r": float(scales.density_ratio_number(sp.density, f.density)),
        }
        for sp in scene.species
    ]
    return out


@dataclass(frozen=True)
class Advice:
    """The smallest model advised for a scene, with the reasons."""

    fluid: str
    collisions: bool
    coulomb: str
    reasons: tuple[str, ...]


#: Flow Stokes numbers St = τp √(g′/h0) separating femgran's advice (heuristic thresholds,
#: placed between the thesis's grain sizes: 0.2 mm beads in air have St ≈ 1.6, 0.7 mm ≈ 19,
#: 3 mm ≈ 350; in water 0.2 mm ≈ 0.02, 3 mm ≈ 5).
ST_FREE = 50.0
ST_TURBULENT = 5.0


def advise(scene: Scene) -> Advice:
    """Recommend the smallest model that keeps the physics the thesis found to matter."""
    reasons = []
    coulomb = scene.physics.coulomb
    if (scene.geometry.slope > 0 or scene.geometry.mesh == "unstructured"
            or scene.geometry.rotation != 0):
        coulomb = "tensor"
        reasons.append(
            "Coulomb form 'tensor': the thesis's component form is not frame-indifferent, so a"
            " sloped, unstructured or rotated mesh changes its answer (DESIGN.md §2)"
        )
    if scene.fluid is None:
        reasons.append("no [fluid]: a dry run (no fluid unknowns, no fluid solve)")
        return Advice("none", False, coulomb, tuple(reasons))
    gr = groups(scene)
    st = min(s["St_flow"] for s in gr["species"])
    de = gr["De"]
    if de > 0.05:  # water-like
        fluid = "k-epsilon" if st < 1.0 else "laminar"
        reasons.append(
            f"De = {de:.2g}: buoyancy and the fluid pressure are of the order of the weight;"
            " in water the thesis's front speeds drop well below the dry ones (figure 5.5)"
        )
        if fluid == "k-epsilon":
            reasons.append(
                f"St = {st:.2g} < 1: the grains follow the fluid (a dense suspension front,"
                " §5.1.3), and turbulence off changes u_F by about 100 % for 0.2 mm grains in"
                " water (figure 5.8)"
            )
    elif st > ST_FREE:
        fluid = "none"
        reasons.append(
            f"De = {de:.2g} and St = {st:.3g} > {ST_FREE:g}: the grains barely feel the fluid"
            " during the collapse (3 mm beads in air keep Fr close to 1, figure 5.5); a dry run"
            " suffices"
        )
    elif st > ST_TURBULENT:
        fluid = "laminar"
        reasons.append(
            f"St = {st:.3g}: drag and the fluid pressure matter; turbulence is a smaller"
            " correction for grains this coarse"
        )
    else:
        fluid = "k-epsilon"
        reasons.append(
            f"St = {st:.3g} <= {ST_TURBULENT:g}: turbulence off raises u_F by about 32 % in air"
            " for 0.2 mm grains (thesis figure 5.8)"
        )
    collisions = False
    reasons.append(
        "collisions off: the dense regime is dominated by contact stresses (thesis §2.3.1) and"
        " the thesis's equivalent height h_e (eq. 5.2) is defined without them; switch them on"
        " to study the rate-dependent regularisation (DESIGN.md §3.1)"
    )
    if not math.isfinite(st):
        reasons.append("warning: a Stokes number is not finite; check the fluid viscosity")
    return Advice(fluid, collisions, coulomb, tuple(reasons))


def mixture_errors(species) -> list[str]:
    """What the packing closures of binary mixtures (thesis 2.50–2.54) cannot describe.

    Both backends refuse these before any mesh is built: several species need one loose packing
    c, and species of different sizes must be two (a binary mixture).

    Args:
        species: the simulated species (:func:`femgran.initial.effective_species`).

    Returns:
        Path-named messages, empty when the mixture can be modelled.
    """
    errors = []
    if len({sp.packing for sp in species}) != 1:
        errors.append("species: the packing closures (2.50-2.54) need one loose packing c for"
                      f" all species, got {[sp.packing for sp in species]}")
    sizes = len({sp.diameter for sp in species})
    if sizes > 1 and len(species) != 2:
        errors.append(f"species: species of different sizes are modelled as binary mixtures"
                      f" (2.50-2.54); got {len(species)} species of {sizes} sizes")
    return errors
