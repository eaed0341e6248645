"""The docs' fenced blocks as tests: find them, read their classification, run them.

Every fenced block in the Markdown files carries a marker on the line before it::

    <!-- doc-test: run timeout=60 until="step" sub="--duration 60=>--duration 8" -->
    <!-- doc-test: output -->                  sample output, not a command
    <!-- doc-test: data file="record.json" --> data; with file=, written into the run folder
                                               of every run block of the same file
    <!-- doc-test: skip reason="needs a container registry" -->
    <!-- doc-test: slow reason="tests/test_x.py runs it" -->

Options of ``run``: ``timeout`` (s, 120), ``until`` (daemon block), ``expect`` (a regex the output
must hold), ``sub="OLD=>NEW"`` (repeatable; ``{port1}``, ``{port2}``, ``{tmp}``, ``{asn1}`` are
filled in), ``setup`` (commands run first, e.g. making a recording the block reads), ``exit``
(the status a block that shows a documented failure ends with; that exit is then not a death).

A command is shown in a fenced block, never as 4-space-indented Markdown code (which nothing would
run): ``indented_commands`` finds those.

A ``run`` block ends (success: exit 0, and ``expect`` text in its output when given) or is a
daemon block (``until``: the text appears before ``timeout`` and no process died first; then
the whole process group is stopped). ``python`` blocks are run by the test venv's python.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
DOCS = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md")), "deploy/README.md"]
KINDS = {"run", "output", "data", "skip", "slow"}
FENCE = re.compile(r"^(\s*)(```|~~~)\s*([\w+-]*)\s*$")
MARKER = re.compile(r"^\s*<!--\s*doc-test:\s*(\w+)(.*?)-->\s*$")
OPTION = re.compile(r'(\w+)=(?:"((?:[^"\\]|\\.)*)"|(\S+))')
NOT_A_REASON = re.compile(r"^\W*(slow|too slow|takes (too )?long|long|flaky|todo|later)?\W*$", re.I)
# commands that take --scenario for the map they run, not (only) for the bus key space
MAP_SCENARIO = {"cp-eval", "cp-demo", "cp-bench", "cp-log"}
SEGMENT = re.compile(r"(\|\||&&|[;&|(]|(?<!\\)\n|\bdo\b|\bthen\b)")


@dataclass
class Block:
    file: str
    line: int  # of the opening fence, 1-based
    lang: str
    text: str
    kind: str = ""
    opts: dict[str, str] = field(default_factory=dict)
    subs: list[tuple[str, str]] = field(default_factory=list)
    problem: str = ""  # why the classification is not valid

    @property
    def where(self) -> str:
        return f"{self.file}:{self.line}"


def _options(text: str) -> tuple[dict[str, str], list[tuple[str, str]]]:
    opts: dict[str, str] = {}
    subs: list[tuple[str, str]] = []
    for key, quoted, bare in OPTION.findall(text):
        value = quoted.replace('\\"', '"') if quoted or not bare else bare
        if key == "sub":
            old, sep, new = value.partition("=>")
            subs.append((old, new) if sep else (value, "\0"))
        else:
            opts[key] = value
    return opts, subs


def _check(b: Block) -> str:
    if not b.kind:
        return "no <!-- doc-test: KIND ... --> marker on the line before the block"
    if b.kind not in KINDS:
        return f"unknown kind {b.kind!r} (use one of {sorted(KINDS)})"
    if any(new == "\0" for _, new in b.subs):
        return 'a sub= needs "OLD=>NEW"'
    if b.kind in ("skip", "slow"):
        reason = b.opts.get("reason", "")
        if NOT_A_REASON.match(reason):
            return f"{b.kind} needs a real reason= (not {reason!r}): run a slow block with smaller sub= parameters"
        if b.kind == "slow":
            named = re.findall(r"tests/test_\w+\.py", reason)
            if not named or not all((ROOT / t).is_file() for t in named):
                return "slow: the reason must name the existing test that runs it (tests/test_x.py)"
    for key in ("timeout", "exit"):
        if b.kind == "run" and key in b.opts and not b.opts[key].isdigit():
            return f"{key}={b.opts[key]!r} is not a whole number"
    return ""


def parse(rel: str) -> list[Block]:
    """The fenced blocks of one Markdown file, with their markers."""
    lines = (ROOT / rel).read_text().splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, lang = m.groups()
        j = i + 1
        while j < len(lines) and lines[j].strip() != fence:
            j += 1
        body = [ln[len(indent) :] if ln.startswith(indent) else ln.lstrip() for ln in lines[i + 1 : j]]
        b = Block(rel, i + 1, lang, "\n".join(body) + "\n")
        k = i - 1
        while k >= 0 and not lines[k].strip():
            k -= 1
        mm = MARKER.match(lines[k]) if k >= 0 else None
        if mm:
            b.kind = mm.group(1)
            b.opts, b.subs = _options(mm.group(2))
        b.problem = _check(b)
        blocks.append(b)
        i = j + 1
    return blocks


# what an indented code block's first line starts with when it is a command a reader would type
COMMAND = re.compile(
    r"^(\$ |cp-|\./cp-hybrid|python3? |deploy/|docker |sudo |git |export |source |[A-Z][A-Z0-9_]*=\S*\s)"
)


def indented_commands(rel: str) -> list[str]:
    """``file:line: text`` of each 4-space-indented code block (outside fences, after a blank
    line) whose first line starts with a command: such a block is shown but never run."""
    lines = (ROOT / rel).read_text().splitlines()
    found: list[str] = []
    fence = ""
    for n, ln in enumerate(lines):
        m = FENCE.match(ln)
        if m and (not fence or ln.strip() == fence):
            fence = "" if fence else m.group(2)
            continue
        starts = n == 0 or not lines[n - 1].strip()
        if not fence and starts and ln.startswith("    ") and COMMAND.match(ln.strip()):
            found.append(f"{rel}:{n + 1}: {ln.strip()}")
    return found


def all_blocks() -> list[Block]:
    return [b for rel in DOCS for b in parse(rel)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@cache
def takes_scenario(cmd: str) -> bool:
    """Whether a console script (an example file, a module) has a --scenario flag (from its --help)."""
    if cmd.endswith(".py"):
        argv = [sys.executable, str(ROOT / cmd)]
    elif cmd.startswith("-m"):  # python -m cp_agent.real.make_bag
        argv = [sys.executable, *cmd.split()]
    else:
        argv = [str(BIN / cmd)]
    out = subprocess.run([*argv, "--help"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    return "--scenario" in out.stdout


def _command_of(segment: str) -> tuple[str, int] | None:
    """The cp-* command (or python examples/X.py, python -m cp_...) a shell segment starts, and where it ends."""
    m = re.match(r"\s*(?:\w+=\S+\s+)*(cp-[a-z0-9-]+)\b", segment)
    if m:
        return m.group(1), m.end(1)
    m = re.match(r"\s*python3?\s+(examples/\w+\.py|-m\s+cp_[\w.]+)", segment)
    return (m.group(1), m.end(1)) if m else None


def with_scenario(script: str, name: str) -> str:
    """Every bus command of the script on scenario ``name`` (cp-sim keeps the roundabout's map)."""
    script = script.replace("cp/roundabout/", f"cp/{name}/")
    parts = SEGMENT.split(script)
    for n in range(0, len(parts), 2):
        seg = parts[n]
        found = _command_of(seg)
        if not found or found[0] in MAP_SCENARIO or not takes_scenario(found[0]):
            continue
        cmd, end = found
        head, tail = seg[:end], seg[end:]
        extra = ""
        if cmd == "cp-sim" and "--sumocfg" not in tail:
            sc = re.search(r"--scenario[ =](\S+)", tail)
            shipped = sc.group(1) if sc else "roundabout"
            extra = f" --sumocfg {ROOT / 'scenarios' / shipped / (shipped + '.sumocfg')}"
        if re.search(r"--scenario[ =]\S+", tail):
            tail = re.sub(r"--scenario[ =]\S+", f"--scenario {name}", tail, count=1)
            parts[n] = head + extra + tail
        else:
            parts[n] = f"{head} --scenario {name}{extra}{tail}"
    return "".join(parts)


def prepare(b: Block, tmp: Path, scenario: str, values: dict[str, str]) -> str:
    """The script a run block executes: its own subs, the router port, the scenario, tmp paths."""
    text = b.text
    for old, new in b.subs:
        if old not in text:
            raise AssertionError(f"{b.where}: sub={old!r} matches nothing in the block (stale marker)")
        text = text.replace(old, new.format(**values))
    if b.lang == "python":  # a Python block is a file the venv's python runs
        (tmp / "block.py").write_text(_hosts(text, values["router_port"]))
        text = "python block.py\n"
    if "setup" in b.opts:  # what the block needs first (a router, a recording), declared in the marker
        text = b.opts["setup"] + "\n" + text
    text = _hosts(text, values["router_port"]).replace(" /tmp/", f" {tmp}/out-")
    return with_scenario(text, scenario)


def _hosts(text: str, port: str) -> str:
    for host in ("ROUTER:7447", "127.0.0.1:7447", "0.0.0.0:7447"):
        text = text.replace(host, f"127.0.0.1:{port}")
    return text


SHIM = """#!/bin/bash
"{real}" "$@"
rc=$?
if [ $rc -ne 0 ] && [ ! -e "{stopping}" ]; then echo "doc-test: {name} exited with $rc" >> "{exits}"; fi
exit $rc
"""


def make_shims(tmp: Path) -> Path:
    """cp-* and python from the test venv, each noting a non-zero exit (not our own stop)."""
    shims = tmp / ".doc-test-bin"
    shims.mkdir(exist_ok=True)
    for real in [*sorted(BIN.glob("cp-*")), Path(sys.executable)]:
        names = [real.name] if real.name.startswith("cp-") else ["python", "python3"]
        for name in names:
            p = shims / name
            p.write_text(SHIM.format(real=real, name=name, stopping=tmp / ".stopping", exits=tmp / ".exits"))
            p.chmod(0o755)
    return shims


def link_repo(tmp: Path) -> None:
    """The repo's paths resolvable from the run folder (outputs stay in it)."""
    for p in ROOT.iterdir():
        if p.name in {".git", "runs"} or (tmp / p.name).exists():
            continue
        (tmp / p.name).symlink_to(p)


@dataclass
class Result:
    ok: bool
    why: str
    output: str


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _stop(proc: subprocess.Popen, tmp: Path) -> None:
    (tmp / ".stopping").touch()
    for sig, grace in ((signal.SIGINT, 10.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            continue
        if sig == signal.SIGINT:  # the shell is gone: its children may not be
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            return


def run(b: Block, tmp: Path, script: str) -> Result:
    """Run one prepared block in its own process group; see the module docstring."""
    shims = make_shims(tmp)
    env = dict(os.environ, PATH=f"{shims}:{BIN}:{os.environ.get('PATH', '')}", PYTHONUNBUFFERED="1")
    env["CP_HYBRID_VENV"] = str(Path(sys.prefix))
    (tmp / "block.sh").write_text("set -eo pipefail\n" + script)
    argv = ["bash", "block.sh"]
    timeout = float(b.opts.get("timeout", "120"))
    until = b.opts.get("until")
    log = tmp / "output.log"
    want = int(b.opts.get("exit", "0"))  # a documented failure's exit status
    with open(log, "wb") as fh:
        proc = subprocess.Popen(argv, cwd=tmp, env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + timeout
    why = ""
    try:
        while True:
            out = log.read_text(errors="replace")
            died = (tmp / ".exits").read_text() if (tmp / ".exits").exists() else ""
            if want:  # the documented exit is not a death
                died = "".join(ln + "\n" for ln in died.splitlines() if not ln.endswith(f" exited with {want}"))
            if "Traceback (most recent call last)" in out or died:
                why = "a process died: " + (died.strip() or "Traceback")
                break
            rc = proc.poll()
            if until and until in out:
                break
            if rc is not None and (rc != want or not until):  # a daemon block's shell may end at once (all jobs in &)
                why = f"exit {rc}" + (f", not the documented {want}" if want else "") if rc != want else ""
                break
            if rc is not None and not _group_alive(proc.pid):
                why = f"every process ended before {until!r} appeared"
                break
            if time.monotonic() > deadline:
                why = f"timeout after {timeout:.0f} s" + (f" without {until!r} in the output" if until else "")
                break
            time.sleep(0.2)
    finally:
        _stop(proc, tmp)
    out = log.read_text(errors="replace")
    expect = b.opts.get("expect")
    if not why and expect and not re.search(expect, out):
        why = f"{expect!r} (expect=) not in the output"
    return Result(not why, why, out)


def describe_failure(b: Block, script: str, r: Result) -> str:
    tail = "\n".join(r.output.splitlines()[-60:])
    return f"{b.where} ({b.kind} block) failed: {r.why}\n--- script ---\n{script}\n--- output tail ---\n{tail}"
