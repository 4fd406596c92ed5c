"""Regenerate the known-good numbers of tests/regression (run after an intended change).

    python tests/regression/regenerate.py

Each case is a small FV run; the numbers go to known_good.json with the commit they came from.
"""

import json
import subprocess
from pathlib import Path

from femgran import scenes
from femgran.run import run

HERE = Path(__file__).resolve().parent

CASES = {
    "dry-a2-2cm": ["physics.fluid=none", "physics.collisions=false", "initial.aspect_ratio=2",
                   "geometry.length=0.8", "numerics.fv.dx=0.02", "time.t_end=1.5"],
    "dry-a2-2cm-frictionless": ["physics.fluid=none", "physics.collisions=false",
                                "physics.friction=false", "initial.aspect_ratio=2",
                                "geometry.length=0.8", "numerics.fv.dx=0.02",
                                "time.t_end=0.3"],
    "dry-a2-2cm-collisions": ["physics.fluid=none", "physics.collisions=true",
                              "initial.aspect_ratio=2", "geometry.length=0.8",
                              "numerics.fv.dx=0.02", "time.t_end=1.5"],
}
KEYS = ["x_front_final", "runout", "front_speed_max", "time_to_rest", "steps"]


def compute(name: str) -> dict:
    """The regression numbers of one case."""
    res = run(scenes.get("set1", CASES[name]), backend="fv")
    return {k: res.summary[k] for k in KEYS}


if __name__ == "__main__":
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, cwd=HERE).stdout.strip()
    data = {"commit": commit, "cases": {name: compute(name) for name in CASES}}
    (HERE / "known_good.json").write_text(json.dumps(data, indent=2) + "\n")
    print(json.dumps(data, indent=2))
