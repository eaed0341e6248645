"""One exception hierarchy for the whole project.

Libraries raise these; only each command's ``main`` turns them into a one-line message and an
exit code (``cp_schemas.cli.entry_point``). A caller that wants to handle "anything cp-hybrid
refused" catches :class:`CpError`; one that wants a category catches the subclass.

Exit codes, the same for every command, so scripts can tell a bad flag from a bad file:

| code | meaning |
|---|---|
| 0 | done |
| 1 | the command ran and found a failure (invalid messages, a degenerate result) |
| 2 | a flag or configuration that cannot work |
| 3 | a file cannot be read or written, or is damaged |
| 4 | a part the command needs is missing or not running |
| 130 | interrupted before the command could stop cleanly (a signal while it waited for its router, or a second signal while it stopped) |
| 141 | its output pipe was closed (``cp-log info run.mcap | head``) |
"""

from __future__ import annotations


class CpError(Exception):
    """Root of every error cp-hybrid raises on purpose."""

    exit_code: int = 1


class ConfigurationError(CpError):
    """A flag, configuration file or setting that cannot work (exit 2)."""

    exit_code = 2


class RejectedInput(CpError):
    """Input that is not a valid message, key or record (exit 1)."""

    exit_code = 1


class Unavailable(CpError):
    """A part the command needs is missing or not running (exit 4)."""

    exit_code = 4


class StorageError(CpError):
    """A file cannot be read or written, or is damaged (exit 3)."""

    exit_code = 3


class NothingToScore(CpError):
    """A run or log the evaluation cannot score: no truth, no CPMs, no connected vehicle in
    the evaluated region, published grids that miss it (exit 1)."""

    exit_code = 1


class Interrupted(CpError):
    """Stopped by SIGINT or SIGTERM before the command could do its work (exit 130), e.g.
    while still waiting for its router.

    ``abandoned_thread``: a worker thread is still inside native code (``zenoh.open`` cannot be
    cancelled). The interpreter's normal finalization would end that thread with a forced unwind
    through Zenoh's Rust frames, which aborts the process ("FATAL: exception not rethrown", exit
    134); :func:`cp_schemas.cli.entry_point` then ends the process with ``os._exit`` instead."""

    exit_code = 130
    abandoned_thread = False
