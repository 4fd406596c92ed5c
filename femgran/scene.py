"""Scenes: the data a run is a function of.

A scene is a TOML file (or a packaged name, see :mod:`femgran.scenes`) loaded into frozen
dataclasses and validated before anything else runs. Physics (``[fluid]``, ``[[species]]``,
``[geometry]``, ``[initial]``, ``[boundary]``, ``[physics]``) is kept apart from numerics
(``[numerics.fv]``, ``[numerics.fem]``) and output (``[output]``). Values are SI (m, s, kg/m^3,
Pa s) with angles in degrees.

Every problem is reported with its dotted path, the allowed range and the value given::

    species[1].diameter: must be > 0 m, got -0.003
    geometry.slpoe: unknown key, did you mean slope?

The initial column follows the thesis (table 3.1/3.2): ``initial.aspect_ratio`` a = h0/x0 sets
x0 = 0.1 m for a <= 4.5 (a <= 4 for binary mixtures) and 0.05 m above, h0 = a x0; the channel is
L = 1.5 m long and H = 2 h0 high unless given.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from femgran.closures.kinetic import COLLISIONAL_RATES
from femgran.schema import SceneError, build, rule, to_dict

__all__ = [
    "Fluid",
    "Species",
    "Geometry",
    "Initial",
    "Boundary",
    "MuI",
    "Physics",
    "Time",
    "NumericsFV",
    "NumericsFEM",
    "Numerics",
    "Output",
    "Scene",
    "SceneError",
    "load",
    "from_dict",
    "apply_overrides",
    "parse_override",
    "column_length_rule",
]

FLUID_MODELS = ("none", "buoyancy", "laminar", "k-epsilon")
COULOMB_FORMS = ("thesis", "tensor")
RHEOLOGIES = ("coulomb", "mu_i")
MESH_KINDS = ("quad", "tri", "unstructured")
INITIAL_KINDS = ("column", "layered", "mixture")
SOLID_WALLS = ("coulomb", "free-slip", "no-slip")
FLUID_WALLS = ("no-slip", "free-slip")
FEM_ELEMENTS = ("rt0-dg0", "taylor-hood", "p1p1-pspg")
FEM_TRANSPORT = ("donor", "dg1-limited", "supg")
FEM_FRICTION = ("projection", "regularised")
FV_FRICTION = ("projection", "regularised")
FRICTION_PRESSURES = ("overburden", "packing")
#: How a packed cell counts the inflow from an emptier donor (:mod:`femgran.fv.solver`, and its
#: mirror in :mod:`femgran.fem.solver`).
INFLOW_RULES = ("packed", "donor")


@dataclass(frozen=True, kw_only=True)
class Fluid:
    """The ambient Newtonian fluid (constituent 0)."""

    name: str = rule("fluid", doc="label")
    density: float = rule(gt=0, le=2.0e4, unit="kg/m^3", doc="material density γ0")
    viscosity: float = rule(gt=0, le=1.0e3, unit="Pa s", doc="dynamic viscosity μ0")


@dataclass(frozen=True, kw_only=True)
class Species:
    """One solid species (constituent α >= 1)."""

    name: str = rule("grains", doc="label")
    diameter: float = rule(gt=0, le=0.1, unit="m", doc="grain diameter dα")
    density: float = rule(2500.0, gt=0, le=2.5e4, unit="kg/m^3", doc="material density γα")
    friction_angle: float = rule(26.0, ge=0, lt=90, unit="deg", doc="internal friction angle φα")
    restitution: float = rule(0.95, ge=0, le=1, doc="coefficient of restitution e (2.22)")
    packing: float = rule(0.6, gt=0, lt=0.74, doc="loose packing concentration c")


@dataclass(frozen=True, kw_only=True)
class Geometry:
    """The channel: a closed box, optionally with an inclined upstream reach."""

    length: float = rule(1.5, gt=0, le=100, unit="m", doc="horizontal channel length L")
    height: float | None = rule(None, gt=0, le=100, unit="m", doc="channel height H (2 h0)")
    slope: float = rule(0.0, ge=0, lt=60, unit="deg", doc="angle of the inclined reach")
    slope_length: float = rule(0.0, ge=0, unit="m", doc="horizontal extent of the reach")
    gravity_angle: float = rule(
        0.0, gt=-60, lt=60, unit="deg", doc="tilt of gravity (a sloped bed by rotated gravity)"
    )
    rotation: float = rule(
        0.0,
        gt=-45,
        lt=45,
        unit="deg",
        doc="lab frame turned by θ: mesh and gravity rotated about the origin (fem only)",
    )
    mesh: str = rule("quad", choices=MESH_KINDS, doc="FEM mesh kind")
    refine: float = rule(1.0, ge=1, le=64, doc="size reduction near bed and column (unstructured)")


@dataclass(frozen=True, kw_only=True)
class Initial:
    """The initial column (thesis tables 3.1–3.3)."""

    kind: str = rule("column", choices=INITIAL_KINDS, doc="column | layered (A) | mixture (B)")
    aspect_ratio: float | None = rule(None, gt=0, le=64, doc="a = h0/x0; sets x0 and h0")
    x0: float | None = rule(None, gt=0, unit="m", doc="column length (default by the a rule)")
    h0: float | None = rule(None, gt=0, unit="m", doc="column height (default a x0)")
    x_start: float = rule(0.0, ge=0, unit="m", doc="left edge of the column")
    y_start: float = rule(0.0, ge=0, unit="m", doc="height of the column's base above the bed")
    concentration: float = rule(1.0, gt=0, le=1, doc="initial c as a fraction of c (1 = packed)")
    h1: float = rule(0.0, ge=0, le=1, doc="layered: small-grain height / h0 (table 3.3)")
    h2: float = rule(1.0, ge=0, le=1, doc="layered: large-grain height / h0 (table 3.3)")
    small_fraction: float = rule(0.0, ge=0, le=1, doc="mixture: fraction of small grains X1")
    split_fraction: float | None = rule(
        None, ge=0, le=1, doc="run one species as two identical ones, this fraction in the first"
    )
    split_fractions: tuple[float, ...] = rule(
        factory=tuple, doc="run one species as N identical ones with these shares (sum 1)"
    )

    @property
    def split(self) -> tuple[float, ...] | None:
        """The shares of the identical species a split scene runs, or None (not split).

        ``split_fraction`` F stands for (F, 1 − F); ``split_fractions`` lists N shares.
        """
        if self.split_fraction is not None:
            return (self.split_fraction, 1.0 - self.split_fraction)
        return tuple(self.split_fractions) or None


@dataclass(frozen=True, kw_only=True)
class Boundary:
    """Wall conditions of thesis §3.2 (closed box: no penetration for every constituent)."""

    solid_wall: str = rule("coulomb", choices=SOLID_WALLS, doc="solids: slip with wall friction")
    wall_friction_angle: float | None = rule(
        None, ge=0, lt=90, unit="deg", doc="wall friction angle (default: the species' φ)"
    )
    fluid_wall: str = rule("no-slip", choices=FLUID_WALLS, doc="fluid tangential condition")


@dataclass(frozen=True, kw_only=True)
class MuI:
    """Parameters of μ(I) = μs + Δμ I/(I0 + I); μs is tan φ of the species."""

    dmu: float = rule(0.26, ge=0, le=5, doc="Δμ")
    i0: float = rule(0.279, gt=0, le=100, doc="I0")


@dataclass(frozen=True, kw_only=True)
class Physics:
    """Physics switches: a scene turns on only what it needs."""

    fluid: str = rule("none", choices=FLUID_MODELS, doc="fluid coupling")
    friction: bool = rule(True, doc="false: frictionless solids and walls")
    coulomb: str = rule("thesis", choices=COULOMB_FORMS, doc="Coulomb form (DESIGN.md §2)")
    rheology: str = rule("coulomb", choices=RHEOLOGIES, doc="constant friction or μ(I)")
    mu_i: MuI = rule(factory=MuI, doc="μ(I) parameters")
    collisions: bool = rule(False, doc="kinetic-theory collisional stress (2.21–2.24)")
    collisional_rate: str = rule(
        "thesis", choices=COLLISIONAL_RATES,
        doc="shear rate of T = (d γ̇)²: the thesis's invariant or its deviatoric part"
    )
    sieving_sigma: float = rule(1.4, ge=0, le=100, doc="kinetic sieving σ (2.53)")
    gravity: float = rule(9.81, gt=0, le=100, unit="m/s^2", doc="gravitational acceleration g")


@dataclass(frozen=True, kw_only=True)
class Time:
    """Simulated time and output cadence."""

    t_end: float = rule(2.0, gt=0, le=1.0e4, unit="s", doc="simulated time")
    output_interval: float = rule(0.05, gt=0, unit="s", doc="interval of diagnostics and files")
    stop_at_rest: bool = rule(True, doc="stop early when everything is at rest")
    rest_speed: float = rule(1.0e-3, gt=0, unit="m/s", doc="max solid speed counted as rest")


@dataclass(frozen=True, kw_only=True)
class NumericsFV:
    """The finite-volume reference (thesis Appendix, §3.2)."""

    dx: float = rule(7.14e-3, gt=0, unit="m", doc="cell size Δx = Δy")
    dt: float = rule(2.5e-3, gt=0, le=1, unit="s", doc="time step Δt")
    tol_velocity: float = rule(1.0e-3, gt=0, unit="m/s", doc="SIMPLE convergence: velocity change")
    max_iterations: int = rule(50, ge=1, le=10000, doc="SIMPLE iterations per step")
    relax_velocity: float = rule(
        1.0, gt=0, le=1, doc="Patankar under-relaxation of the regularised-friction predictor"
    )
    relax_pressure: float = rule(1.0, gt=0, le=1, doc="under-relaxation of the friction load")
    sign_width: float = rule(1.0e-3, gt=0, unit="m/s", doc="width of the regularised sign")
    friction: str = rule("projection", choices=FV_FRICTION, doc="Coulomb sign treatment")
    max_halvings: int = rule(
        6, ge=0, le=12, doc="halvings of a step whose transport Courant number exceeds 1"
    )
    friction_pressure: str = rule(
        "overburden", choices=FRICTION_PRESSURES, doc="pressure that loads Coulomb friction"
    )
    inflow: str = rule(
        "packed", choices=INFLOW_RULES,
        doc="packed cell's inflow weight: 1 (packed) or the donor's c/c* with held empty faces"
    )


@dataclass(frozen=True, kw_only=True)
class NumericsFEM:
    """The FEniCSx reformulation."""

    h: float = rule(0.01, gt=0, unit="m", doc="target cell size")
    dt: float = rule(1.0e-3, gt=0, le=1, unit="s", doc="time step Δt")
    element: str = rule("rt0-dg0", choices=FEM_ELEMENTS, doc="velocity/pressure element pair")
    transport: str = rule("donor", choices=FEM_TRANSPORT, doc="volume-fraction transport")
    friction: str = rule("projection", choices=FEM_FRICTION, doc="Coulomb sign treatment")
    sign_width: float = rule(1.0e-3, gt=0, unit="1/s", doc="regularisation width δ")
    viscosity_floor: float | None = rule(
        None, ge=0, unit="Pa s", doc="η_min (default grain scale ρ √g d^1.5)"
    )
    viscosity_cap: float = rule(1.0e5, gt=0, unit="Pa s", doc="η_max")
    max_halvings: int = rule(
        6, ge=0, le=12, doc="halvings of a step whose transport Courant number exceeds 1"
    )
    inflow: str = rule(
        "packed", choices=INFLOW_RULES,
        doc="packed cell's inflow weight: 1 (packed) or the donor's c/c* with held empty facets"
    )
    petsc_options: dict[str, Any] = rule(factory=dict, doc="PETSc options per sub-step prefix")


@dataclass(frozen=True, kw_only=True)
class Numerics:
    """Numerics of both backends."""

    fv: NumericsFV = rule(factory=NumericsFV)
    fem: NumericsFEM = rule(factory=NumericsFEM)


@dataclass(frozen=True, kw_only=True)
class Output:
    """What a run writes beside ``summary.json`` and ``timeseries.csv``."""

    paraview: bool = rule(True, doc="ParaView time series of the fields (and collapse.pvsm)")
    png: bool = rule(True, doc="PNG plots")
    checkpoint_interval: float | None = rule(
        None, gt=0, unit="s", doc="simulated time between checkpoints (femgran run --resume)"
    )
    profile_times: tuple[float, ...] = rule(factory=tuple, doc="times of free-surface profiles")


@dataclass(frozen=True, kw_only=True)
class Scene:
    """A validated scene. Build it with :func:`load` or :func:`from_dict`."""

    name: str = rule("scene", doc="scene name")
    description: str = rule("", doc="one line")
    fluid: Fluid | None = rule(None, doc="ambient fluid; absent for a dry scene")
    species: tuple[Species, ...] = rule(factory=tuple, doc="solid species")
    geometry: Geometry = rule(factory=Geometry)
    initial: Initial = rule(factory=Initial)
    boundary: Boundary = rule(factory=Boundary)
    physics: Physics = rule(factory=Physics)
    time: Time = rule(factory=Time)
    numerics: Numerics = rule(factory=Numerics)
    output: Output = rule(factory=Output)

    # -- derived quantities (all SI) -------------------------------------------------------
    @property
    def x0(self) -> float:
        """Column length (m)."""
        return float(self.initial.x0)  # resolved by validation

    @property
    def h0(self) -> float:
        """Column height (m)."""
        return float(self.initial.h0)

    @property
    def aspect_ratio(self) -> float:
        """Aspect ratio a = h0/x0."""
        return float(self.initial.aspect_ratio)

    @property
    def has_fluid(self) -> bool:
        """True when the fluid is simulated (``physics.fluid`` is not ``none``)."""
        return self.physics.fluid != "none" and self.fluid is not None

    @property
    def binary(self) -> bool:
        """True for a binary mixture (two species of different grains)."""
        return len(self.species) == 2

    @property
    def reduced_gravity(self) -> float:
        """g′ = (γ1 − γ0)/γ1 g (thesis §4.1), with γ0 = 0 when no fluid is simulated."""
        g0 = self.fluid.density if self.has_fluid else 0.0
        g1 = self.species[0].density
        return (g1 - g0) / g1 * self.physics.gravity

    def to_dict(self) -> dict[str, Any]:
        """The plain data form of the scene (TOML/JSON-ready)."""
        return to_dict(self)

    def to_toml(self) -> str:
        """The scene as TOML text (round-trips through :func:`from_dict`)."""
        return _dump_toml(self.to_dict())


def column_length_rule(aspect_ratio: float, binary: bool = False) -> float:
    """Column length x0 (m) for an aspect ratio by the thesis's rule (tables 3.1, 3.2).

    x0 = 0.1 m for a <= 4.5 (a <= 4 for binary mixtures), 0.05 m above.
    """
    return 0.1 if aspect_ratio <= (4.0 if binary else 4.5) else 0.05


# ---------------------------------------------------------------------------------------------
# Loading


def from_dict(data: Mapping[str, Any], source: str | None = None) -> Scene:
    """Validate plain data and build the resolved, frozen :class:`Scene`.

    Raises:
        SceneError: listing every problem with its dotted path.
    """
    errors: list[str] = []
    scene = build(Scene, data, "", errors)
    if errors:
        raise SceneError(errors, source)
    scene = _resolve(scene, errors)
    if errors:
        raise SceneError(errors, source)
    _check_consistency(scene, errors)
    if errors:
        raise SceneError(errors, source)
    return scene


def load(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scene:
    """Load a scene from a TOML file, applying ``--set`` style overrides first."""
    path = Path(path)
    if not path.is_file():
        raise SceneError([f"{path}: no such scene file"])
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SceneError([f"{path}: not valid TOML: {exc}"]) from exc
    data = apply_overrides(data, overrides)
    return from_dict(data, str(path))


_PATH_ITEM = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


def parse_override(text: str) -> tuple[list[str | int], Any]:
    """Parse ``dotted.key[0].name=value`` into a path and a TOML-typed value.

    Values are read as TOML (numbers, booleans, quoted strings, arrays); anything that does not
    parse as TOML is taken as a bare string, so ``--set physics.coulomb=tensor`` works.
    """
    if "=" not in text:
        raise SceneError([f"--set {text}: expected dotted.key=value"])
    key, raw = text.split("=", 1)
    path: list[str | int] = []
    for part in key.strip().split("."):
        m = _PATH_ITEM.match(part)
        if not m:
            raise SceneError([f"--set {text}: cannot read key part {part!r}"])
        path.append(m.group(1))
        path.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return path, value


def apply_overrides(data: Mapping[str, Any], overrides: list[str] | tuple[str, ...]) -> dict:
    """Apply ``--set`` overrides to raw scene data (validation happens afterwards)."""
    out = copy.deepcopy(dict(data))
    parsed = [parse_override(t) for t in overrides]
    # The column is given by two of (aspect_ratio, x0, h0): an override of one of them replaces
    # the file's choice of the other ones, so `--set initial.aspect_ratio=2` works on a file
    # that gives x0 and h0 and `--set initial.x0=.. --set initial.h0=..` on one giving a.
    column_keys = {p[1] for p, _ in parsed if len(p) == 2 and p[0] == "initial"}
    column_keys &= {"aspect_ratio", "x0", "h0"}
    if column_keys and isinstance(out.get("initial"), dict):
        for key in {"aspect_ratio", "x0", "h0"} - column_keys:
            if key == "x0" and column_keys == {"aspect_ratio"}:
                continue  # a new a keeps a given x0 (h0 = a x0)
            out["initial"].pop(key, None)
    for text in overrides:
        path, value = parse_override(text)
        node: Any = out
        for i, part in enumerate(path[:-1]):
            nxt = path[i + 1]
            where = _fmt_path(path[: i + 1])
            if isinstance(part, int):
                if not isinstance(node, list) or part >= len(node):
                    size = len(node) if isinstance(node, list) else 0
                    raise SceneError([f"{where}: index out of range (the list has {size} items)"])
                node = node[part]
            else:
                if part not in node:
                    node[part] = [] if isinstance(nxt, int) else {}
                node = node[part]
        last = path[-1]
        if isinstance(last, int):
            if not isinstance(node, list) or last >= len(node):
                raise SceneError([f"{_fmt_path(path)}: index out of range"])
        node[last] = value
    return out


def _fmt_path(path: list[str | int]) -> str:
    s = ""
    for p in path:
        s += f"[{p}]" if isinstance(p, int) else (f".{p}" if s else p)
    return s


def _resolve(scene: Scene, errors: list[str]) -> Scene:
    """Fill the derived defaults: x0 and h0 from the aspect-ratio rule, H = 2 h0."""
    ini = scene.initial
    binary = len(scene.species) == 2 and ini.split is None
    a, x0, h0 = ini.aspect_ratio, ini.x0, ini.h0
    if a is not None and x0 is not None and h0 is not None:
        if not math.isclose(a, h0 / x0, rel_tol=1e-9):
            errors.append(
                f"initial.aspect_ratio: {a:g} contradicts initial.h0/initial.x0 = {h0 / x0:g};"
                " give two of the three"
            )
    elif a is not None:
        if x0 is None and h0 is None:
            x0 = column_length_rule(a, binary)
        x0 = x0 if x0 is not None else h0 / a
        h0 = h0 if h0 is not None else a * x0
    elif x0 is None or h0 is None:
        errors.append("initial.aspect_ratio: required (or both initial.x0 and initial.h0)")
        return scene
    ini = dataclasses.replace(ini, x0=x0, h0=h0, aspect_ratio=a if a is not None else h0 / x0)
    geo = scene.geometry
    if geo.height is None:  # thesis: H = 2 h0 (on a sloped channel, above the lowest bed)
        geo = dataclasses.replace(geo, height=2.0 * h0)
    return dataclasses.replace(scene, initial=ini, geometry=geo)


def _check_consistency(s: Scene, errors: list[str]) -> None:
    """Physical and logical consistency between sections."""
    if not s.species:
        errors.append("species: at least one [[species]] table is required")
        return
    if len(s.species) > 2 and s.initial.kind != "column":
        errors.append(f"initial.kind: {s.initial.kind!r} needs exactly two species")
    names = [sp.name for sp in s.species]
    if len(set(names)) != len(names):
        errors.append(f"species: names must be unique, got {names}")
    if s.fluid is not None:
        for i, sp in enumerate(s.species):
            if not sp.density > s.fluid.density:
                errors.append(
                    f"species[{i}].density: must be > fluid.density = {s.fluid.density:g} kg/m^3"
                    f" (grains heavier than the fluid), got {sp.density:g}"
                )
    if s.physics.fluid != "none" and s.fluid is None:
        errors.append(
            f"physics.fluid: {s.physics.fluid!r} needs a [fluid] table; use 'none' for a dry scene"
        )
    geo, ini = s.geometry, s.initial
    if (geo.slope > 0) != (geo.slope_length > 0):
        errors.append(
            "geometry.slope_length: a sloped channel needs both geometry.slope > 0 deg and"
            f" geometry.slope_length > 0 m, got slope = {geo.slope:g}, slope_length ="
            f" {geo.slope_length:g}"
        )
    if geo.slope_length >= geo.length:
        errors.append(
            f"geometry.slope_length: must be < geometry.length = {geo.length:g} m,"
            f" got {geo.slope_length:g}"
        )
    if ini.x_start + s.x0 > geo.length:
        errors.append(
            f"initial.x0: the column [{ini.x_start:g}, {ini.x_start + s.x0:g}] m must lie inside"
            f" the channel [0, {geo.length:g}] m"
        )
    rise = geo.slope_length * math.tan(math.radians(geo.slope))
    top = geo.height + (rise if geo.slope > 0 else 0.0)
    if ini.y_start + s.h0 >= top:
        errors.append(
            f"initial.h0: the column top y_start + h0 = {ini.y_start + s.h0:g} m must be below"
            f" the channel top {top:g} m"
        )
    if ini.kind in ("layered", "mixture"):
        if len(s.species) != 2:
            errors.append(
                f"initial.kind: {ini.kind!r} needs two species (small first), got {len(s.species)}"
            )
        elif not s.species[0].diameter < s.species[1].diameter:
            errors.append(
                "species[0].diameter: binary mixtures list the small grains first; got"
                f" d1 = {s.species[0].diameter:g} m >= d2 = {s.species[1].diameter:g} m"
            )
    if ini.kind == "layered" and ini.h1 == 0 and ini.h2 == 0:
        errors.append("initial.h1: a layered column needs h1 > 0 or h2 > 0 (fractions of h0)")
    if ini.split_fraction is not None and len(s.species) != 1:
        errors.append(
            f"initial.split_fraction: splits a monodisperse scene; it has {len(s.species)} species"
        )
    if ini.split_fractions:
        shares = ini.split_fractions
        if ini.split_fraction is not None:
            errors.append("initial.split_fractions: give it or initial.split_fraction, not both")
        if len(s.species) != 1:
            errors.append(f"initial.split_fractions: splits a monodisperse scene; it has"
                          f" {len(s.species)} species")
        if len(shares) < 2:
            errors.append(f"initial.split_fractions: needs at least two shares, got {list(shares)}")
        bad = [i for i, f in enumerate(shares) if not 0.0 <= f <= 1.0]
        for i in bad:
            errors.append(f"initial.split_fractions[{i}]: must be in [0, 1], got {shares[i]}")
        if not bad and not math.isclose(sum(shares), 1.0, rel_tol=0.0, abs_tol=1e-9):
            errors.append("initial.split_fractions: the shares must sum to 1, got"
                          f" {sum(shares):.12g}")
    if ini.kind == "column" and len(s.species) != 1:
        errors.append(
            f"initial.kind: 'column' holds one species, got {len(s.species)}; binary mixtures"
            " start 'layered' or 'mixture', and initial.split_fractions runs one species as"
            " several identical ones"
        )
    if s.geometry.mesh != "unstructured" and s.geometry.refine != 1.0:
        errors.append(
            f"geometry.refine: only the unstructured mesh is refined; got {s.geometry.refine:g}"
            f" with geometry.mesh = {s.geometry.mesh!r}"
        )
    fv = s.numerics.fv
    for name, size in (("numerics.fv.dx", fv.dx), ("numerics.fem.h", s.numerics.fem.h)):
        if size > min(s.x0, s.h0) / 2:
            errors.append(
                f"{name}: must be <= half the column's smaller side {min(s.x0, s.h0) / 2:g} m,"
                f" got {size:g}"
            )
    if s.time.output_interval > s.time.t_end:
        errors.append(
            f"time.output_interval: must be <= time.t_end = {s.time.t_end:g} s,"
            f" got {s.time.output_interval:g}"
        )
    for name, dt in (("numerics.fv.dt", fv.dt), ("numerics.fem.dt", s.numerics.fem.dt)):
        if dt > s.time.output_interval:
            errors.append(
                f"{name}: must be <= time.output_interval = {s.time.output_interval:g} s,"
                f" got {dt:g}"
            )
    for i, t in enumerate(s.output.profile_times):
        if not 0 <= t <= s.time.t_end:
            errors.append(f"output.profile_times[{i}]: must be in [0, {s.time.t_end:g}] s, got {t}")


# ---------------------------------------------------------------------------------------------
# A small TOML writer (tomllib only reads): enough for scene data.


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f'"{k}" = {_toml_value(x)}' for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _dump_toml(data: Mapping[str, Any], prefix: str = "") -> str:
    lines, tables = [], []
    for k, v in data.items():
        if (
            isinstance(v, dict)
            and v
            and all(not isinstance(x, dict) for x in v.values())
            and (k == "petsc_options")
        ):
            lines.append(f"{k} = {_toml_value(v)}")
        elif isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}{k}"
        if isinstance(v, list):
            for item in v:
                out += f"\n[[{name}]]\n" + _dump_toml(item, name + ".")
        else:
            body = _dump_toml(v, name + ".")
            out += f"\n[{name}]\n" + body
    return out
