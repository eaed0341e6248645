"""Where tests find ETSI's CPM ASN.1 (never shipped with the project).

The rule: with ``CP_ETSI_ASN1`` set, that directory alone is looked at (an empty value, or a
directory without ``.asn`` files, means none: the ETSI tests skip, e.g. to see the suite as a
fresh clone sees it); unset, a ``shared/etsi-asn1`` directory beside the checkout (or one level
further up) is used when it holds ``.asn`` files.

A skip's reason starts with ``ETSI:`` and says how to run the tests: the test summary groups
skips by that reason (``tests/conftest.py``, ``pytest_terminal_summary``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ENV = "CP_ETSI_ASN1"
CANDIDATES = [ROOT.parent / "shared" / "etsi-asn1", ROOT.parent.parent / "shared" / "etsi-asn1"]
FIX = f"set {ENV}=/path/to/etsi-asn1 (TS 103 324 V2.1.1 + CDD .asn files) to run them"


def asn1_dir() -> Path:
    """The ASN.1 directory; skips the calling test when there is none (see the rule above)."""
    env = os.environ.get(ENV)
    dirs = CANDIDATES if env is None else [Path(env)] if env else []
    for d in dirs:
        if d.is_dir() and any(d.glob("*.asn")):
            return d
    where = f"{ENV}={env!r}" if env is not None else f"{ENV} unset, none in {CANDIDATES[0]}"
    pytest.skip(f"ETSI: no ETSI ASN.1 found ({where}; the project does not ship ETSI's files); {FIX}")
