"""Import rules between the project's packages, read from the source (no code is run).

The layers (docs/architecture.md):
- ``cp_schemas`` is the wire contract and imports no other project package;
- ``cp_agent``, ``cp_fusion_server`` and ``sim_bridge`` build on ``cp_schemas``;
- ``cp_fusion_server.core`` is the pure algorithm: of the project it sees only the grid
  geometry of the contract, and it imports no transport, simulator or file format;
- ``sim_bridge`` (the simulator side) uses the fusion server only in the entry points that
  exist to run or score it (evaluation, reproduction, the demo), named in ``SIM_MAY_IMPORT_FUSION``;
- the simulator (``sim_bridge.world``) and the recording tools (record, replay, MCAP) never
  import the evaluation (``SIM_NOT_EVALUATION``): it builds on them, not they on it;
- ``cp_bench`` (the benchmarks) may import every runtime package; no runtime package imports it;
- a module prefix covers the module and its submodules only (``sim_bridge.demo`` is not
  ``sim_bridge.demo_report``);
- no import circles between project modules, at module level or inside functions;
- no module imported by a string (``importlib.import_module``): every arrow is an import statement;
- no ``_private`` name imported from another module.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cp_schemas", "cp_agent", "cp_fusion_server", "sim_bridge", "deploy", "cp_bench")

ALLOWED = {
    "cp_schemas": set(),
    "cp_agent": {"cp_schemas"},
    "cp_fusion_server": {"cp_schemas"},
    "sim_bridge": {"cp_schemas", "cp_fusion_server"},
    "deploy": {"cp_schemas"},
    "cp_bench": {"cp_schemas", "cp_agent", "cp_fusion_server", "sim_bridge"},
}
MUST_USE_CONTRACT = ("cp_agent", "cp_fusion_server", "sim_bridge")

# The sim_bridge modules that exist to run or score the fusion server.
SIM_MAY_IMPORT_FUSION = (
    "sim_bridge.evaluate",  # cp-eval: scores fusion configurations
    "sim_bridge.demo",  # cp-demo: runs the whole chain and draws its grid
    "sim_bridge.log_cli",  # cp-log reproduce: recomputes recorded grids
)

# The simulator and the recording tools: the evaluation builds on them, never the other way.
EVALUATION = "sim_bridge.evaluate"
SIM_NOT_EVALUATION = (
    "sim_bridge.world",
    "sim_bridge.mcap_io",
    "sim_bridge.record_cli",
    "sim_bridge.replay_cli",
    "sim_bridge.sim_cli",
    "sim_bridge.sim_args",
)

CORE = "cp_fusion_server.core"
CORE_MAY_IMPORT = ("cp_schemas.geometry",)
CORE_FORBIDDEN_THIRD_PARTY = {"zenoh", "mcap", "libsumo", "traci", "sumolib", "socket", "subprocess", "json5"}


def _within(mod: str, prefixes: str | tuple[str, ...]) -> bool:
    """``mod`` is one of ``prefixes`` or a submodule of one (on a dot boundary)."""
    return any(mod == p or mod.startswith(p + ".") for p in ((prefixes,) if isinstance(prefixes, str) else prefixes))


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            out[_module_name(path)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The longest project module that ``name`` denotes, or None for third-party code."""
    parts = name.split(".")
    while parts:
        cand = ".".join(parts)
        if cand in MODULES:
            return cand
        parts.pop()
    return None


def _imports(mod: str, path: Path) -> list[tuple[str, int]]:
    """(imported name, line) for every import in the file, relative ones made absolute; for
    ``from X import y`` both ``X.y`` (when it is a module) and ``X`` are candidates."""
    is_pkg = path.name == "__init__.py"
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    out: list[tuple[str, int]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[: len(base) - (node.level - 1)]
                target = ".".join(anchor + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((sub if _resolve(sub) == sub else target, node.lineno))
    return out


def _graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = defaultdict(set)
    for mod, path in MODULES.items():
        for name, _ in _imports(mod, path):
            dst = _resolve(name)
            if dst is not None and dst != mod:
                g[mod].add(dst)
    return g


def _violations(rule) -> list[str]:
    bad = []
    for mod, path in sorted(MODULES.items()):
        for name, line in _imports(mod, path):
            why = rule(mod, name)
            if why:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {why}")
    return bad


def _layer_rule(mod: str, name: str) -> str | None:
    src, dst = mod.split(".")[0], name.split(".")[0]
    if dst in PACKAGES and dst != src and dst not in ALLOWED[src]:
        return f"{src} must not import {dst} ({name})"
    if src == "sim_bridge" and dst == "cp_fusion_server" and not _within(mod, SIM_MAY_IMPORT_FUSION):
        return f"{mod} is not an evaluation/replay/demo entry point but imports {name}"
    if _within(mod, SIM_NOT_EVALUATION) and _within(name, EVALUATION):
        return f"{mod} is the simulator or a recording tool but imports the evaluation ({name})"
    return None


def _core_rule(mod: str, name: str) -> str | None:
    if not _within(mod, CORE):
        return None
    top = name.split(".")[0]
    if top in CORE_FORBIDDEN_THIRD_PARTY:
        return f"the pure core imports {name} (I/O belongs in the server around it)"
    if top in PACKAGES and not _within(name, (CORE, *CORE_MAY_IMPORT)):
        return f"the pure core imports {name}; it may see only {', '.join(CORE_MAY_IMPORT)}"
    return None


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Import circles, leaving out a package's __init__ re-exporting its own submodules."""
    cycles: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(g.get(m, ())):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d) :] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m)
    return [c for c in cycles if not all(a.startswith(b + ".") or b.startswith(a + ".") for a, b in zip(c, c[1:]))]


