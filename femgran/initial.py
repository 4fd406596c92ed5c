"""Initial volume fractions of a scene (thesis §3.1, tables 3.1–3.3), evaluated at points.

Both backends sample these functions, the FV scheme at its cell centres and the FEM scheme at the
interpolation points of its volume-fraction space, so the two start from the same state.

The column occupies ``x_start <= x <= x_start + x0`` and ``b(x) + y_start <= y <= b(x) +
y_start + h0``, where b is the local bed height: zero on a flat channel; on a sloped channel the
column is a layer of thickness h0 that follows the inclined bed. ``y_start`` lifts a cloud off
the bed.

- ``column``: one species at ``concentration`` × c (c: loose packing).
- ``layered`` (table 3.3, sets A): large grains (species 1) at c up to ``h2`` h0; where small
  grains (species 0) fill the interstices, up to ``min(h1, h2)`` h0, the layer is the
  Fedors–Landel optimum of eq. 2.50 — the composition X2 = 1/(2 − c) at which the small
  spheres fill the voids of the large packing (thesis §2.4.1), at its packing
  c*opt = c + (1 − √(d1/d2)) c (1 − c): c2 = c*opt/(2 − c), c1 = c*opt (1 − c)/(2 − c)
  (0.5558 and 0.2223 for the A sets), so Σ c = c*opt exactly, on the mixture's packing limit;
  from ``h2`` to ``h1`` h0 the small grains alone at c. (Large grains at c with the small
  ones at the 2.54 fill, c2 = 0.6 and c1 = 0.178, would be X2 = 0.771, whose packing
  c*(X2) = 0.743 the layer's Σ c = 0.778 exceeds.)
- ``mixture`` (table 3.3, sets B): a homogeneous mixture with X1 = ``small_fraction`` packed at
  the Fedors–Landel mixture packing c*(d1/d2, X2 = 1 − X1) (eq. 2.50).
- ``split_fraction`` F (a monodisperse scene run as two identical species, thesis §5.2.1):
  species 0 holds F c and species 1 holds (1 − F) c everywhere; ``split_fractions`` (F0, …,
  F(N−1)), summing to 1, runs it as N identical species, species α holding Fα c.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from femgran.closures.packing import (
    mixture_packing,
    optimal_large_fraction,
    peak_mixture_packing,
)
from femgran.scene import Scene, Species

__all__ = ["effective_species", "bed_height", "initial_fractions", "percent_small"]


def effective_species(scene: Scene) -> tuple[Species, ...]:
    """The solid species a solver simulates: the scene's, or one copy per share when split.

    The copies are named after the species with a suffix -a, -b, … (-s1, -s2, … past 26).
    """
    split = scene.initial.split
    if split is None:
        return scene.species
    sp = scene.species[0]
    tags = ([chr(ord("a") + k) for k in range(len(split))] if len(split) <= 26
            else [f"s{k + 1}" for k in range(len(split))])
    return tuple(dataclasses.replace(sp, name=f"{sp.name}-{t}") for t in tags)


def bed_height(scene: Scene, x: np.ndarray) -> np.ndarray:
    """Height of the bed b(x) (m): zero on a flat channel, the inclined reach on a sloped one."""
    g = scene.geometry
    x = np.asarray(x, dtype=float)
    if g.slope <= 0:
        return np.zeros_like(x)
    rise = g.slope_length * math.tan(math.radians(g.slope))
    return np.where(x < g.slope_length, rise * (1.0 - x / g.slope_length), 0.0)


def initial_fractions(scene: Scene, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
    """Volume fraction of every simulated species at the points (x, y).

    Args:
        scene: a validated scene.
        x: point abscissae (m).
        y: point ordinates (m), an array of the shape of ``x``.

    Returns:
        One array per entry of :func:`effective_species`, same shape as ``x``.
    """
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    ini = scene.initial
    b = bed_height(scene, x)
    eta = (y - b - ini.y_start) / scene.h0  # height above the column's base, in units of h0
    inside = (x >= ini.x_start) & (x <= ini.x_start + scene.x0) & (eta >= 0.0)
    c = scene.species[0].packing
    if ini.kind == "column":
        col = np.where(inside & (eta <= 1.0), ini.concentration * c, 0.0)
        if ini.split is None:
            return [col]
        return [f * col for f in ini.split]
    small, large = scene.species
    ratio = small.diameter / large.diameter
    if ini.kind == "layered":
        c_large = large.packing
        # the Fedors–Landel optimum (module docstring): its c1 is c* − c2 of eq. 2.51 at the
        # layer's own composition, so the small grains sit on their packing limit
        c_opt = float(peak_mixture_packing(ratio, c_large))
        x_large = float(optimal_large_fraction(c_large))
        fill_large = c_opt * x_large
        fill = c_opt - fill_large
        # A layer of zero height holds nothing, not even on the bed line eta = 0 (A.1 has no
        # small grains, A.7 no large ones), which vertex-based interpolation points sample.
        large_zone = inside & (eta <= ini.h2) & (ini.h2 > 0)
        small_zone = inside & (eta <= ini.h1) & (ini.h1 > 0)
        filled = large_zone & small_zone
        c2 = np.where(large_zone, np.where(filled, fill_large, c_large), 0.0)
        c1 = np.where(small_zone, np.where(large_zone, fill, small.packing), 0.0)
        return [ini.concentration * c1, ini.concentration * c2]
    if ini.kind == "mixture":
        x1 = ini.small_fraction
        c_mix = float(mixture_packing(ratio, 1.0 - x1, small.packing))
        col = np.where(inside & (eta <= 1.0), ini.concentration * c_mix, 0.0)
        return [x1 * col, (1.0 - x1) * col]
    raise ValueError(f"initial.kind: unknown kind {ini.kind!r}")  # guarded by validation


def percent_small(scene: Scene, n: int = 400) -> float | None:
    """The thesis's "% small" of the initial column: the small grains' share of its solid volume.

    100 ∫∫ c1 dx dy / ∫∫ (c1 + c2) dx dy over the column, by the midpoint rule on n × n points.
    Table 3.3's caption prints 100 (h0 x0)^-1 ∫∫ c1/(c1 + c2) dx dy, the area mean of the local
    share; the two agree for the homogeneous B columns, but for the layered A columns only the
    volume share reproduces the table's values (11/20/27/47/70 % are exactly the volume shares
    of large grains at c = 0.6 with c1 = 0.222 in their interstices; the area mean of that
    column is 9/18/27/51/76 %), so the table reports the volume (equal densities: mass) share.
    None for a monodisperse scene.
    """
    if len(scene.species) != 2 or scene.initial.split is not None:
        return None
    s = (np.arange(n) + 0.5) / n
    x = scene.initial.x_start + s[None, :] * scene.x0
    xb = np.broadcast_to(x, (n, n))
    y = bed_height(scene, xb) + s[:, None] * scene.h0
    c1, c2 = initial_fractions(scene, xb, y)
    total = float((c1 + c2).sum())
    return 100.0 * float(c1.sum()) / total if total > 0 else 0.0
