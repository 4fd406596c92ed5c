"""Scene loading and validation: every rule gives one clear, path-named error."""

import tomllib

import pytest

from femgran import scenes
from femgran.scene import SceneError, from_dict, load, parse_override

BASE = {
    "name": "t",
    "species": [{"name": "g", "diameter": 0.003}],
    "initial": {"aspect_ratio": 2.0},
}


def errors_of(data=None, overrides=()):
    from femgran.scene import apply_overrides

    with pytest.raises(SceneError) as exc:
        from_dict(apply_overrides(data or BASE, list(overrides)))
    return exc.value.errors


def test_minimal_scene_resolves_thesis_rule():
    s = from_dict(BASE)
    assert s.x0 == 0.1 and s.h0 == pytest.approx(0.2) and s.geometry.height == pytest.approx(0.4)
    assert s.geometry.length == 1.5 and s.fluid is None and not s.has_fluid
    assert s.reduced_gravity == pytest.approx(9.81)


@pytest.mark.parametrize(
    "a, binary, x0",
    [
        (1.0, False, 0.1),
        (4.5, False, 0.1),
        (5.0, False, 0.05),
        (16.0, False, 0.05),
        (4.0, True, 0.1),
        (4.5, True, 0.05),
        (8.0, True, 0.05),
    ],
)
def test_column_length_rule_tables_31_32(a, binary, x0):
    from femgran.scene import column_length_rule

    assert column_length_rule(a, binary) == x0


@pytest.mark.parametrize(
    "override, message",
    [
        ("species[0].diameter=-0.003", "species[0].diameter: must be > 0 and <= 0.1 m, got -0.003"),
        ("species[0].packing=0.8", "species[0].packing: must be > 0 and < 0.74, got 0.8"),
        ("species[0].packing=0", "species[0].packing: must be > 0 and < 0.74, got 0"),
        ("species[0].friction_angle=95", "species[0].friction_angle: must be >= 0 and < 90 deg"),
        ("species[0].restitution=1.5", "species[0].restitution: must be >= 0 and <= 1, got 1.5"),
        ("species[0].density=-1", "species[0].density: must be > 0"),
        ("geometry.length=0", "geometry.length: must be > 0 and <= 100 m, got 0"),
        ("geometry.slope=70", "geometry.slope: must be >= 0 and < 60 deg, got 70"),
        ("geometry.mesh=hex", "geometry.mesh: must be one of quad, tri, unstructured; got 'hex'"),
        ("geometry.refine=0.5", "geometry.refine: must be >= 1 and <= 64, got 0.5"),
        ("physics.fluid=turbulent", "physics.fluid: must be one of none, buoyancy, laminar"),
        ("physics.coulomb=tensr", "did you mean 'tensor'?"),
        ("physics.friction=3", "physics.friction: must be true or false, got 3"),
        ("physics.sieving_sigma=-1", "physics.sieving_sigma: must be >= 0 and <= 100, got -1"),
        ("physics.mu_i.i0=0", "physics.mu_i.i0: must be > 0 and <= 100, got 0"),
        ("time.t_end=-1", "time.t_end: must be > 0 and <= 10000 s, got -1"),
        ("numerics.fv.dx=0", "numerics.fv.dx: must be > 0 m, got 0"),
        ("numerics.fv.max_iterations=2.5", "numerics.fv.max_iterations: must be an integer"),
        ("numerics.fv.relax_velocity=1.5", "numerics.fv.relax_velocity: must be > 0 and <= 1"),
        ("numerics.fem.element=q2q1", "numerics.fem.element: must be one of rt0-dg0"),
        ("initial.concentration=1.2", "initial.concentration: must be > 0 and <= 1, got 1.2"),
        ('initial.aspect_ratio="big"', "initial.aspect_ratio: must be a number, got 'big'"),
        ("initial.split_fraction=2", "initial.split_fraction: must be >= 0 and <= 1, got 2"),
        ("boundary.solid_wall=sticky", "boundary.solid_wall: must be one of coulomb"),
        ("species[0].diameter=inf", "species[0].diameter: must be a finite number"),
    ],
)
def test_value_rules_name_path_range_and_value(override, message):
    errs = errors_of(overrides=[override])
    assert any(message in e for e in errs), errs


@pytest.mark.parametrize(
    "override, message",
    [
        ("geometry.slpoe=3", "geometry.slpoe: unknown key, did you mean slope?"),
        ("species[0].diamter=0.003", "species[0].diamter: unknown key, did you mean diameter?"),
        ("physics.colisions=true", "physics.colisions: unknown key, did you mean collisions?"),
        ("numerics.fvm.dx=0.01", "numerics.fvm: unknown key, did you mean fv?"),
        ("zzz=1", "zzz: unknown key"),
    ],
)
def test_unknown_keys_suggest_nearest(override, message):
    errs = errors_of(overrides=[override])
    assert any(message in e for e in errs), errs


