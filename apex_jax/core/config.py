"""Frozen-dataclass configuration trees: read back from JSON, and command-line flags made from
their fields.

Every configuration of the project is a frozen dataclass whose fields are documented in its
docstring as ``name: text`` (names may share a text: ``a / b: text`` or ``a, b: text``). A tree
nests them (`experiments.training.TrainConfig` holds a `ppo.PPOConfig` and a
`sim.env.EnvConfig`, which holds a `core.geometry.Camera`, ...). Each value is defined once,
as a field default, and everything else reads it from there:

- `from_dict(cls, data)` turns `dataclasses.asdict`-style JSON (a run's config.json) back into
  the tree, refusing unknown fields by name;
- `add_flags(parser, tree, paths)` adds one argparse flag per dotted field path (``--alpha``
  for ``env.reward_params.alpha``) with the field's documented help and the tree's value as
  its default, and `from_flags` builds the tree the parsed flags describe;
- `field_docs(cls)` is the docstring parse both share; `diff` names the fields two JSON trees
  disagree on.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import re
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any, NoReturn

__all__ = [
    "FlagError",
    "Parser",
    "doc_summary",
    "json_tree",
    "parse_flags",
    "add_flags",
    "diff",
    "field_docs",
    "flag_name",
    "from_dict",
    "from_flags",
    "get_path",
    "replace_path",
]

_DOC_KEY = re.compile(r"(?<![\w.])((?:\w+\s*[/,]\s*)*\w+):\s")


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """{field name: its text in `cls`'s docstring} for the fields documented as ``name: text``
    (the text runs to the next documented name). Undocumented fields are absent."""
    doc = " ".join((cls.__doc__ or "").split())
    names = {field.name for field in dataclasses.fields(cls)}
    keys = [
        (match, [n.strip() for n in re.split("[/,]", match.group(1))])
        for match in _DOC_KEY.finditer(doc)
    ]
    keys = [(match, group) for match, group in keys if all(n in names for n in group)]
    docs = {}
    for (match, group), following in zip(keys, [*keys[1:], (None, None)], strict=True):
        end = following[0].start() if following[0] is not None else len(doc)
        for name in group:
            docs[name] = doc[match.end() : end].strip()
    return docs


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _optional(kind) -> tuple[Any, bool]:
    """(the type inside `X | None`, True) or (kind, False)."""
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        inner = [arg for arg in typing.get_args(kind) if arg is not type(None)]
        if len(inner) == 1 and len(typing.get_args(kind)) == 2:
            return inner[0], True
    return kind, False


def _value(kind, data: Any, where: str):
    kind, optional = _optional(kind)
    if data is None and optional:
        return None
    if dataclasses.is_dataclass(kind):
        assert isinstance(kind, type)  # an annotation: the class, not an instance
        if not isinstance(data, Mapping):
            raise ValueError(
                f"{where}: expected a mapping of {kind.__name__} fields, got {type(data).__name__}"
            )
        return from_dict(kind, data, where)
    if isinstance(kind, type) and issubclass(kind, tuple) and hasattr(kind, "_fields"):
        hints = typing.get_type_hints(kind)  # a NamedTuple: JSON wrote its values as a list
        # pyright does not narrow on hasattr (_fields)
        fields: tuple[str, ...] = kind._fields  # pyright: ignore[reportAttributeAccessIssue]
        if isinstance(data, Mapping):
            values = dict(data)
        elif isinstance(data, Sequence) and not isinstance(data, str):
            values = dict(zip(fields, data, strict=True))
        else:
            raise ValueError(f"{where}: expected a list of {kind.__name__} values, got {data!r}")
        return kind(
            **{
                name: _value(hints[name], value, f"{where}.{name}")
                for name, value in values.items()
            }
        )
    if typing.get_origin(kind) is tuple:
        if not isinstance(data, Sequence) or isinstance(data, str):
            raise ValueError(f"{where}: expected a list, got {data!r}")
        args = typing.get_args(kind)
        items = args[:1] * len(data) if len(args) == 2 and args[1] is Ellipsis else args
        if len(items) != len(data):
            raise ValueError(f"{where}: expected {len(items)} values, got {len(data)}")
        return tuple(
            _value(item, value, f"{where}[{i}]")
            for i, (item, value) in enumerate(zip(items, data, strict=True))
        )
    if kind is float and isinstance(data, int) and not isinstance(data, bool):
        return float(data)
    return data


def from_dict(cls: type, data: Mapping, where: str = "config"):
    """The `cls` tree that `data` (nested mappings, lists for tuples, as `dataclasses.asdict`
    and JSON write it) describes; fields `data` omits keep their defaults. An unknown field is
    a ValueError naming its path; `where` prefixes the paths in messages."""
    hints = _hints(cls)
    names = {field.name for field in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}: unknown {cls.__name__} fields {unknown}")
    return cls(
        **{name: _value(hints[name], value, f"{where}.{name}") for name, value in data.items()}
    )


def get_path(tree, path: str):
    """The value at dotted field path `path` of `tree` ("env.reward_params.alpha")."""
    return functools.reduce(getattr, path.split("."), tree)


def replace_path(tree, path: str, value):
    """`tree` with the field at dotted `path` set to `value` (each level rebuilt with
    `dataclasses.replace`, so every `__post_init__` check runs)."""
    head, _, rest = path.partition(".")
    new = replace_path(getattr(tree, head), rest, value) if rest else value
    return dataclasses.replace(tree, **{head: new})


def _owner(tree, path: str) -> tuple[type, str]:
    *parents, name = path.split(".")
    owner = get_path(tree, ".".join(parents)) if parents else tree
    if not dataclasses.is_dataclass(owner) or name not in {
        f.name for f in dataclasses.fields(owner)
    }:
        raise ValueError(f"{path}: not a field of {type(tree).__name__}")
    return type(owner), name


def flag_name(path: str) -> str:
    """The command-line flag of a field path: its last name, dashed (``--num-envs``)."""
    return "--" + path.rsplit(".", 1)[-1].replace("_", "-")


def add_flags(
    parser: argparse.ArgumentParser,
    tree,
    paths: Sequence[str],
    choices: Mapping[str, Sequence] | None = None,
) -> None:
    """One flag per dotted field path of `tree` (a dataclass instance), named by `flag_name`,
    typed by the field's annotation (bool: ``--x / --no-x``; tuples: several values; ``X |
    None``: X), defaulting to `tree`'s value, with the field's docstring text as help.
    choices: {path: allowed values}. The parsed value lands in ``args.<path>``."""
    choices = choices or {}
    for path in paths:
        cls, name = _owner(tree, path)
        kind, _ = _optional(_hints(cls)[name])
        default = get_path(tree, path)
        text = field_docs(cls).get(name)
        if not text:
            raise ValueError(f"{cls.__name__}.{name} has no documentation in its docstring")
        text = text.replace("%", "%%")  # argparse formats help with %
        options: dict[str, Any] = {
            "dest": path,
            "default": default,
            "help": f"{text} (default: {_show(default)})",
        }
        if kind is bool:  # argparse's action appends the default itself
            options |= {"action": argparse.BooleanOptionalAction, "help": text}
        elif typing.get_origin(kind) is tuple:
            options |= {"nargs": "+", "type": typing.get_args(kind)[0], "metavar": name.upper()}
        else:
            options |= {"type": kind, "metavar": name.upper()}
        if path in choices:
            options |= {"choices": tuple(choices[path]), "metavar": None}
        parser.add_argument(flag_name(path), **options)


def _show(value) -> str:
    if isinstance(value, tuple):
        return " ".join(str(item) for item in value)
    return str(value)


class Parser(argparse.ArgumentParser):
    """An `argparse.ArgumentParser` whose errors are one line (``prog: error: ...``, status 2)
    without the usage block; ``--help`` shows the usage as usual."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def doc_summary(doc: str | None) -> str:
    """The first paragraph of a docstring on one line (a command's ``--help`` description; a
    summary sentence may wrap over several lines)."""
    return " ".join((doc or "").strip().split("\n\n")[0].split())


