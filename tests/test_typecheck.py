"""The packages type-check: mypy over src/*, as scripts/typecheck.sh (and `make lint`) run it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mypy_passes() -> None:
    # The interpreter running the tests, so that mypy sees the same site-packages.
    env = {**os.environ, 'PYTHON': sys.executable}
    result = subprocess.run(['bash', str(ROOT / 'scripts' / 'typecheck.sh')],
                            capture_output=True, text=True, timeout=240, cwd=ROOT, env=env)
    assert result.returncode == 0, result.stdout + result.stderr
