"""``cp-log reproduce`` as a user runs it, for tests of live runs."""

from __future__ import annotations

import subprocess

from conftest import ROOT, console


def reproduced_bit_for_bit(log, more_than: int) -> int:
    """``cp-log reproduce LOG`` as a process: every grid identical, no input missing; the count."""
    out = subprocess.run([console("cp-log"), "reproduce", str(log)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    n = int(out.stdout.split(": ")[1].split()[0])
    assert n > more_than and f"{n} identical" in out.stdout and "0 inputs missing" in out.stdout
    return n