def test_all_problems_reported_at_once():
    errs = errors_of(overrides=["species[0].diameter=-1", "geometry.slpoe=3", "time.t_end=0"])
    assert len(errs) == 3


def test_required_fields():
    errs = errors_of({"name": "t", "species": [{"name": "g"}], "initial": {"aspect_ratio": 1}})
    assert any("species[0].diameter: required (a number > 0 and <= 0.1 m)" in e for e in errs)
    errs = errors_of({"name": "t", "species": [{"diameter": 0.001}]})
    assert any("initial.aspect_ratio: required" in e for e in errs)
    errs = errors_of({"name": "t", "initial": {"aspect_ratio": 1}})
    assert any("species: at least one" in e for e in errs)


@pytest.mark.parametrize(
    "data_update, overrides, message",
    [
        (
            {"fluid": {"name": "syrup", "density": 3000.0, "viscosity": 1.0}},
            [],
            "species[0].density: must be > fluid.density = 3000 kg/m^3",
        ),
        ({}, ["physics.fluid=laminar"], "physics.fluid: 'laminar' needs a [fluid] table"),
        ({}, ["initial.x_start=1.45"], "initial.x0: the column [1.45, 1.55] m must lie inside"),
        ({}, ["geometry.height=0.15"],
         "initial.h0: the column top y_start + h0 = 0.2 m must be below"),
        ({}, ["geometry.slope=20"], "geometry.slope_length: a sloped channel needs both"),
        (
            {},
            ["geometry.slope=20", "geometry.slope_length=2"],
            "geometry.slope_length: must be < geometry.length = 1.5 m",
        ),
        ({}, ["initial.kind=layered"], "initial.kind: 'layered' needs two species"),
        ({}, ["geometry.refine=2"], "geometry.refine: only the unstructured mesh is refined"),
        ({}, ["numerics.fv.dx=0.08"], "numerics.fv.dx: must be <= half the column's smaller side"),
        ({}, ["time.t_end=0.01"], "time.output_interval: must be <= time.t_end"),
        ({}, ["numerics.fem.dt=0.1"], "numerics.fem.dt: must be <= time.output_interval"),
        ({"initial": {"aspect_ratio": 2.0, "x0": 0.1, "h0": 0.3}}, [],
         "initial.aspect_ratio: 2 contradicts"),
        ({}, ["output.profile_times=[0.5, 9.0]"], "output.profile_times[1]: must be in [0, 2] s"),
    ],
)
def test_consistency_rules(data_update, overrides, message):
    data = {**BASE, **data_update}
    errs = errors_of(data, overrides)
    assert any(message in e for e in errs), errs


def test_binary_order_and_split_rules():
    two = {
        **BASE,
        "species": [{"name": "a", "diameter": 0.003}, {"name": "b", "diameter": 0.001}],
        "initial": {"aspect_ratio": 3.0, "kind": "mixture"},
    }
    errs = errors_of(two)
    assert any(
        "species[0].diameter: binary mixtures list the small grains first" in e for e in errs
    )
    same = {**two, "species": [{"name": "a", "diameter": 0.001}, {"name": "a", "diameter": 0.003}]}
    assert any("species: names must be unique" in e for e in errors_of(same))
    errs = errors_of(two, ["initial.split_fraction=0.5", "species[0].diameter=0.0002"])
    assert any("initial.split_fraction: splits a monodisperse scene" in e for e in errs)
    errs = errors_of(two, ["initial.split_fractions=[0.5, 0.5]", "species[0].diameter=0.0002"])
    assert any("initial.split_fractions: splits a monodisperse scene; it has 2" in e for e in errs)
    # a column holds one species: two listed (without a split) are refused before any solve
    column = {**two, "species": [{"name": "a", "diameter": 0.003},
                                 {"name": "b", "diameter": 0.003}],
              "initial": {"aspect_ratio": 3.0, "kind": "column"}}
    assert any("initial.kind: 'column' holds one species, got 2" in e for e in errors_of(column))


@pytest.mark.parametrize(
    "shares, message",
    [
        ("[0.5]", "initial.split_fractions: needs at least two shares, got [0.5]"),
        ("[0.2, 0.3, 0.6]", "initial.split_fractions: the shares must sum to 1, got 1.1"),
        ("[1.5, -0.5]", "initial.split_fractions[0]: must be in [0, 1], got 1.5"),
    ],
)
def test_split_fractions_name_what_is_wrong(shares, message):
    errs = errors_of(overrides=[f"initial.split_fractions={shares}"])
    assert any(message in e for e in errs), errs
    both = errors_of(overrides=["initial.split_fractions=[0.5, 0.5]", "initial.split_fraction=0.5"])
    assert any("give it or initial.split_fraction, not both" in e for e in both), both


def test_override_parsing_and_list_index():
    assert parse_override("species[0].diameter=0.0007") == (["species", 0, "diameter"], 0.0007)
    assert parse_override("physics.coulomb=tensor") == (["physics", "coulomb"], "tensor")
    assert parse_override("physics.friction=false") == (["physics", "friction"], False)
    with pytest.raises(SceneError, match="expected dotted.key=value"):
        parse_override("physics.friction")
    with pytest.raises(SceneError, match=r"species\[3\]: index out of range"):
        scenes.get("set1", ["species[3].diameter=0.001"])


