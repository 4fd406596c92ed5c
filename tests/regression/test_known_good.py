"""Known-good numbers of small FV runs: a change to them must be intended (regenerate.py)."""

import json
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from regenerate import CASES, compute  # noqa: E402

KNOWN = json.loads((HERE / "known_good.json").read_text())["cases"]


@pytest.mark.parametrize("name", sorted(CASES))
def test_fv_case_matches_known_good(name):
    got = compute(name)
    want = KNOWN[name]
    assert got["steps"] == want["steps"]
    for key in ("x_front_final", "runout", "front_speed_max"):
        assert got[key] == pytest.approx(want[key], rel=1e-6, abs=1e-9), key
    if want["time_to_rest"] is None:
        assert got["time_to_rest"] is None
    else:
        assert got["time_to_rest"] == pytest.approx(want["time_to_rest"], abs=1e-9)
