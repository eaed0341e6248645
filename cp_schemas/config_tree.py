"""A command's configuration as one tree of pydantic models, and the flags derived from it.

A setting has one name, its path in the tree: the flag of ``fusion.particles.count`` is
``--fusion.particles.count``, its help is the field's description, its default the model's.
The effective tree is built once, from layers applied lowest first:

1. the models' defaults;
2. a preset (a partial tree, e.g. ``cp-fusion --preset paper``);
3. ``--config FILE``: a partial tree in TOML or JSON (``.json5`` is Zenoh's format and goes to
   ``--bus.zenoh-config``);
4. the flags, then each ``--set path=value`` (a JSON value, or else a string), in order.

A dict layer merges into the one below key by key; a section that names another ``kind``
(``fusion.evidence.kind``) replaces it; an optional section (None when off) takes ``true``
(on, its defaults) or ``false`` (off). A bad value fails with the setting's path and flag.
"""

from __future__ import annotations

import argparse
import json
import tomllib
import types
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ValidationError

from .errors import ConfigurationError, StorageError

__all__ = [
    "TreeFlags",
    "add_file_arguments",
    "build",
    "dump",
    "load_file",
    "merge",
    "parse_sets",
]

M = TypeVar("M", bound=BaseModel)
DEST = "tree:"  # argparse dest prefix of a tree flag


def flag_of(path: Sequence[str]) -> str:
    return "--" + ".".join(p.replace("_", "-") for p in path)


@dataclass(frozen=True)
class _Leaf:
    """One flag: where its value goes and how the text becomes a value."""

    path: tuple[str, ...]
    read_file: bool = False  # the value is a file of JSON (e.g. an evidence table)


def _unwrap(annotation: Any) -> tuple[Any, bool]:
    """(the type, optional?) of ``X | None``."""
    if typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        optional = len(args) < len(typing.get_args(annotation))
        return (args[0] if len(args) == 1 else typing.Union[tuple(args)]), optional  # noqa: UP007
    return annotation, False


def _is_model(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, BaseModel)


def _variants(t: Any) -> list[type[BaseModel]] | None:
    """The models of a union discriminated by ``kind`` (None if ``t`` is not one)."""
    if typing.get_origin(t) not in (typing.Union, types.UnionType):
        return None
    args = list(typing.get_args(t))
    if all(_is_model(a) and "kind" in a.model_fields for a in args):
        return args
    return None


def _converter(t: Any) -> tuple[Callable[[str], Any], list[str] | None, str | None]:
    """(text -> value, choices, metavar) of a scalar or tuple type; ValueError if none fits."""
    if typing.get_origin(t) is Literal:
        values = typing.get_args(t)
        return (type(values[0]), [str(v) for v in values], None)
    if typing.get_origin(t) is tuple:
        items = typing.get_args(t)
        n = len(items)
        elem = items[0]

        def parse(text: str) -> tuple[Any, ...] | str:
            """``X,Y,...`` as a tuple; anything else is left to the model, which names the setting."""
            parts = [v.strip() for v in text.split(",")]
            try:
                return tuple(elem(v) for v in parts) if len(parts) == n else text
            except ValueError:
                return text

        return parse, None, ",".join(["V"] * n)
    if t in _METAVARS:
        return t, None, _METAVARS[t]
    raise ValueError(f"no flag for type {t!r}")


_METAVARS: dict[Any, str] = {int: "N", float: "X", str: "TEXT", Path: "PATH"}