def test_column_override_replaces_the_files_choice():
    s = scenes.get("set1", ["initial.x0=0.4", "initial.h0=0.05"])  # the file gives a = 3
    assert (s.x0, s.h0, s.aspect_ratio) == (0.4, 0.05, pytest.approx(0.125))
    data = {**BASE, "initial": {"x0": 0.1, "h0": 0.1}}
    from femgran.scene import apply_overrides

    s = from_dict(apply_overrides(data, ["initial.aspect_ratio=3"]))
    assert (s.x0, s.h0) == (0.1, pytest.approx(0.3))


def test_design_examples_of_set():
    s = scenes.get(
        "set1",
        [
            "initial.aspect_ratio=2",
            "species[0].diameter=0.0007",
            "physics.friction=false",
            "numerics.fv.dx=0.00714",
        ],
    )
    assert (s.x0, s.h0, s.species[0].diameter, s.physics.friction) == (0.1, 0.2, 0.0007, False)


TABLE_31 = {
    1: (1.2, 1.7e-5, 3.0e-3),
    2: (1.2, 1.7e-5, 0.7e-3),
    3: (1.2, 1.7e-5, 0.2e-3),
    4: (1000.0, 0.1e-5, 3.0e-3),
    5: (1000.0, 0.1e-5, 0.7e-3),
    6: (1000.0, 0.1e-5, 0.2e-3),
}


@pytest.mark.parametrize("n", sorted(TABLE_31))
def test_packaged_sets_match_table_31(n):
    s = scenes.get(f"set{n}")
    rho, nu, d = TABLE_31[n]
    assert s.fluid.density == rho and s.fluid.viscosity == pytest.approx(rho * nu, rel=1e-12)
    (sp,) = s.species
    assert (sp.diameter, sp.density, sp.packing, sp.restitution, sp.friction_angle) == (
        d,
        2500.0,
        0.6,
        0.95,
        26.0,
    )
    assert (s.numerics.fv.dx, s.numerics.fv.dt, s.geometry.length) == (7.14e-3, 2.5e-3, 1.5)
    assert s.geometry.height == pytest.approx(2 * s.h0)
    for a, x0 in ((2.0, 0.1), (6.0, 0.05)):
        t = scenes.get(f"set{n}", [f"initial.aspect_ratio={a}"])
        assert t.x0 == x0 and t.h0 == pytest.approx(a * x0)


@pytest.mark.parametrize(
    "base, d1, rho",
    [("A1", 0.2e-3, 1.2), ("B1", 0.7e-3, 1.2), ("A2", 0.2e-3, 1000.0), ("B2", 0.7e-3, 1000.0)],
)
def test_packaged_binary_sets_match_table_32(base, d1, rho):
    for name in [n for n in scenes.names() if n.startswith(base + ".")]:
        s = scenes.get(name)
        assert [sp.diameter for sp in s.species] == [d1, 3.0e-3]
        assert s.fluid.density == rho
        assert s.initial.kind == ("layered" if base[0] == "A" else "mixture")
        assert scenes.get(name, ["initial.aspect_ratio=4"]).x0 == 0.1
        assert scenes.get(name, ["initial.aspect_ratio=5"]).x0 == 0.05


def test_experiment_names_follow_table_33():
    names = scenes.names()
    for base, n in (("A1", 7), ("A2", 7), ("B1", 4), ("B2", 4)):
        assert [x for x in names if x.startswith(base + ".")] == [
            f"{base}.{i}" for i in range(1, n + 1)
        ]
    assert "set1" in names and "sloped-set1" in names and "unstructured-set1" in names
    a5 = scenes.get("A1.5").initial
    assert (a5.h1, a5.h2) == (1.0, pytest.approx(2 / 3))
    assert scenes.get("B2.3").initial.small_fraction == 0.75
    with pytest.raises(SceneError, match="no such experiment"):
        scenes.get("A1.9")
    with pytest.raises(SceneError, match="did you mean set1"):
        scenes.get("sett1")


def test_every_packaged_scene_roundtrips_through_toml():
    for name in scenes.names():
        s = scenes.get(name)
        assert from_dict(tomllib.loads(s.to_toml())) == s, name


def test_load_file_with_overrides(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(scenes.get("set4").to_toml())
    s = load(p, ["time.t_end=1.0"])
    assert s.time.t_end == 1.0 and s.fluid.name == "water"
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\nlength = 1")
    with pytest.raises(SceneError, match="not valid TOML"):
        load(bad)
    with pytest.raises(SceneError, match="no such scene file"):
        load(tmp_path / "missing.toml")


def test_scenes_are_frozen():
    s = scenes.get("set1")
    with pytest.raises(AttributeError):
        s.physics.friction = False  # type: ignore[misc]
