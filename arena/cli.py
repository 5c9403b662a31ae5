"""Command lines from frozen configuration dataclasses, with their field docstrings as help.

Configuration is declared once, as a dataclass whose every field has a docstring under it
(CleanRL's ``Args`` convention). :func:`field_docs` reads those docstrings from the source,
:func:`add_dataclass_arguments` turns the fields into ``--kebab-case`` options whose help is
that text, and :func:`parse_overrides` turns ``KEY=VALUE`` strings into typed overrides, with
the type taken from the field's annotation. :func:`positive_int` and friends are the one
validation of numeric configuration values, and :func:`prog_name` the one name every command
line gives itself in its usage line.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import math
import os
import sys
import textwrap
import types
import typing
from collections.abc import Sequence
from typing import Any

from arena.outputs import check_output_dir


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """``{field: docstring}`` for the string literals right under each field of ``cls``."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, after in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(inspect.cleandoc(after.value.value).split())
    return docs


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _base_type(hint: Any) -> tuple[Any, bool]:
    """(the non-None type of ``hint``, whether None is allowed)."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        return (rest[0] if len(rest) == 1 else str), len(rest) != len(args)
    return hint, False


def convert(value: str, hint: Any, what: str) -> Any:
    """``value`` (a command-line string) as the annotated type ``hint``; ValueError if not."""
    base, optional = _base_type(hint)
    if optional and value.lower() in ("none", "null", ""):
        return None
    try:
        if base is bool:
            if value.lower() in ("1", "true", "yes", "on"):
                return True
            if value.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(value)
        if typing.get_origin(base) is tuple:
            inner = typing.get_args(base)[0]
            return tuple(inner(v) for v in value.split(",") if v.strip())
        if base in (int, float, str):
            return base(value)
    except ValueError:
        raise ValueError(f"{what}: expected {getattr(base, '__name__', base)}, "
                         f"got {value!r}") from None
    return value


def parse_overrides(cls: type, items: Sequence[str], option: str = "--set") -> dict[str, Any]:
    """``["num_epochs=10", "norm_adv=false"]`` -> typed overrides of fields of ``cls``.

    Unknown keys and values that do not convert raise ValueError naming the item and what was
    expected.
    """
    hints, names = _hints(cls), [f.name for f in dataclasses.fields(cls)]
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in names:
            raise ValueError(f"{option} {item!r}: expected KEY=VALUE with KEY one of "
                             f"{sorted(names)}")
        out[key] = convert(value, hints[key], f"{option} {key}")
    return out


def option(*aliases: str, **argparse_kwargs: Any) -> dict[str, Any]:
    """Field metadata for :func:`add_dataclass_arguments`: more flags for the same option
    (e.g. the name it had before, kept for a release) and argparse keywords (``nargs``,
    ``choices``, ``const``, ``metavar``). With ``nargs`` a tuple field takes its items as
    separate words (``--response a.npz b.npz``) instead of one comma-separated word::

        response: tuple[str, ...] = field(default=(), metadata=option(nargs="+"))
    """
    return {"cli": {"aliases": aliases, **argparse_kwargs}}


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type,
                            skip: Sequence[str] = (), defaults: Any = None) -> None:
    """One ``--field-name`` option per field of ``cls`` (help: the field's docstring), with
    the aliases and argparse keywords of the field's :func:`option` metadata. ``defaults``
    (an instance of ``cls``, e.g. a named preset) gives the defaults instead of the class."""
    hints, docs = _hints(cls), field_docs(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        extra = dict(f.metadata.get("cli", {}))
        flags = ["--" + f.name.replace("_", "-"), *extra.pop("aliases", ())]
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        if defaults is not None:
            default = getattr(defaults, f.name)
        text = docs.get(f.name, "").replace("%", "%%")  # argparse %-formats help
        base, _ = _base_type(hints[f.name])
        if base is bool and default is False:
            parser.add_argument(*flags, dest=f.name, action="store_true", help=text)
            continue
        required = defaults is None and (f.default is dataclasses.MISSING
                                         and f.default_factory is dataclasses.MISSING)
        shown = "" if required or default in (None, ()) else f" (default: {_show(default)})"
        hint = hints[f.name]
        if "nargs" in extra and typing.get_origin(base) is tuple:
            hint = typing.get_args(base)[0]  # each word is one item
        parser.add_argument(
            *flags, dest=f.name, default=default, required=required,
            type=functools.partial(_typed, hint=hint, what=flags[0]),
            **{"metavar": None if "choices" in extra else f.name.upper(), **extra},
            help=text + shown,
        )


def _typed(value: str, hint: Any, what: str) -> Any:
    try:
        return convert(value, hint, what)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return str(value)


def fields_help(cls: type, title: str, values: Any = None) -> str:
    """A help epilog listing every field of ``cls`` with its type, value and docstring: the
    value in the instance ``values`` when given (e.g. a preset), else the field's default."""
    docs, hints = field_docs(cls), _hints(cls)
    lines = [title]
    for f in dataclasses.fields(cls):
        value = f.default if values is None else getattr(values, f.name)
        default = "" if value is dataclasses.MISSING else f" = {_show(value)}"
        kind = getattr(hints[f.name], "__name__", str(hints[f.name]))
        lines.append(f"  {f.name} ({kind}{default})")
        lines += textwrap.wrap(docs.get(f.name, ""), 88, initial_indent="      ",
                               subsequent_indent="      ")
    return "\n".join(lines)


def from_namespace(cls: type, namespace: argparse.Namespace, **extra: Any) -> Any:
    """An instance of ``cls`` from the parsed options of :func:`add_dataclass_arguments`."""
    names = {f.name for f in dataclasses.fields(cls)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in vars(namespace).items()
              if k in names}  # nargs options give lists; the fields are tuples
    return cls(**{**values, **extra})


def dataclass_parser(cls: type, prog: tuple[str, str], description: str | None,
                     epilog: str | None = None) -> argparse.ArgumentParser:
    """The command line of a frozen config dataclass: one option per field (help: its
    docstring), the usage line under :func:`prog_name` ``(module, script)``."""
    p = argparse.ArgumentParser(prog=prog_name(*prog), description=description, epilog=epilog,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_arguments(p, cls)
    return p


def parse_dataclass(parser: argparse.ArgumentParser, cls: type,
                    argv: Sequence[str] | None = None, folders: Sequence[str] = (),
                    **extra: Any) -> Any:
    """``cls`` from the command line ``argv``; a value its ``__post_init__`` refuses, or a
    field named in ``folders`` that is no folder files can be written into
    (:func:`arena.outputs.check_output_dir`), exits 2 with the parser's usage and the
    message (as a malformed option does), before any work."""
    try:
        config = from_namespace(cls, parser.parse_args(argv), **extra)
        for name in folders:
            check_output_dir(getattr(config, name), "--" + name.replace("_", "-"))
        return config
    except ValueError as exc:
        parser.error(str(exc))


def prog_name(module: str, script: str) -> str:
    """The name a command line is run under, for its usage line: ``script`` (the console
    script, e.g. ``crlirl-train``) when ``sys.argv[0]`` is that script, else ``python -m
    module`` (run as a module, or called from Python)."""
    argv0 = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    if argv0 in (script, f"{script}.exe", f"{script}-script.py"):
        return script
    return f"python -m {module}"


# ---- the one validation of numeric configuration values --------------------------------
def positive_int(owner: str, name: str, value: Any) -> None:
    """Raise ValueError unless ``value`` is an integer >= 1 (bools are refused)."""
    if isinstance(value, bool) or not isinstance(value, int | _np_integer()) or value < 1:
        raise ValueError(f"{owner}.{name} must be a positive integer, got {value!r}")


def positive_number(owner: str, name: str, value: Any, allow_zero: bool = False) -> None:
    """Raise ValueError unless ``value`` is a finite number > 0 (>= 0 with ``allow_zero``)."""
    ok = (isinstance(value, int | float) and not isinstance(value, bool)
          and math.isfinite(value) and (value >= 0 if allow_zero else value > 0))
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{owner}.{name} must be a finite number {bound}, got {value!r}")


def unit_interval(owner: str, name: str, value: Any) -> None:
    """Raise ValueError unless ``value`` is a number in [0, 1]."""
    if not (isinstance(value, int | float) and not isinstance(value, bool) and 0 <= value <= 1):
        raise ValueError(f"{owner}.{name} must lie in [0, 1], got {value!r}")


def _np_integer() -> type:
    import numpy as np

    return np.integer
