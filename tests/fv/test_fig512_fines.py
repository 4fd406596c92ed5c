"""Thesis figure 5.12 (§5.2.2) with the FV reference: the front's Froude number
Fr = u_F/√(2 g′ h_e) against the initial fraction of fines, set A1 (0.2 + 3 mm glass beads in
air) and A2 (the same in water), as the thesis simulated them: h0/x0 = 6 (x0 = 0.05 m,
h0 = 0.3 m, h_e/h0 = 0.76 · 6^−0.58 = 0.270 from eq. 5.2), σ = 1.4, the packaged scenes (k–ε
fluid, Coulomb friction, no collisions), Δt = 2.5 ms, on 1 cm cells (the thesis's 7.14 mm is
unaffordable here; at 2 cm the column is 2.5 cells wide), a 1 m channel, u_F over 0.025 s
samples. The thesis: "in air the front speed increases when the initial volume fraction of
small grains increases until ~27 % ... and falls beyond"; "in water the increment in front speed
... is damped, and the maximum ... is shifted toward the left".

Measured (FV, this machine, 2 cores shared; 2–8 min a run; air to 0.7 s, water to 0.9 s):

| scene | % small | u_F air (m/s) | Fr air | scene | u_F water (m/s) | Fr water |
|---|---|---|---|---|---|---|
| A1.1 | 0 | 1.535 | 1.220 | A2.1 | 0.360 | 0.369 |
| A1.4 | 28.6 | 1.506 | 1.197 | A2.4 | 0.321 | 0.329 |
| A1.7 | 100 | 1.598 | 1.270 | A2.7 | 0.327 | 0.336 |

Reproduced: water slows the front 3.3–3.8 fold at every fraction of fines. Not reproduced in
air: the all-fines column (A1.7) is the fastest and 28.6 % (A1.4) is the slowest of the three,
not a maximum. In water the fines slow the front (Fr 0.369 → 0.329 at 28.6 %), so the rise is
"damped" only in the sense that there is none; but the water fronts have not reached a
constant speed by 0.9 s (A2.4 and A2.7 are fastest in their last sample, A2.1's maximum is a
transient at 0.2 s), so the water curve is not a measurement of the thesis's u_F.
Dry (``physics.fluid=none``) A1.1 and A1.7 give the same u_F, 1.546 m/s (without collisions the
diameter enters only through the fluid): k–ε air slows the 3 mm column by 0.7 % and speeds the
0.2 mm column up by 3.4 %; dry, sieving alone lifts A1.4 to 1.572 m/s (it then diverges at
0.645 s, the dry species step having no trace rule), air removes that gain. Repeat one point with
``femgran run A1.4 --backend fv --set initial.aspect_ratio=6 --set numerics.fv.dx=0.01
--set geometry.length=1.0 --set time.t_end=0.7``.
"""

import functools

import pytest

from femgran import scenes
from femgran.closures.scales import equivalent_height_ratio, froude_number, reduced_gravity
from femgran.run import run

COLUMN = ["initial.aspect_ratio=6", "numerics.fv.dx=0.01", "numerics.fv.dt=0.0025",
          "geometry.length=1.0", "output.paraview=false", "output.png=false"]
T_END = {"A1": 0.7, "A2": 0.9}


def froude(name: str) -> float:
    """Fr of one packaged scene run as the thesis's figure 5.12 column."""
    s = scenes.get(name, COLUMN + [f"time.t_end={T_END[name[:2]]}"])
    res = run(s, backend="fv")
    assert res.status == "completed", res.summary["message"]
    assert res.summary["mass_drift_rel"] < 1e-12
    g_red = reduced_gravity(s.species[0].density, s.fluid.density, s.physics.gravity)
    h_e = float(equivalent_height_ratio(6.0)) * s.h0
    return float(froude_number(res.summary["front_speed_max"], g_red, h_e))


@functools.lru_cache(maxsize=None)
def froude_of(name: str) -> float:
    return froude(name)


@pytest.mark.slow
def test_water_slows_the_front_at_every_fraction_of_fines():
    for i in (1, 4, 7):  # measured Fr air / water: 1.220 / 0.369, 1.197 / 0.329, 1.270 / 0.336
        assert froude_of(f"A2.{i}") < 0.5 * froude_of(f"A1.{i}"), i


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="not reproduced: in air Fr = 1.220 / 1.197 / 1.270 at"
                   " 0 / 28.6 / 100 % fines (A1.1 / A1.4 / A1.7, a = 6, 1 cm): the all-fines"
                   " column is the fastest, 28.6 % the slowest")
def test_in_air_the_front_is_fastest_near_the_optimal_packing():
    peak = froude_of("A1.4")
    assert peak > froude_of("A1.1") and peak > froude_of("A1.7")
