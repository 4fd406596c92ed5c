"""Thesis figure 5.5 / §5.1.3 with the FV reference: the front in water is slower than in air for
the same grains, and "the front speed decreases when the grain size decreases, and this
behaviour is even more pronounced in water" (thesis ch. 6).

The scenes as packaged (k–ε fluid, collisional stress, Coulomb walls), a = 2, x0 = 0.1 m,
L = 0.8 m, 1 cm cells, Δt = 2.5 ms, to 1 s. Measured (FV, this machine, about a minute each):

| set | fluid | d (mm) | u_F (m/s) | (x_F − x0)/x0 at 1 s |
|---|---|---|---|---|
| 1 | air | 3 | 1.123 | 3.78 |
| 2 | air | 0.7 | 1.258 | 4.01 |
| 3 | air | 0.2 | 1.344 | 4.55 |
| 4 | water | 3 | 0.351 | 2.34 |
| 5 | water | 0.7 | 0.350 | 2.60 |
| 6 | water | 0.2 | 0.360 | 2.81 |

Water slows the front threefold (reproduced). The grain-size trend is not: in air the FV front
is *faster* for smaller grains (the collisional viscosity, ∝ d², falls with d while the air's
drag stays small), in water it is flat within 3 %. Repeat with
``femgran run set6 --backend fv --set initial.aspect_ratio=2 --set geometry.length=0.8
--set numerics.fv.dx=0.01 --set numerics.fv.dt=0.0025 --set time.t_end=1.0``.
"""

import pytest

from femgran import scenes
from femgran.run import run

COLUMN = ["initial.aspect_ratio=2", "initial.x0=0.1", "geometry.length=0.8",
          "numerics.fv.dx=0.01", "numerics.fv.dt=0.0025", "time.t_end=1.0",
          "output.paraview=false", "output.png=false"]


def _front_speed(name: str) -> float:
    res = run(scenes.get(name, COLUMN), backend="fv")
    assert res.status == "completed", res.summary["message"]
    assert res.summary["mass_drift_rel"] < 1e-12
    return res.summary["front_speed_max"]


@pytest.mark.slow
def test_front_in_water_is_slower_than_in_air_for_the_same_grains():
    air, water = _front_speed("set1"), _front_speed("set4")
    assert water < 0.5 * air  # measured 0.351 against 1.123 m/s


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="not reproduced: set 6 (0.2 mm) 0.360 m/s against set 4"
                   " (3 mm) 0.351 m/s in water; in air the smaller grains are faster")
def test_front_is_slower_for_smaller_grains_in_water():
    assert _front_speed("set6") < 0.9 * _front_speed("set4")
