# ---
# jupyter:
#   jupytext:
#     formats: py:light
# ---

# # Dry granular column collapse with the finite-volume reference
#
# A column of 3 mm glass beads (thesis table 3.1, set 1) of aspect ratio a = h0/x0 collapses
# in a closed channel without its ambient air. The model (thesis §2.2, without fluid and
# collisions) is, for the solid volume fraction c, velocity u and packing pressure p,
#
# $$ \partial_t (\gamma c) + \nabla\cdot(\gamma c\,u) = 0, \qquad
#    \partial_t(\gamma c u) + \nabla\cdot(\gamma c\,u\otimes u) = \gamma c\,g - \nabla p
#    + \nabla\cdot\tau, $$
#
# with the packing switch p ≥ 0, c ≤ c*, p (c* − c) = 0 (eq. 2.19) and Mohr–Coulomb shear
# |τ_xy| ≤ p tan φ (eq. 2.20). The thesis measures the front speed u_F = max dx_F/dt by the
# equivalent height h_e = u_F²/(2g): h_e/h0 = 0.4 for 1 ≤ a ≤ 3 (eq. 5.2).
#
# Run it as `python demos/dry_column_collapse.py --dx 0.01 --a 2 --out results/demo-dry`.

# +
import argparse
import json
import math

from femgran import scenes
from femgran.closures.scales import equivalent_height_ratio
from femgran.run import run

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--dx", type=float, default=0.01, help="cell size (m)")
parser.add_argument("--a", type=float, default=2.0, help="aspect ratio h0/x0")
parser.add_argument("--length", type=float, default=1.0, help="channel length (m)")
parser.add_argument("--t-end", type=float, default=1.5, help="simulated time (s)")
parser.add_argument("--out", default="results/demo-dry", help="output folder")
args = parser.parse_args()
# -

# The scene is the packaged `set1` with the fluid and the collisional stress switched off: a
# scene turns on only the physics it needs.

scene = scenes.get("set1", [
    "physics.fluid=none", "physics.collisions=false",
    f"initial.aspect_ratio={args.a}", f"numerics.fv.dx={args.dx}",
    f"geometry.length={args.length}", f"time.t_end={args.t_end}",
    f"output.profile_times=[{args.t_end / 4}, {args.t_end / 2}]",
])

# The run writes summary.json, timeseries.csv, fields.pvd (open it in ParaView) and PNG plots.

result = run(scene, backend="fv", out=args.out)
s = result.summary
a = scene.aspect_ratio
expected = float(equivalent_height_ratio(a)) if 1 <= a <= 16 else math.nan
print(json.dumps({k: s[k] for k in ("status", "front_speed_max", "h_e_over_h0", "runout",
                                     "time_to_rest", "mass_drift_rel", "wall_time_s")}, indent=1))
print(f"h_e/h0 = {s['h_e_over_h0']:.3f} (thesis fit 5.2: {expected:.3f}); files in {args.out}")
