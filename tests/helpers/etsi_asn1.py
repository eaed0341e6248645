"""Where tests find ETSI's CPM ASN.1 (never shipped with the project): $CP_ETSI_ASN1, else a
``shared/etsi-asn1`` directory beside the checkout (or one level further up)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CANDIDATES = [ROOT.parent / "shared" / "etsi-asn1", ROOT.parent.parent / "shared" / "etsi-asn1"]


def asn1_dir() -> Path:
    env = os.environ.get("CP_ETSI_ASN1")
    for d in ([Path(env)] if env else []) + CANDIDATES:
        if d.is_dir() and any(d.glob("*.asn")):
            return d
    pytest.skip(
        "ETSI CPM ASN.1 not found: set CP_ETSI_ASN1 or put TS 103 324 V2.1.1 + CDD .asn files in "
        f"{CANDIDATES[0]} (the project does not ship ETSI's files)"
    )
