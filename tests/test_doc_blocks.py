"""The docs are tested: every fenced block in README.md, docs/*.md and deploy/README.md is
classified by a marker (tests/helpers/doc_blocks.py) and every ``run`` block is run as a
user would type it (router ports, scenario name and output folders substituted); every
example under examples/ answers --help (and is run for real by the doc block that shows it)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest

from tests.helpers import doc_blocks as db
from tests.helpers import etsi_asn1

BLOCKS = db.all_blocks()
RUN = [b for b in BLOCKS if b.kind in ("run", "slow") and not b.problem]
EXAMPLES = sorted(p.relative_to(db.ROOT) for p in (db.ROOT / "examples").glob("*.py"))
JOBS = int(os.environ.get("CP_DOC_TEST_JOBS", "3"))


def test_every_fenced_block_is_classified():
    bad = [f"{b.where}: {b.problem}" for b in BLOCKS if b.problem]
    assert not bad, "fenced blocks without a valid <!-- doc-test: ... --> marker:\n" + "\n".join(bad)
    assert {b.file for b in BLOCKS} >= {"README.md", "docs/real-vehicle.md", "deploy/README.md"}


def test_no_command_is_shown_as_indented_code():
    bad = [hit for rel in db.DOCS for hit in db.indented_commands(rel)]
    why = "4-space-indented commands (never run): put each in a fenced block with a marker:\n"
    assert not bad, why + "\n".join(bad)


def test_an_indented_command_is_found_with_its_line(tmp_path, monkeypatch):
    (tmp_path / "x.md").write_text(
        "Run it:\n\n    cp-listen --connect tcp/127.0.0.1:7447\n    cp-eval --quick\n\n"
        "- a list item\n    cp-demo in the item's text\n\n"
        "```sh\n\n    cp-eval indented inside a fence\n```\n\n"
        "    a quoted line of output\n\n    CP_ETSI_ASN1=/x ./cp-hybrid run cp-bench etsi\n"
    )
    monkeypatch.setattr(db, "ROOT", tmp_path)
    assert db.indented_commands("x.md") == [
        "x.md:3: cp-listen --connect tcp/127.0.0.1:7447",
        "x.md:16: CP_ETSI_ASN1=/x ./cp-hybrid run cp-bench etsi",
    ]


def test_a_block_showing_a_documented_failure_passes_on_that_exit_only(tmp_path: Path):
    fails = "python -c 'raise SystemExit(1)'\n"
    b = db.Block("x.md", 1, "sh", fails, "run", {"exit": "1"})
    r = db.run(b, tmp_path, fails)
    assert r.ok, r.why
    (tmp_path / "2").mkdir()
    r = db.run(b, tmp_path / "2", "python -c 'pass'\n")
    assert not r.ok and r.why == "exit 0, not the documented 1"
    (tmp_path / "3").mkdir()
    b.opts["exit"] = "2"
    r = db.run(b, tmp_path / "3", fails)
    assert not r.ok and r.why == "a process died: doc-test: python exited with 1"
    b.opts["exit"] = "one"
    assert db._check(b) == "exit='one' is not a whole number"


def test_an_unmarked_or_lazily_skipped_block_is_refused(tmp_path, monkeypatch):
    doc = tmp_path / "x.md"
    doc.write_text(
        '```sh\ncp-listen\n```\n\n<!-- doc-test: skip reason="slow" -->\n```sh\ncp-eval\n```\n\n'
        '<!-- doc-test: slow reason="tests/test_nothing_here.py" -->\n```sh\ncp-eval\n```\n\n'
        '<!-- doc-test: run sub="--duration 60" -->\n```sh\ncp-eval\n```\n\n'
        '<!-- doc-test: run timeout=5 until="x" -->\n   ```sh\n   cp-listen\n   ```\n'
    )
    monkeypatch.setattr(db, "ROOT", tmp_path)
    blocks = db.parse("x.md")
    assert [b.line for b in blocks] == [1, 6, 11, 16, 21]
    assert [bool(b.problem) for b in blocks] == [True, True, True, True, False]
    assert "no <!-- doc-test" in blocks[0].problem and "real reason" in blocks[1].problem
    assert blocks[4].text == "cp-listen\n" and blocks[4].opts == {"timeout": "5", "until": "x"}


def test_scenario_and_router_substitution():
    b = db.Block(
        "x.md",
        1,
        "sh",
        "cp-router --listen tcp/0.0.0.0:7447 &\ncp-sim --pace realtime &\n"
        "cp-listen 'cp/roundabout/**' --connect tcp/ROUTER:7447\ncp-eval --scenario roundabout --quick\n",
    )
    s = db.prepare(b, Path("/t"), "dt9", {"router_port": "5555"})
    assert "cp-router --scenario dt9 --listen tcp/127.0.0.1:5555 &" in s
    assert f"cp-sim --scenario dt9 --sumocfg {db.ROOT}/scenarios/roundabout/roundabout.sumocfg --pace" in s
    assert "cp-listen --scenario dt9 'cp/dt9/**' --connect tcp/127.0.0.1:5555" in s  # the pattern wins
    assert "cp-eval --scenario roundabout --quick" in s  # the map, not a key space


def _values(tmp: Path) -> dict[str, str]:
    v = {"router_port": str(db.free_port()), "port1": str(db.free_port()), "port2": str(db.free_port())}
    v["tmp"] = str(tmp)
    return v


def _run_block(block: db.Block, tmp: Path, scenario: str) -> tuple[str, db.Result]:
    tmp.mkdir(parents=True)
    values = _values(tmp)
    if "{asn1}" in "".join(new for _, new in block.subs):
        values["asn1"] = str(etsi_asn1.asn1_dir())  # skips with the reason when ETSI's files are absent
    for d in BLOCKS:  # the data blocks of the same file, as files in the run folder
        if d.file == block.file and d.kind == "data" and "file" in d.opts:
            (tmp / d.opts["file"]).write_text(d.text)
    db.link_repo(tmp)
    script = db.prepare(block, tmp, scenario, values)
    return script, db.run(block, tmp, script)


@pytest.fixture(scope="module")
def started(request, tmp_path_factory) -> Iterator[dict[str, Future]]:
    """The selected run blocks, JOBS at a time (most wait on real-time runs, not on a core),
    the longest first; each test below waits for its own."""
    base = tmp_path_factory.mktemp("doc-blocks")
    chosen = [i.callspec.params["block"] for i in request.session.items if i.originalname == "test_doc_block_runs"]
    todo = sorted((b for b in chosen if b.kind == "run"), key=lambda b: -int(b.opts.get("timeout", "120")))
    with ThreadPoolExecutor(JOBS) as pool:
        futures = {b.where: pool.submit(_run_block, b, base / f"block{i}", f"dt{i}") for i, b in enumerate(todo)}
        yield futures
        for f in futures.values():
            f.cancel()


@pytest.mark.timeout(1800)  # waits for the blocks queued before it
@pytest.mark.parametrize("block", RUN, ids=[b.where for b in RUN])
def test_doc_block_runs(block: db.Block, started: dict[str, Future]):
    if block.kind == "slow":
        pytest.skip(block.opts["reason"])
    script, r = started[block.where].result()
    assert r.ok, db.describe_failure(block, script, r)


@pytest.mark.parametrize("example", EXAMPLES, ids=[str(e) for e in EXAMPLES])
def test_example_answers_help(example: Path):
    out = subprocess.run([sys.executable, str(example), "--help"], capture_output=True, text=True, cwd=db.ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage:") and "--connect" in out.stdout
    shown = [b for b in RUN if str(example) in b.text]
    assert shown, f"{example}: no run block in the docs runs it"


def test_a_daemon_block_passes_on_its_text_and_leaves_no_process(tmp_path: Path):
    b = db.Block("x.md", 1, "sh", "", "run", {"timeout": "60", "until": "ready"})
    script = (
        'python -c \'import os, time; open("pid", "w").write(str(os.getpid())); print("ready", flush=True); '
        "time.sleep(600)'\n"
    )
    r = db.run(b, tmp_path, script)
    assert r.ok, r.why
    pid = int((tmp_path / "pid").read_text())
    assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text()


def test_a_background_process_that_dies_fails_the_block(tmp_path: Path):
    b = db.Block("x.md", 1, "sh", "", "run", {"timeout": "120", "until": "never printed"})
    r = db.run(b, tmp_path, "python -c 'raise SystemExit(3)' &\nsleep 100\n")
    assert not r.ok and r.why == "a process died: doc-test: python exited with 3"
    (tmp_path / "2").mkdir()
    r = db.run(b, tmp_path / "2", "cp-listen --no-such-flag &\nsleep 100\n")
    assert not r.ok and r.why.startswith("a process died: doc-test: cp-listen exited with 2"), r.why
