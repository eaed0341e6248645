"""The test summary names each group of skipped tests with its reason and how to run them: a
fresh clone has no ETSI ASN.1, and "39 skipped" alone said neither which nor why."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from conftest import ROOT
from helpers.etsi_asn1 import ENV, FIX


def test_skipped_etsi_tests_are_summed_up_in_one_line_with_the_fix(tmp_path):
    empty = tmp_path / "no-etsi-asn1"  # CP_ETSI_ASN1 set: only there is looked, and it is empty
    empty.mkdir()
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "tests/test_etsi_columns.py", "-q", "-p", "no:cacheprovider"]
        + [f"--basetemp={tmp_path / 'run'}"],
        cwd=ROOT,
        env=dict(os.environ, **{ENV: str(empty)}),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    skipped = re.search(r"(\d+) skipped", run.stdout.splitlines()[-1])
    assert skipped and int(skipped.group(1)) > 0, run.stdout
    n = int(skipped.group(1))
    want = f"{n} ETSI tests skipped: no ETSI ASN.1 found ({ENV}={str(empty)!r}; the project does not ship ETSI's files); {FIX}"
    assert want in run.stdout.splitlines(), run.stdout