class FlagError(ValueError):
    """A configuration the command line describes is invalid. flags: the flags whose fields the
    message names (the ones to change)."""

    def __init__(self, flags: Sequence[str], message: str):
        super().__init__(f"argument {'/'.join(flags)}: {message}" if flags else message)
        self.flags = tuple(flags)


def from_flags(tree, args: argparse.Namespace, paths: Sequence[str]):
    """`tree` with each of `paths` set to its parsed flag (`add_flags`); tuples stay tuples.
    The new tree is built in one go, so every `__post_init__` check sees all flags together;
    a failed check is a `FlagError` naming the flags whose fields its message mentions."""
    data = json_tree(tree)
    for path in paths:
        *parents, name = path.split(".")
        node = functools.reduce(lambda d, key: d[key], parents, data)
        node[name] = getattr(args, path)
    try:
        return from_dict(type(tree), data)
    except ValueError as error:
        message = str(error)
        named = [
            flag_name(path)
            for path in paths
            if re.search(rf"\b{path.rsplit('.', 1)[-1]}\b", message)
        ]
        raise FlagError(named, message) from None


def json_tree(tree) -> dict:
    """The dataclass tree as nested JSON values (dicts, lists), what config.json holds."""
    return json.loads(json.dumps(dataclasses.asdict(tree)))


def parse_flags(parser: argparse.ArgumentParser, tree, paths: Sequence[str], argv=None):
    """(the tree, the namespace) of `argv` parsed by `parser` (flags from `add_flags`). An
    invalid value ends the program through `parser.error`, like argparse's own errors (one line
    naming the flag, status 2, no traceback, with a `Parser`)."""
    args = parser.parse_args(argv)
    try:
        return from_flags(tree, args, paths), args
    except FlagError as error:
        parser.error(str(error))


def diff(saved: Mapping, new: Mapping, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted path, saved value, new value) of every leaf where two JSON trees differ."""
    changes = []
    for key in sorted(set(saved) | set(new)):
        a, b = saved.get(key), new.get(key)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            changes += diff(a, b, f"{prefix}{key}.")
        elif a != b:
            changes.append((f"{prefix}{key}", a, b))
    return changes