def test_packages_import_only_the_layers_below() -> None:
    assert _violations(_layer_rule) == []


def test_fusion_core_is_pure() -> None:
    assert _violations(_core_rule) == []


@pytest.mark.parametrize("pkg", MUST_USE_CONTRACT)
def test_every_layer_speaks_the_contract(pkg: str) -> None:
    assert any(_within(dst, "cp_schemas") for mod, dsts in _graph().items() if _within(mod, pkg) for dst in dsts)


def test_no_import_circles() -> None:
    real = _cycles(_graph())
    assert real == [], "\n".join(" -> ".join(c) for c in real)


def _string_imports(path: Path) -> list[int]:
    """Lines that import a module named by a string (``import_module(...)``, ``__import__(...)``):
    arrows neither this test nor a reader sees."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if name in ("import_module", "__import__"):
                out.append(node.lineno)
    return out


def test_every_project_import_names_a_module_that_exists() -> None:
    """A moved module leaves no import of its old path behind (the rules above would read
    ``sim_bridge.evaluate.aoi`` as ``sim_bridge.evaluate`` and let it pass)."""
    missing = [
        f"{path.relative_to(ROOT)}:{line}: {name}"
        for mod, path in sorted(MODULES.items())
        for name, line in _imports(mod, path)
        if name.split(".")[0] in PACKAGES and _resolve(name) != name
    ]
    assert missing == []


def test_no_imports_by_string() -> None:
    found = [
        f"{path.relative_to(ROOT)}:{line}" for _, path in sorted(MODULES.items()) for line in _string_imports(path)
    ]
    assert found == [], "import these with an import statement (inside a function if it must be lazy)"


def _private_imports(path: Path) -> list[str]:
    """``from X import _name``: a module reaching into another's private names (make the name
    public where another module needs it, or move the user)."""
    return [
        f"{node.lineno}: {a.name}"
        for node in ast.walk(ast.parse(path.read_text(), str(path)))
        if isinstance(node, ast.ImportFrom)
        for a in node.names
        if a.name.startswith("_") and not a.name.startswith("__")
    ]


def test_no_private_names_imported_across_modules() -> None:
    found = [f"{path.relative_to(ROOT)}:{hit}" for _, path in sorted(MODULES.items()) for hit in _private_imports(path)]
    assert found == []


def test_the_rules_refuse_what_they_must(tmp_path: Path) -> None:
    """Each rule flags a known-bad import, so none of the tests above can pass vacuously."""
    probe = tmp_path / "probe.py"
    probe.write_text("from cp_fusion_server.core import FusionCore\nfrom . import bayes\n")
    assert [n for n, _ in _imports("cp_fusion_server.core.probe", probe)] == [
        "cp_fusion_server.core",
        "cp_fusion_server.core.bayes",
    ]
    assert _layer_rule("cp_schemas.models", "cp_fusion_server.core")
    assert _layer_rule("cp_agent.cli", "sim_bridge.world")
    assert _layer_rule("sim_bridge.world.truth", "cp_fusion_server.core.grid")
    assert _layer_rule("sim_bridge.evaluate.runner", "cp_fusion_server.core") is None
    assert _layer_rule("sim_bridge.demo_report", "cp_fusion_server.core")  # not sim_bridge.demo
    assert _layer_rule("sim_bridge.demo", "cp_fusion_server.core") is None
    assert _layer_rule("sim_bridge.world.region", "sim_bridge.evaluate.world")
    assert _layer_rule("sim_bridge.mcap_io.reader", "sim_bridge.evaluate")
    assert _layer_rule("sim_bridge.record_cli", "sim_bridge.evaluate.metrics")
    assert _layer_rule("sim_bridge.evaluate.world", "sim_bridge.world.aoi") is None
    assert _layer_rule("cp_fusion_server.server", "cp_bench.fusion")
    assert _layer_rule("sim_bridge.evaluate.cli", "cp_bench")
    assert _layer_rule("cp_bench.e2e", "cp_agent.sender") is None
    assert _core_rule("cp_fusion_server.core_extra", "zenoh") is None  # not the core
    assert _core_rule("cp_fusion_server.core.fov", "zenoh")
    assert _core_rule("cp_fusion_server.core.fov", "cp_schemas.bus")
    assert _core_rule("cp_fusion_server.core.fov", "cp_schemas.geometry.grid") is None
    hidden = tmp_path / "hidden.py"
    hidden.write_text("import importlib\nm = importlib.import_module('cp_fusion_server.bench')\nn = __import__('x')\n")
    assert _string_imports(hidden) == [2, 3]
    private = tmp_path / "private.py"
    private.write_text("from .fov import _visible, visible_cells\nfrom .bayes import accumulate as _acc\n")
    assert _private_imports(private) == ["1: _visible"]
    circle = {"a.bayes": {"a.reliability"}, "a.reliability": {"a.bayes"}, "a": {"a.bayes"}}
    assert _cycles(circle) == [["a.bayes", "a.reliability", "a.bayes"]]
