"""Small modules with one job: no function over 80 lines, no module over 500, outside tests.

The exceptions are listed here with the reason they stand; an entry that no longer needs to be
here fails the test too, so the list only ever shrinks.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cp_schemas", "cp_agent", "cp_fusion_server", "sim_bridge", "cp_bench", "deploy", "scenarios")
MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 500

# "path" or "path:function" -> why it is still longer than the limit
EXCEPTIONS: dict[str, str] = {}


def _oversized() -> dict[str, int]:
    found: dict[str, int] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if "/build/" in rel:
                continue
            src = path.read_text()
            n = len(src.splitlines())
            if n > MAX_MODULE_LINES:
                found[rel] = n
            for node in ast.walk(ast.parse(src)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    length = (node.end_lineno or node.lineno) - node.lineno + 1
                    if length > MAX_FUNCTION_LINES:
                        found[f"{rel}:{node.name}"] = length
    return found


def test_no_long_functions_or_modules_beyond_the_listed_exceptions() -> None:
    found = _oversized()
    new = {k: v for k, v in found.items() if k not in EXCEPTIONS}
    assert new == {}, f"over {MAX_FUNCTION_LINES} lines per function / {MAX_MODULE_LINES} per module: {new}"


def test_every_exception_is_still_needed() -> None:
    found = _oversized()
    stale = sorted(k for k in EXCEPTIONS if k not in found)
    assert stale == [], f"now within the limits, remove from EXCEPTIONS: {stale}"


def test_the_exception_list_is_short() -> None:
    assert len(EXCEPTIONS) <= 4
