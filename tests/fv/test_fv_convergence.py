"""Convergence of the FV reference in Δt at fixed cells (issue 3: "report the observed order").

The dry a = 2 column (x0 = 0.1 m, φ = 26°, no collisions, 0.8 m channel, to 1 s) on 1 cm
cells with the donor inflow rule, Δt halved from 4 ms to 0.25 ms (measured 2026-12-14,
`femgran run set1 --backend fv --set physics.fluid=none --set physics.collisions=false --set
initial.aspect_ratio=2 --set initial.x0=0.1 --set geometry.length=0.8 --set time.t_end=1.0 --set
time.output_interval=0.01 --set numerics.fv.inflow=donor --set numerics.fv.dx=0.01 --set
numerics.fv.dt=DT`): runout 3.843 / 3.846 / 3.839 / 3.821 / 3.810 x0, largest gap between the
front curves of successive levels 0.036 / 0.015 / 0.0088 / 0.0058 h0 (orders 1.3, 0.7, 0.6).
The curve converges in Δt, slowly; in Δx it does not (rung 10, README: +1 x0 per halving).
"""

import numpy as np
import pytest

from femgran import scenes
from femgran.run import run

COLUMN = ["physics.fluid=none", "physics.collisions=false", "initial.aspect_ratio=2",
          "initial.x0=0.1", "geometry.length=0.8", "time.t_end=1.0", "time.output_interval=0.01",
          "numerics.fv.inflow=donor", "numerics.fv.dx=0.01", "output.paraview=false",
          "output.png=false"]


def _front(dt: float):
    res = run(scenes.get("set1", [*COLUMN, f"numerics.fv.dt={dt!r}"]), backend="fv")
    assert res.status == "completed", res.summary["message"]
    assert res.summary["time_to_rest"] is not None
    assert res.summary["mass_drift_rel"] < 1e-12
    return res.series["t"], res.series["x_front"], res.summary["runout"]


@pytest.mark.slow
def test_front_curve_converges_as_the_time_step_is_halved():
    h0 = 0.2
    levels = [_front(dt) for dt in (0.002, 0.001, 0.0005)]
    gaps = []
    for (tc, xc, _), (tf, xf, _) in zip(levels, levels[1:]):
        gaps.append(np.max(np.abs(np.interp(tc, tf, xf) - xc)) / h0)
    # measured 0.0147 then 0.0088 h0: order 0.74 (a non-converging curve keeps its gap, as the
    # refinement in Δx does: 0.51, 0.54, 0.53 h0)
    assert gaps[1] < 0.8 * gaps[0], gaps
    assert gaps[1] < 0.02
    runouts = [r for _, _, r in levels]
    assert max(runouts) - min(runouts) < 0.01 * runouts[0], runouts  # measured 3.846–3.821


@pytest.mark.slow
@pytest.mark.parametrize("inflow, rate, runout", [
    pytest.param("packed", "thesis", None, marks=pytest.mark.xfail(
        strict=True, reason="a burst of the resting deposit stops the run at 0.646 s (energy"
        " check): the packed rule's inflow weight on a dilute rain sets off the explicit"
        " collisional pressure of the thesis's shear rate (README, rung 10)")),
    ("donor", "thesis", 4.68),
    ("packed", "deviatoric", 4.86)])
def test_collapse_with_collisional_stress_on_half_centimetre_cells_runs_through(inflow, rate,
                                                                                runout):
    """Dry a = 2 column with the collisional stress at 0.5 cm, Δt = 1 ms, to 1 s: completes with
    the donor rule (runout 4.68 x0, measured) or with the deviatoric shear rate in the
    temperature (4.86 x0), bursts with the packed rule and the thesis's shear rate."""
    s = scenes.get("set1", ["physics.fluid=none", "physics.collisions=true",
                            f"physics.collisional_rate={rate}", "initial.aspect_ratio=2",
                            "initial.x0=0.1", "geometry.length=0.8", "numerics.fv.dt=0.001",
                            "numerics.fv.dx=0.005", "time.t_end=1.0",
                            f"numerics.fv.inflow={inflow}", "output.paraview=false",
                            "output.png=false"])
    res = run(s, backend="fv")
    assert res.status == "completed", res.summary["message"]
    assert res.summary["mass_drift_rel"] < 1e-12
    if runout is not None:  # the expected failures are expected to stop, not to land elsewhere
        assert res.summary["runout"] == pytest.approx(runout, abs=0.05)
