"""Characteristic scales, dimensionless groups and the thesis's front-speed relations (ch. 4–5).

These take scene parameters (floats or NumPy arrays) rather than fields; reports and the
``advise`` command use them. The scales follow thesis §4.1: time √(h0/g′), velocity √(g′ h0),
length h0, with the reduced gravity g′ = (γ1 − γ0)/γ1 g (γ0 = 0 for a dry scene).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from femgran.closures.xp import NP

__all__ = [
    "STANDARD_GRAVITY",
    "reduced_gravity",
    "time_scale",
    "velocity_scale",
    "Scales",
    "density_number",
    "archimedes_number",
    "collisional_reynolds_number",
    "fluid_reynolds_number",
    "equivalent_height",
    "froude_number",
    "equivalent_height_ratio",
    "froude_abscissa",
    "particle_response_time",
    "stokes_number",
    "avalanche_stokes_number",
    "density_ratio_number",
]

STANDARD_GRAVITY = 9.81
"""Gravitational acceleration g (m/s²)."""


def reduced_gravity(
    grain_density: Any, fluid_density: Any = 0.0, gravity: Any = STANDARD_GRAVITY
) -> Any:
    """Reduced gravity g′ = (γ1 − γ0)/γ1 g, thesis §4.1.

    Args:
        grain_density: grain material density γ1 (kg/m³).
        fluid_density: ambient fluid material density γ0 (kg/m³); 0 for a dry scene.
        gravity: gravitational acceleration g (m/s²).

    Returns:
        g′ (m/s²).
    """
    return (grain_density - fluid_density) / grain_density * gravity


def time_scale(height: Any, reduced_g: Any) -> Any:
    """Characteristic time T = √(h0/g′), thesis §4.1 (s)."""
    return (height / reduced_g) ** 0.5


def velocity_scale(height: Any, reduced_g: Any) -> Any:
    """Characteristic velocity U = √(g′ h0), the gravity-wave celerity, thesis §4.1 (m/s)."""
    return (reduced_g * height) ** 0.5


@dataclass(frozen=True)
class Scales:
    """Scales of the dimensionless variables of thesis eq. 4.1; divide a field by its scale.

    Attributes:
        length: h0 for x, y (m).
        time: √(h0/g′) for t (s).
        velocity: √(g′ h0) for every velocity (m/s).
        solid_density: c* γ1 for ρα (kg/m³).
        fluid_density: γ0 for ρ0 (kg/m³).
        solid_pressure: c* γ1 g′ h0 for pα and p_c (Pa).
        fluid_pressure: γ0 g′ h0 for p0 (Pa).
        turbulent_energy: g′ h0 for k (m²/s²).
        dissipation: (g′ h0)^(3/2)/h0 for ε (m²/s³). Eq. 4.1 prints g′ h0, which does not
            have the units of ε; U³/h0 is the consistent scale with the same U and h0.
        granular_temperature: g′ h0 for T (m²/s²).
    """

    length: float
    time: float
    velocity: float
    solid_density: float
    fluid_density: float
    solid_pressure: float
    fluid_pressure: float
    turbulent_energy: float
    dissipation: float
    granular_temperature: float

    @classmethod
    def from_column(
        cls,
        height: float,
        grain_density: float,
        fluid_density: float = 0.0,
        mixture_packing: float = 0.6,
        gravity: float = STANDARD_GRAVITY,
    ) -> Scales:
        """Build the scales of a column of initial height h0, thesis eq. 4.1.

        Args:
            height: initial column height h0 (m).
            grain_density: grain material density γ1 (kg/m³).
            fluid_density: ambient fluid density γ0 (kg/m³); 0 for a dry scene.
            mixture_packing: loose packing of the mixture c* (-), eq. 2.50.
            gravity: gravitational acceleration g (m/s²).

        Returns:
            The scales.
        """
        g_red = reduced_gravity(grain_density, fluid_density, gravity)
        energy = g_red * height
        return cls(
            length=height,
            time=time_scale(height, g_red),
            velocity=velocity_scale(height, g_red),
            solid_density=mixture_packing * grain_density,
            fluid_density=fluid_density,
            solid_pressure=mixture_packing * grain_density * energy,
            fluid_pressure=fluid_density * energy,
            turbulent_energy=energy,
            dissipation=energy**1.5 / height,
            granular_temperature=energy,
        )


def density_number(grain_density: Any, fluid_density: Any) -> Any:
    """Density number De = γ0/γ1, thesis eq. 4.5 (-)."""
    return fluid_density / grain_density


def archimedes_number(
    diameter: Any,
    grain_density: Any,
    fluid_density: Any,
    fluid_viscosity: Any,
    gravity: Any = STANDARD_GRAVITY,
) -> Any:
    """Archimedes number Ar = (γ1 − γ0) g d³/(γ0 ν0²), thesis eqs. 4.5 and 4.9.

    Args:
        diameter: grain diameter d (m).
        grain_density: grain material density γ1 (kg/m³).
        fluid_density: fluid material density γ0 (kg/m³), > 0.
        fluid_viscosity: fluid dynamic viscosity μ0 = γ0 ν0 (Pa s).
        gravity: gravitational acceleration g (m/s²).

    Returns:
        Ar (-).
    """
    nu = fluid_viscosity / fluid_density
    return (grain_density - fluid_density) * gravity * diameter**3 / (fluid_density * nu**2)


def collisional_reynolds_number(
    height: Any,
    grain_density: Any,
    collisional_viscosity: Any,
    reduced_g: Any,
    loose_packing: Any = 0.6,
) -> Any:
    """Collisional Reynolds number Re_c = c γ1 h0 √(g′ h0)/μ_c, thesis eq. 4.5.

    Args:
        height: initial column height h0 (m).
        grain_density: grain material density γ1 (kg/m³).
        collisional_viscosity: μ_c (Pa s).
        reduced_g: g′ (m/s²).
        loose_packing: loose packing c (-).

    Returns:
        Re_c (-).
    """
    momentum = loose_packing * grain_density * height * velocity_scale(height, reduced_g)
    return momentum / collisional_viscosity


def fluid_reynolds_number(
    height: Any,
    fluid_density: Any,
    fluid_viscosity: Any,
    reduced_g: Any,
    eddy_viscosity: Any = 0.0,
) -> Any:
    """Fluid Reynolds number Re0 = γ0 h0 √(g′ h0)/(μ0 + μT), thesis eq. 4.5.

    Args:
        height: initial column height h0 (m).
        fluid_density: fluid material density γ0 (kg/m³).
        fluid_viscosity: fluid dynamic viscosity μ0 (Pa s).
        reduced_g: g′ (m/s²).
        eddy_viscosity: eddy viscosity μT (Pa s).

    Returns:
        Re0 (-).
    """
    momentum = fluid_density * height * velocity_scale(height, reduced_g)
    return momentum / (fluid_viscosity + eddy_viscosity)


def equivalent_height(dry_front_speed: Any, gravity: Any = STANDARD_GRAVITY) -> Any:
    """Equivalent height h_e = u_F′²/(2g), thesis eq. 5.1.

    Args:
        dry_front_speed: front speed u_F′ = max dx_F/dt of the run without fluid and
            collisions (m/s).
        gravity: gravitational acceleration g (m/s²).

    Returns:
        h_e (m).
    """
    return dry_front_speed**2 / (2.0 * gravity)


def froude_number(front_speed: Any, reduced_g: Any, equivalent_height: Any) -> Any:
    """Froude number Fr = u_F/√(2 g′ h_e), thesis eq. 5.3 (Fr = 1 without fluid).

    Args:
        front_speed: front speed u_F (m/s).
        reduced_g: g′ (m/s²).
        equivalent_height: h_e (m), from :func:`equivalent_height` or
            :func:`equivalent_height_ratio`.

    Returns:
        Fr (-).
    """
    return front_speed / (2.0 * reduced_g * equivalent_height) ** 0.5


def equivalent_height_ratio(aspect_ratio: Any, extrapolate: bool = False) -> Any:
    """The thesis's fit h_e/h0 = 0.4 for 1 ≤ a ≤ 3 and 0.76 a^(−0.58) for 3 < a ≤ 16, eq. 5.2.

    It was fitted to runs without fluid and collisions of monosized glass beads with φ = 26°
    and is valid only for them. The two branches do not meet exactly: at a = 3 the second gives
    0.76 · 3^(−0.58) ≈ 0.4018, a jump of 0.4 % as printed.

    Args:
        aspect_ratio: a = h0/x0 (-), float or NumPy array.
        extrapolate: allow a outside [1, 16].

    Returns:
        h_e/h0 (-).

    Raises:
        ValueError: if some a lies outside [1, 16] and ``extrapolate`` is false.
    """
    outside = NP.or_(NP.lt(aspect_ratio, 1.0), NP.gt(aspect_ratio, 16.0))
    if not extrapolate and outside.any():
        raise ValueError(
            f"equivalent_height_ratio: aspect ratio must be in [1, 16], got {aspect_ratio}"
        )
    return NP.where(NP.le(aspect_ratio, 3.0), 0.4, 0.76 * aspect_ratio**-0.58)


def froude_abscissa(archimedes: Any, density: Any) -> Any:
    """Abscissa log10(Ar/De² + 1) against which the thesis fits Fr (figure 5.5b) (-)."""
    return NP.log10(archimedes / density**2 + 1.0)


def particle_response_time(diameter: Any, grain_density: Any, fluid_viscosity: Any) -> Any:
    """Stokes response time of a grain τp = γ1 d²/(18 μ0) (s).

    The time a grain takes to adjust to the fluid velocity under Stokes drag; at larger
    particle Reynolds numbers the true drag is larger and τp an upper bound.

    Args:
        diameter: grain diameter d (m).
        grain_density: grain material density γ1 (kg/m³).
        fluid_viscosity: fluid dynamic viscosity μ0 (Pa s).

    Returns:
        τp (s).
    """
    return grain_density * diameter**2 / (18.0 * fluid_viscosity)


def stokes_number(
    diameter: Any,
    grain_density: Any,
    fluid_viscosity: Any,
    height: Any,
    reduced_g: Any,
) -> Any:
    """Flow Stokes number St = τp/T = γ1 d²/(18 μ0) · √(g′/h0) (-).

    The grain response time over the collapse time scale √(h0/g′) of thesis §4.1. St ≫ 1:
    grains barely feel the fluid during the collapse; St ≪ 1: they follow it, and the drag
    (eq. 2.41) and fluid pressure govern the flow (a dense suspension front, thesis §5.1.3).

    Args:
        diameter: grain diameter d (m).
        grain_density: grain material density γ1 (kg/m³).
        fluid_viscosity: fluid dynamic viscosity μ0 (Pa s).
        height: initial column height h0 (m).
        reduced_g: g′ (m/s²).

    Returns:
        St (-).
    """
    response = particle_response_time(diameter, grain_density, fluid_viscosity)
    return response / time_scale(height, reduced_g)


def avalanche_stokes_number(
    diameter: Any,
    grain_density: Any,
    fluid_density: Any,
    fluid_viscosity: Any,
    slope_angle: Any = math.pi / 2.0,
    gravity: Any = STANDARD_GRAVITY,
) -> Any:
    """Grain Stokes number St = √(γ1 (γ1 − γ0) g sin θ d³)/(18√2 μ0) (-).

    The definition of Courrech du Pont et al. (2003, Phys. Rev. Lett. 90, 044301) for granular
    avalanches in fluids: the ratio of a grain's inertial time to its viscous time when it
    falls by one diameter under gravity on a slope θ. With :func:`density_ratio_number` it maps
    their regimes: viscous for St small, free fall for St and r large, fluid-inertial for
    r small; the boundaries lie near unity.

    Args:
        diameter: grain diameter d (m).
        grain_density: grain material density γ1 (kg/m³).
        fluid_density: fluid material density γ0 (kg/m³).
        fluid_viscosity: fluid dynamic viscosity μ0 (Pa s).
        slope_angle: θ (rad), a float; π/2, the default, is a vertical fall as in a column
            collapse.
        gravity: gravitational acceleration g (m/s²).

    Returns:
        St (-).
    """
    driving = grain_density * (grain_density - fluid_density) * gravity * diameter**3
    return (driving * math.sin(slope_angle)) ** 0.5 / (18.0 * 2.0**0.5 * fluid_viscosity)


def density_ratio_number(grain_density: Any, fluid_density: Any) -> Any:
    """Density ratio r = √(γ1/γ0) of Courrech du Pont et al. (2003) (-).

    r² = 1/De; it compares the grain's inertia with that of the fluid it displaces.

    Args:
        grain_density: grain material density γ1 (kg/m³).
        fluid_density: fluid material density γ0 (kg/m³), > 0.

    Returns:
        r (-).
    """
    return (grain_density / fluid_density) ** 0.5
