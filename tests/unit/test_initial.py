"""Initial volume fractions (thesis §3.1, tables 3.1–3.3): columns, beds, splits, mixtures.

The expected values are written out from the thesis's formulas here, not taken from
:mod:`femgran.initial`: c = 0.6, d1/d2 = 0.2/3 (sets A) and 0.7/3 (sets B), the interstitial
fill (1 − √(d1/d2)) c (1 − c) of eq. 2.54 and the Fedors–Landel packing of eq. 2.50.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from femgran import scenes
from femgran.closures.packing import small_packed, species_packing_limits
from femgran.initial import bed_height, effective_species, initial_fractions, percent_small

C = 0.6  # loose packing of every packaged species
RATIO_A = 0.2e-3 / 3e-3  # d1/d2 of sets A1, A2
RATIO_B = 0.7e-3 / 3e-3  # d1/d2 of sets B1, B2
FILL_A = (1.0 - math.sqrt(RATIO_A)) * C * (1.0 - C)  # eq. 2.54: small grains in the voids
# the interstitial layer of the A columns: the Fedors–Landel optimum of eq. 2.50, X2 = 1/(2 − c)
# at its packing c + FILL_A, so that Σ c lies on the mixture's packing c*(X2) (initial.py)
OPT_A = C + FILL_A
LAYER_LARGE_A = OPT_A / (2.0 - C)
LAYER_SMALL_A = OPT_A * (1.0 - C) / (2.0 - C)
EXPERIMENTS = tomllib.loads(
    resources.files("femgran.scenes").joinpath("experiments.toml").read_text()
)


def fedors_landel(ratio: float, x_large: float, c: float = C) -> float:
    """Eq. 2.50, written out again for the tests."""
    gain = (1.0 - math.sqrt(ratio)) * c * (2.0 - c)
    if x_large <= 1.0 / (2.0 - c):
        return gain * (1.0 - c) * x_large + c
    return gain * (1.0 - x_large) + c


def sample_box(scene, dx: float, margin: float = 0.01):
    """Cell centres (x, y) and cell area of a grid of size dx over the column and a margin.

    The grid starts half a cell off the column's edges' multiples, so no centre sits on an edge
    and the error of the midpoint rule is that of the cut cells along the column's boundary.
    """
    x_lo = max(scene.initial.x_start - margin, 0.0)
    x_hi = scene.initial.x_start + scene.x0 + margin
    y_hi = float(bed_height(scene, np.array([x_lo]))[0]) + scene.h0 + margin
    xs = np.arange(x_lo + 0.37 * dx, x_hi, dx)
    ys = np.arange(0.37 * dx, y_hi, dx)
    x, y = np.meshgrid(xs, ys)
    return x, y, dx * dx


# -- monodisperse columns -----------------------------------------------------------------------


def test_column_inside_is_packed_outside_empty():
    s = scenes.get("set1")  # x0 = 0.1 m, h0 = 0.3 m
    x = np.array([0.0, 0.05, 0.1, 0.05, 0.05, 0.1001, 0.05, 0.5, 0.05])
    y = np.array([0.0, 0.15, 0.3, 0.0, 0.3, 0.15, 0.3001, 0.01, -0.01])
    (c,) = initial_fractions(s, x, y)
    assert c.shape == x.shape
    np.testing.assert_array_equal(c, [C, C, C, C, C, 0, 0, 0, 0])


def test_column_concentration_and_x_start():
    s = scenes.get("set1", ["initial.concentration=0.5", "initial.x_start=0.2"])
    assert s.x0 == 0.1 and s.h0 == pytest.approx(0.3)
    x = np.array([0.19, 0.2, 0.25, 0.3, 0.31, 0.05])
    (c,) = initial_fractions(s, x, np.full_like(x, 0.1))
    np.testing.assert_array_equal(c, [0, 0.3, 0.3, 0.3, 0, 0])
    # broadcasting: a row of x against a column of y gives the full grid
    (grid,) = initial_fractions(s, np.array([[0.25, 0.5]]), np.array([[0.1], [0.4]]))
    np.testing.assert_array_equal(grid, [[0.3, 0.0], [0.0, 0.0]])


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("set1", []),
        ("set1", ["initial.concentration=0.8", "initial.x_start=0.3"]),
        ("set6", []),  # a = 6 > 4.5: x0 = 0.05 m
        ("unstructured-set1", []),
        ("sloped-set1", []),  # the column is a layer of vertical thickness h0 on a 20° bed
    ],
)
def test_column_solid_volume_is_x0_h0_c(name, overrides):
    s = scenes.get(name, overrides)
    exact = s.x0 * s.h0 * s.initial.concentration * C
    perimeter = 2.0 * (s.x0 / math.cos(math.radians(s.geometry.slope)) + s.h0)
    for dx in (1e-3, 5e-4):
        x, y, area = sample_box(s, dx)
        (c,) = initial_fractions(s, x, y)
        volume = float(c.sum()) * area
        # the midpoint rule misjudges only cells cut by the boundary: at most its length × dx
        assert volume == pytest.approx(exact, abs=perimeter * dx * C * s.initial.concentration)
    # at the finer grid the error is far below the bound: edges are straight, errors cancel
    assert volume == pytest.approx(exact, rel=2e-3)


def test_sloped_bed_and_the_column_follows_it():
    s = scenes.get("sloped-set1")  # 20° reach 0.5 m long, a = 1: x0 = h0 = 0.1 m
    rise = 0.5 * math.tan(math.radians(20.0))
    x = np.array([0.0, 0.1, 0.25, 0.5, 0.7, 1.5])
    np.testing.assert_allclose(
        bed_height(s, x), [rise, 0.8 * rise, 0.5 * rise, 0.0, 0.0, 0.0], atol=1e-15
    )
    np.testing.assert_array_equal(bed_height(scenes.get("set1"), x), np.zeros_like(x))
    # Along verticals through the column, c = c exactly between the bed and h0 above it.
    for xc in (0.001, 0.03, 0.07, 0.099):
        b = rise * (1.0 - xc / 0.5)
        y = np.linspace(0.0, 0.4, 4001)
        (c,) = initial_fractions(s, np.full_like(y, xc), y)
        inside = (y >= b) & (y <= b + s.h0)
        np.testing.assert_array_equal(c, np.where(inside, C, 0.0))
        assert c[y < b].sum() == 0 and c[np.searchsorted(y, b + 0.01)] == C


def test_split_fractions_run_one_species_as_n_identical_ones():
    mono = scenes.get("set1")
    s = scenes.get("set1", ["initial.split_fractions=[0.2, 0.3, 0.5]"])
    assert s.initial.split == (0.2, 0.3, 0.5)
    assert scenes.get("set1", ["initial.split_fraction=0.3"]).initial.split == (0.3, 0.7)
    assert mono.initial.split is None
    assert [sp.name for sp in effective_species(s)] == [
        "beads-3mm-a", "beads-3mm-b", "beads-3mm-c"]
    x, y, _ = sample_box(s, 5e-3, margin=0.05)
    (ref,) = initial_fractions(mono, x, y)
    parts = initial_fractions(s, x, y)
    assert len(parts) == 3
    for share, part in zip((0.2, 0.3, 0.5), parts):
        np.testing.assert_array_equal(part, share * ref)


def test_split_fraction_two_identical_species_sum_to_the_monodisperse_field():
    mono = scenes.get("set1")
    s = scenes.get("set1", ["initial.split_fraction=0.3"])
    assert effective_species(mono) == mono.species
    a, b = effective_species(s)
    assert (a.name, b.name) == ("beads-3mm-a", "beads-3mm-b")
    for sp in (a, b):
        assert (sp.diameter, sp.density, sp.packing, sp.friction_angle) == (
            0.003,
            2500.0,
            C,
            26.0,
        )
    x, y, _ = sample_box(s, 5e-3, margin=0.05)
    (ref,) = initial_fractions(mono, x, y)
    c_a, c_b = initial_fractions(s, x, y)
    np.testing.assert_allclose(c_a + c_b, ref, rtol=1e-15, atol=0)
    full = ref > 0
    assert full.any() and (~full).any()
    np.testing.assert_allclose(c_a[full] / c_b[full], 0.3 / 0.7, rtol=1e-14)
    np.testing.assert_allclose(c_a[full], 0.3 * C, rtol=1e-15)
    assert not c_a[~full].any() and not c_b[~full].any()
    assert percent_small(s) is None and percent_small(mono) is None


# -- layered columns of the A sets (table 3.3) --------------------------------------------------


def expected_layers(h1: float, h2: float, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """c1 (small) and c2 (large) at heights eta (units of h0) of a table-3.3 layered column."""
    filled = eta < min(h1, h2)
    c2 = np.where(eta < h2, np.where(filled, LAYER_LARGE_A, C), 0.0)
    c1 = np.where(filled, LAYER_SMALL_A, 0.0)
    c1 = np.where((eta > h2) & (eta < h1), C, c1)
    return c1, c2


A_EXPERIMENTS = [f"{base}.{n}" for base in ("A1", "A2") for n in range(1, 8)]


@pytest.mark.parametrize("name", A_EXPERIMENTS)
def test_layered_columns_of_table_33(name):
    s = scenes.get(name)
    ini = s.initial
    exp = EXPERIMENTS["A"][name.split(".")[1]]
    assert (ini.kind, ini.h1, ini.h2) == ("layered", exp["h1"], exp["h2"])
    small, large = s.species
    assert small.diameter / large.diameter == pytest.approx(RATIO_A)
    assert FILL_A == pytest.approx(0.17803, abs=1e-5)
    # heights off the layer interfaces (0, 1/3, 2/3, 1): the interior of every layer
    eta = np.array([0.01, 0.2, 0.32, 0.35, 0.5, 0.65, 0.7, 0.9, 0.99])
    for xc in (0.001, 0.05, 0.099):
        c1, c2 = initial_fractions(s, np.full_like(eta, xc), eta * s.h0)
        e1, e2 = expected_layers(ini.h1, ini.h2, eta)
        np.testing.assert_allclose(c1, e1, rtol=1e-14, atol=0)
        np.testing.assert_allclose(c2, e2, rtol=1e-14, atol=0)
    # above and beside the column there are no grains of either size
    c1, c2 = initial_fractions(s, np.array([0.05, 0.11]), np.array([1.01 * s.h0, 0.5 * s.h0]))
    assert not c1.any() and not c2.any()


@pytest.mark.parametrize("name", ["A1.1", "A1.4", "A1.5", "A1.7"])
def test_layered_solid_volume_of_each_species(name):
    s = scenes.get(name)
    h1, h2 = s.initial.h1, s.initial.h2
    filled = min(h1, h2)
    large = s.x0 * s.h0 * (filled * LAYER_LARGE_A + (h2 - filled) * C)
    small = s.x0 * s.h0 * (filled * LAYER_SMALL_A + max(h1 - h2, 0.0) * C)
    x, y, area = sample_box(s, 5e-4)
    c1, c2 = initial_fractions(s, x, y)
    bound = 2.0 * (s.x0 + s.h0) * 5e-4 * C
    assert float(c1.sum()) * area == pytest.approx(small, abs=bound)
    assert float(c2.sum()) * area == pytest.approx(large, abs=bound)


@pytest.mark.parametrize("name, bed_small, bed_large", [("A1.1", 0.0, C), ("A1.7", C, 0.0)])
def test_layer_of_zero_height_holds_no_grains_even_on_the_bed(name, bed_small, bed_large):
    # Vertex-based interpolation points lie on the bed line (eta = 0): A.1 has no small grains
    # at all and A.7 no large ones, there too.
    s = scenes.get(name)
    x = np.array([0.0, 0.05, 0.1])
    c1, c2 = initial_fractions(s, x, np.zeros_like(x))
    np.testing.assert_array_equal(c1, np.full(3, bed_small))
    np.testing.assert_array_equal(c2, np.full(3, bed_large))


@pytest.mark.parametrize("packing", [0.55, 0.6, 0.62])
def test_interstitial_layer_is_the_fedors_landel_optimum_on_its_packing(packing):
    # Where the small grains fill the voids of the large ones the layer has the composition
    # X2 = 1/(2 − c) of the Fedors–Landel peak (eq. 2.50; "the small spheres fill all the
    # voids", thesis §2.4.1) at that peak, c + (1 − √(d1/d2)) c (1 − c): Σ c is the mixture's
    # packing c*(X2) of the layer's own composition (not above it, as large grains at c with
    # the eq. 2.54 fill on top would be: 0.778 against c*(0.771) = 0.743 for c = 0.6), so both
    # species are at their limits c_α* = c* − c_β (2.51).
    s = scenes.get(
        "A1.4", [f"species[0].packing={packing}", f"species[1].packing={packing}"]
    )
    c1, c2 = initial_fractions(s, np.array([0.05]), np.array([0.5 * s.h0]))
    peak = packing + (1.0 - math.sqrt(RATIO_A)) * packing * (1.0 - packing)
    assert c1[0] + c2[0] == pytest.approx(peak, rel=1e-14)
    assert c2[0] / (c1[0] + c2[0]) == pytest.approx(1.0 / (2.0 - packing), rel=1e-14)
    assert c1[0] + c2[0] == pytest.approx(
        fedors_landel(RATIO_A, c2[0] / (c1[0] + c2[0]), packing), rel=1e-14)
    c1_star, _ = species_packing_limits(c1, c2, RATIO_A, packing, sigma=0.0)
    assert c1[0] == pytest.approx(c1_star[0], abs=1e-15)
    assert c2[0] < packing  # the large grains do not touch: eq. 2.54's sifting branch is off
    assert bool(small_packed(c1 + 1e-15, c2, RATIO_A, packing)[0])


# -- homogeneous mixtures of the B sets (table 3.3) ---------------------------------------------

B_EXPERIMENTS = [f"{base}.{n}" for base in ("B1", "B2") for n in range(1, 5)]


@pytest.mark.parametrize("name", B_EXPERIMENTS)
def test_mixtures_are_at_the_fedors_landel_packing(name):
    s = scenes.get(name)
    x1 = EXPERIMENTS["B"][name.split(".")[1]]["small_fraction"]
    assert (s.initial.kind, s.initial.small_fraction) == ("mixture", x1)
    small, large = s.species
    assert small.diameter / large.diameter == pytest.approx(RATIO_B)
    c_mix = fedors_landel(RATIO_B, 1.0 - x1)
    x, y, area = sample_box(s, 1e-3)
    c1, c2 = initial_fractions(s, x, y)
    full = c1 + c2 > 0
    np.testing.assert_allclose(c1[full], x1 * c_mix, rtol=1e-14)
    np.testing.assert_allclose(c2[full], (1.0 - x1) * c_mix, rtol=1e-14)
    # homogeneous: everywhere in the column, and the column holds x0 h0 c*
    assert float((c1 + c2).sum()) * area == pytest.approx(
        s.x0 * s.h0 * c_mix, abs=2.0 * (s.x0 + s.h0) * 1e-3 * c_mix
    )
    # packed (eq. 2.51/2.52 with the local X2): each species at its limit c_α*
    c1_star, _ = species_packing_limits(c1[full], c2[full], RATIO_B, C, sigma=0.0)
    np.testing.assert_allclose(c1[full], c1_star, atol=1e-14)
    if 0 < x1 < 1:
        assert c_mix > C  # a binary mixture packs denser than either size alone


# -- "% small" of table 3.3 ---------------------------------------------------------------------
#
# percent_small = 100 ∫∫ c1 / ∫∫ (c1 + c2): the small grains' share of the column's solid volume.
# Table 3.3's caption prints the area mean of c1/(c1 + c2) instead; for the homogeneous B columns
# the two are the same, for the layered A columns only the volume share gives the table's values
# from a layered column: with large grains at c = 0.6 and c1 = 0.222 in their interstices (the
# experiment's "filling without forcing the large particles apart"), the volume shares are
# 11.0/19.8/27.0/46.5/70.3 % (table: 11/20/27/47/70) and the area means 9.0/18.0/27.0/51.3/75.7 %.
# That column is 5.6 % above the mixture's peak packing 0.778 (eq. 2.50), which the model cannot
# start from; femgran's layer is the Fedors–Landel optimum on its packing (c2 = 0.5557,
# c1 = 0.2223, X1 = (1 − c)/(2 − c) = 0.2857), whose volume shares are, exactly,
#
#   experiment   h1    h2    thesis   femgran (exact)   midpoint rule, n = 400 (femgran show)
#   A.1          0     1       0        0.00              0.00
#   A.2          1/3   1      11       11.24             11.21
#   A.3          2/3   1      20       20.62             20.64
#   A.4          1     1      27       28.57             28.57
#   A.5          1     2/3    47       48.45             48.40
#   A.6          1     1/3    70       71.90             71.97
#   A.7          1     0     100      100.00            100.00
#   B.1–B.4      X1 = 0.25, 0.50, 0.75, 1: 25, 50, 75, 100 in both.
#
# (The previous construction, large grains at c with c1 = FILL_A and the area mean, gave
# 7.6/15.3/22.9/48.6/74.3 %.)


def model_percent_small(h1: float, h2: float) -> float:
    filled = min(h1, h2)
    small = filled * LAYER_SMALL_A + max(h1 - h2, 0.0) * C
    large = filled * LAYER_LARGE_A + (h2 - filled) * C
    return 100.0 * small / (small + large)


def test_percent_small_definition_reproduces_table_33_from_the_experiments_column():
    # the thesis's own column (large grains at c, c1 = 0.222 in the voids: X1 = 0.27 where
    # filled) has table 3.3's values as its volume shares, not as its area means
    c1_l, c2_l = 0.27 / 0.73 * C, C
    vol, area = [], []
    for n in range(2, 7):
        exp = EXPERIMENTS["A"][str(n)]
        h1, h2 = exp["h1"], exp["h2"]
        filled = min(h1, h2)
        small = filled * c1_l + max(h1 - h2, 0.0) * C
        large = filled * c2_l + (h2 - filled) * C
        vol.append(100 * small / (small + large))
        area.append(100 * (filled * c1_l / (c1_l + c2_l) + max(h1 - h2, 0.0)))
        thesis = exp["percent_small"]
        assert round(vol[-1]) == thesis, n
    assert max(abs(a - EXPERIMENTS["A"][str(n)]["percent_small"])
               for a, n in zip(area, range(2, 7))) > 4.0


@pytest.mark.parametrize("base", ["A1", "A2"])
def test_percent_small_of_the_a_sets(base):
    got, thesis = [], []
    for n in range(1, 8):
        s = scenes.get(f"{base}.{n}")
        exp = EXPERIMENTS["A"][str(n)]
        model = model_percent_small(exp["h1"], exp["h2"])
        # n = 1200 puts the layer interfaces at 1/3 and 2/3 between sample rows: exact
        assert percent_small(s, n=1200) == pytest.approx(model, abs=1e-9), n
        # the default n = 400 misplaces an interface by at most one row of the 400
        p = percent_small(s)
        assert p == pytest.approx(model, abs=100.0 / 400), n
        got.append(p)
        thesis.append(exp["percent_small"])
    assert got[0] == 0.0 and got[-1] == 100.0
    assert all(a < b for a, b in zip(got, got[1:]))
    # within 2 points of table 3.3 (largest: A.6, 71.97 against 70; A.4, 28.57 against 27)
    np.testing.assert_allclose(got, thesis, atol=2.0)
    np.testing.assert_allclose(
        got, [0.0, 11.2, 20.6, 28.6, 48.4, 72.0, 100.0], atol=0.05
    )  # what `femgran show` prints, to its one decimal


@pytest.mark.parametrize("base", ["B1", "B2"])
def test_percent_small_of_the_b_sets_matches_table_33(base):
    for n in range(1, 5):
        s = scenes.get(f"{base}.{n}")
        thesis = EXPERIMENTS["B"][str(n)]["percent_small"]
        assert thesis == 100 * EXPERIMENTS["B"][str(n)]["small_fraction"]
        assert percent_small(s) == pytest.approx(thesis, abs=1e-12), n
