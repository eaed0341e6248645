"""One error model: libraries raise cp_schemas.errors, each command's main prints one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cp_schemas import codec, errors, keys
from sim_bridge.mcap_io import synth
from sim_bridge.mcap_io.live import LiveViewUnavailable
from sim_bridge.mcap_io.writer import LogWriter, RecordingError

BIN = Path(sys.executable).parent


def test_every_project_error_shares_the_root() -> None:
    for cls, category in [
        (codec.Rejected, errors.RejectedInput),
        (keys.KeyError_, errors.RejectedInput),
        (RecordingError, errors.StorageError),
        (LiveViewUnavailable, errors.Unavailable),
    ]:
        assert issubclass(cls, category) and issubclass(cls, errors.CpError), cls
    codes = {
        c.exit_code for c in (errors.ConfigurationError, errors.RejectedInput, errors.StorageError, errors.Unavailable)
    }
    assert len(codes) == 4 and 0 not in codes


@pytest.mark.parametrize(
    ("argv", "code", "text"),
    [
        (["cp-agent", "--station-id", "1", "--source", "bogus"], 2, "cp-agent: unknown source 'bogus'"),
        (
            ["cp-agent", "--station-id", "1", "--source", "replay-file", "/nonexistent.ndjson"],
            2,
            "cp-agent: trace file not found: /nonexistent.ndjson",
        ),
        (
            ["cp-fusion", "--center", "nowhere"],
            2,
            "cp-fusion: region.center (--region.center): Value error, must be X,Y",
        ),
        (["cp-replay", "/nonexistent.mcap"], 3, "cp-replay: cannot read /nonexistent.mcap"),
    ],
)
def test_library_errors_become_one_line_and_an_exit_code(argv: list[str], code: int, text: str) -> None:
    out = subprocess.run([str(BIN / argv[0]), *argv[1:]], capture_output=True, text=True, timeout=60)
    assert out.returncode == code, out.stderr
    assert text in out.stderr
    assert "Traceback" not in out.stderr


def test_a_closed_pipe_ends_quietly(tmp_path: Path) -> None:
    """``cp-log info run.mcap | head -0``: the reader went away; no traceback, exit 141 as for SIGPIPE."""
    log = tmp_path / "run.mcap"
    with LogWriter(log) as w:
        t0 = 1_700_000_000_000_000_000
        for i in range(50):
            w.record(keys.cpm("s", 1 + i % 5), codec.encode(synth.cpm(1 + i % 5, i, t0 + i * 10**8)), t0 + i * 10**8)
    p = subprocess.Popen(
        [str(BIN / "cp-log"), "info", str(log), str(log), str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    assert p.stdout is not None and p.stderr is not None
    p.stdout.close()  # nobody reads: the first write gets EPIPE
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
