"""cp-fusion's settings that name files: the evidence table and the static map file.

Kept out of the server module: both are checked before the server starts (one-line errors) and
again by ``cp-log reproduce``, which must refuse a file that no longer matches the recorded hash.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cp_schemas.geometry.grid import GridSpec

from .core.evidence import EvidenceTable

__all__ = ["load_evidence_table", "file_static_map"]


def file_static_map(static_map: str, sha256: str | None, spec: GridSpec) -> np.ndarray | None:
    """The occluder grid of ``region.static_map FILE`` (None for none / truth); the file must be the
    one the configuration names by hash (a changed file would make a run irreproducible)."""
    if static_map in ("none", "truth"):
        return None
    from .static_maps import file_sha256, static_map_from_file

    try:
        digest = file_sha256(static_map)
    except OSError as err:
        raise ValueError(f"region.static_map {static_map}: {err.strerror}") from None
    if sha256 is not None and digest != sha256:
        raise ValueError(f"region.static_map {static_map}: the file changed since the run (hash mismatch)")
    return static_map_from_file(spec, static_map)


def load_evidence_table(path: Path) -> EvidenceTable:
    """An evidence table file (``cp-eval --calibrate``); a bad file is a one-line ValueError."""
    try:
        return EvidenceTable.model_validate_json(Path(path).read_text())
    except OSError as err:
        raise ValueError(f"--evidence-table {path}: {err.strerror}") from None
    except ValueError as err:
        raise ValueError(f"--evidence-table {path}: not an evidence table ({str(err).splitlines()[0]})") from None
