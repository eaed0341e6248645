"""The linter and the type checker pass on the whole tree (configured in pyproject.toml).

.ci/run runs them first as well; here they are part of ``./cp-hybrid test``, so a change that
breaks either is caught by the one test command.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.mark.parametrize(
    "argv",
    [["ruff", "check", "."], ["ruff", "format", "--check", "."], ["mypy"]],
    ids=["ruff-check", "ruff-format", "mypy"],
)
def test_static_check_passes(argv: list[str]) -> None:
    out = subprocess.run([str(BIN / argv[0]), *argv[1:]], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, f"{' '.join(argv)} found:\n{out.stdout[-6000:]}{out.stderr[-2000:]}"
