"""Run a test script serially or under ``mpiexec -n N`` and read the JSON its rank 0 prints."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def run_on_ranks(tmp_path: Path, source: str, name: str, ranks: int, timeout: float = 300.0,
                 args=()):
    """Write ``source`` to ``tmp_path/name``, run it on ``ranks`` ranks (with the command-line
    ``args``), return its last JSON."""
    script = tmp_path / name
    script.write_text(source)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)}
    cmd = [sys.executable, str(script), *args]
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks)] + cmd
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])
