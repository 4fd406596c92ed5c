"""Every literate demo runs, tiny."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_dry_column_collapse_demo(tmp_path):
    res = subprocess.run(
        [sys.executable, str(ROOT / "demos" / "dry_column_collapse.py"), "--dx", "0.02",
         "--a", "1", "--length", "0.5", "--t-end", "0.3", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *os.environ.get(
            "PYTHONPATH", "").split(os.pathsep)])},
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert (tmp_path / "fields.pvd").is_file() and (tmp_path / "front.png").is_file()
    assert "thesis fit 5.2" in res.stdout
