"""The trace case shared by the dry and the moving-fluid species tests.

A 0.1 m wide A1.4 column at 2 cm: 0.2 mm fines packed at the base, 3 mm grains packed on top,
and a trace c = 1e-11 of large grains crept into the fines' top row (cell (2, 4)).
"""

import numpy as np

from femgran import scenes
from femgran.fv.solver import FVSolver


def trace_in_packed_fines(extra, steps: int = 4):
    """The solver after ``steps`` steps of 2.5 ms from the trace state (``extra``: overrides).

    ``sol.step_infos`` holds the steps' :class:`~femgran.fv.solver.StepInfo`.
    """
    s = scenes.get("A1.4", [*extra, "initial.aspect_ratio=2", "initial.x0=0.1",
                            "geometry.length=0.2", "numerics.fv.dx=0.02"])
    sol = FVSolver(s)
    cs = np.zeros_like(sol.cs)
    cs[0, :5, :5] = 0.6  # fines packed at the base of a 0.1 m wide column
    cs[1, :5, 5:10] = 0.6  # large grains packed on top of them
    cs[1, 2, 4] = 1e-11  # the trace, in the fines' top row
    sol.cs = cs
    sol._sync()
    sol.masses0 = sol.masses()
    sol.mass0 = sum(sol.masses0)
    sol.step_infos = [sol.step() for _ in range(steps)]
    return sol