def _shown(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
    if isinstance(value, list):
        return ",".join(map(str, value)) or "none"
    return "off" if value is None else str(value)


def _help(info: Any, default: Any, note: str = "") -> str:
    text = (info.description or "").replace("%", "%%")
    return f"{text}{note} (default: {_shown(default)})".strip()


class TreeFlags:
    """The flags of a model's fields, section by section, and the partial tree they give."""

    def __init__(self, model: type[BaseModel], sections: Sequence[str], defaults: BaseModel | None = None) -> None:
        self.model = model
        self.sections = list(sections)
        self.defaults = defaults if defaults is not None else model()
        self.leaves: dict[str, _Leaf] = {}

    def add_to(self, parser: argparse.ArgumentParser) -> None:
        for name in self.sections:
            info = self.model.model_fields[name]
            sub, _opt = _unwrap(info.annotation)
            group = parser.add_argument_group(name, (sub.__doc__ or "").strip().splitlines()[0])
            self._walk(group, sub, (name,), getattr(self.defaults, name))

    def _walk(self, group: Any, model: type[BaseModel], path: tuple[str, ...], default: Any) -> None:
        for name, info in model.model_fields.items():
            value = getattr(default, name, info.get_default(call_default_factory=True))
            self._field(group, path + (name,), info, value)

    def _field(self, group: Any, path: tuple[str, ...], info: Any, default: Any) -> None:
        t, optional = _unwrap(info.annotation)
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        aliases = [str(a) for a in typing.cast(list[str], extra.get("cli_aliases", []))]
        flags = [flag_of(path), *[a for a in aliases if not a.startswith("--no-")]]
        dest = DEST + ".".join(path)
        self.leaves[dest] = _Leaf(path, read_file=bool(extra.get("cli_file")))
        if extra.get("cli_file"):
            group.add_argument(*flags, dest=dest, default=argparse.SUPPRESS, metavar="FILE", help=_help(info, None))
        elif _is_model(t):
            if optional:
                group.add_argument(
                    *flags,
                    dest=dest,
                    action=argparse.BooleanOptionalAction,
                    default=argparse.SUPPRESS,
                    help=_help(info, "on" if default is not None else None),
                )
            else:
                del self.leaves[dest]
            self._walk(group, t, path, default if default is not None else t())
        elif (variants := _variants(t)) is not None:
            del self.leaves[dest]
            self._union(group, path, info, variants, default)
        elif t is bool:
            group.add_argument(
                *flags,
                dest=dest,
                action=argparse.BooleanOptionalAction,
                default=argparse.SUPPRESS,
                help=_help(info, default),
            )
            for alias in (a for a in aliases if a.startswith("--no-")):
                group.add_argument(
                    alias,
                    dest=dest,
                    action="store_const",
                    const=False,
                    default=argparse.SUPPRESS,
                    help=f"= --no-{flag_of(path)[2:]}",
                )
        elif typing.get_origin(t) is list:
            conv, _c, metavar = _converter(typing.get_args(t)[0])
            group.add_argument(
                *flags,
                dest=dest,
                action="append",
                type=conv,
                metavar=extra.get("cli_metavar", metavar),
                default=argparse.SUPPRESS,
                help=_help(info, default, ", repeatable"),
            )
        else:
            try:
                conv, choices, metavar = _converter(t)
            except ValueError:  # a dict or the like: --config or --set only
                del self.leaves[dest]
                return
            group.add_argument(
                *flags,
                dest=dest,
                type=conv,
                choices=choices,
                metavar=None if choices else extra.get("cli_metavar", metavar),
                default=argparse.SUPPRESS,
                help=_help(info, default),
            )

    def _union(
        self, group: Any, path: tuple[str, ...], info: Any, variants: list[type[BaseModel]], default: Any
    ) -> None:
        kinds = [str(typing.get_args(v.model_fields["kind"].annotation)[0]) for v in variants]
        dest = DEST + ".".join(path + ("kind",))
        self.leaves[dest] = _Leaf(path + ("kind",))
        group.add_argument(
            flag_of(path + ("kind",)),
            dest=dest,
            choices=kinds,
            default=argparse.SUPPRESS,
            help=_help(info, getattr(default, "kind", None)),
        )
        seen = {"kind"}
        for v, kind in zip(variants, kinds, strict=True):
            for name, sub in v.model_fields.items():
                if name in seen:
                    continue
                seen.add(name)
                shown = (
                    getattr(default, name, None)
                    if getattr(default, "kind", None) == kind
                    else sub.get_default(call_default_factory=True)
                )
                self._field(group, path + (name,), sub, shown)

    def overrides(self, args: argparse.Namespace) -> dict[str, Any]:
        """The partial tree of the flags given (a file flag's file is read here, once)."""
        out: dict[str, Any] = {}
        for dest, value in vars(args).items():
            leaf = self.leaves.get(dest)
            if leaf is None:
                continue
            if leaf.read_file:
                value = _read_json(Path(value), flag_of(leaf.path))
            _put(out, leaf.path, value)
        return out


def _put(tree: dict[str, Any], path: Sequence[str], value: Any) -> None:
    """Set ``path`` in a partial tree; a section switched on (True) takes settings, one
    switched off (False) refuses them."""
    node = tree
    for i, key in enumerate(path[:-1]):
        if node.get(key) is True:
            node[key] = {}
        node = node.setdefault(key, {})
        if not isinstance(node, dict):
            raise ConfigurationError(f"{'.'.join(path)}: {'.'.join(path[: i + 1])} is switched off or not a section")
    old = node.get(path[-1])
    if isinstance(old, dict) and value is True:
        return
    if isinstance(old, dict) and value is False and old:
        raise ConfigurationError(f"{'.'.join(path)}: switched off, yet given settings")
    node[path[-1]] = value


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text())
    except OSError as err:
        raise StorageError(f"{what} {path}: {err.strerror}") from None
    except ValueError as err:
        raise ConfigurationError(f"{what} {path}: not JSON ({err})") from None


def load_file(path: Path) -> dict[str, Any]:
    """A partial tree from a TOML or JSON file (read once, by the caller)."""
    suffix = path.suffix.lower()
    if suffix == ".json5":
        raise ConfigurationError(
            f"--config {path}: --config takes the configuration tree (TOML or JSON); "
            "a Zenoh JSON5 file goes to --bus.zenoh-config"
        )
    if suffix not in (".toml", ".json"):
        raise ConfigurationError(f"--config {path}: a .toml or .json file of the configuration tree")
    try:
        text = path.read_text()
    except OSError as err:
        raise StorageError(f"--config {path}: {err.strerror}") from None
    try:
        doc = tomllib.loads(text) if suffix == ".toml" else json.loads(text)
    except ValueError as err:
        raise ConfigurationError(f"--config {path}: not {suffix[1:].upper()} ({err})") from None
    if not isinstance(doc, dict):
        raise ConfigurationError(f"--config {path}: the tree must be a table of sections")
    return doc


def parse_sets(items: Sequence[str]) -> dict[str, Any]:
    """``--set section.key=value`` items as a partial tree (value: JSON, or else the text)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigurationError(f"--set {item!r}: write section.key=value")
        try:
            value = json.loads(text)
        except ValueError:
            value = text
        _put(out, [k.strip().replace("-", "_") for k in key.split(".")], value)
    return out


def merge(*layers: dict[str, Any]) -> dict[str, Any]:
    """Layers of partial trees, lowest first, as one (see the module's rules)."""
    out: dict[str, Any] = {}
    for layer in layers:
        out = _merge2(out, layer)
    return out


def _merge2(low: dict[str, Any], high: dict[str, Any]) -> dict[str, Any]:
    out = dict(low)
    for key, value in high.items():
        old = out.get(key)
        if isinstance(value, dict) and isinstance(old, dict) and value.get("kind", old.get("kind")) == old.get("kind"):
            out[key] = _merge2(old, value)
        elif value is True and isinstance(old, dict):
            continue  # an optional section switched on keeps its settings
        else:
            out[key] = value
    return out


def build(model: type[M], tree: dict[str, Any]) -> M:
    """The model of a merged tree; a bad value is a ConfigurationError naming path and flag."""
    try:
        return model.model_validate(tree)
    except ValidationError as err:
        raise ConfigurationError("; ".join(_describe(model, e) for e in err.errors())) from None


def _setting(model: type[BaseModel], loc: Sequence[Any]) -> list[str]:
    """A validation error's location as a setting's path (union tags and list indices left out)."""
    out: list[str] = []
    t: Any = model
    for part in map(str, loc):
        variants = _variants(t)
        if variants is not None:
            t = next((v for v in variants if typing.get_args(v.model_fields["kind"].annotation)[0] == part), t)
            if t in variants:
                continue
        if _is_model(t) and part in t.model_fields:
            t = _unwrap(t.model_fields[part].annotation)[0]
        elif part.isdigit():
            continue
        out.append(part)
    return out


def _describe(model: type[BaseModel], e: Any) -> str:
    loc = _setting(model, e["loc"])
    path = ".".join(loc)
    return f"{path} ({flag_of(loc)}): {e['msg']}" if loc else str(e["msg"])


def dump(config: BaseModel, exclude: set[str] | None = None) -> str:
    """The effective tree as JSON (what ``--config`` reads back)."""
    return config.model_dump_json(indent=2, exclude=exclude)


def add_file_arguments(parser: argparse.ArgumentParser | Any) -> None:
    """``--config FILE`` and ``--set path=value``, the same in every command."""
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="the configuration tree, or part of it, as TOML or JSON (flags and --set apply on top; "
        "a Zenoh JSON5 file goes to --bus.zenoh-config)",
    )
    parser.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="one setting by its path in the tree, e.g. --set fusion.particles.count=512 (repeatable; VALUE "
        "is JSON or a string)",
    )
