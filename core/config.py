"""Command lines generated from dataclasses, so the saved config and the CLI are one object.

Each field's ``metadata["help"]`` is its one-line description; booleans become
``--flag/--no-flag``; ``Path`` and scalar types are parsed by their constructor.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import math
import typing
from pathlib import Path


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls, prefix: str = "") -> None:
    """Add one ``--field-name`` option per field of dataclass ``cls`` (nested dataclasses
    become ``--outer-inner`` options)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            add_dataclass_arguments(parser, typ, _prefix(f, prefix))
            continue
        opt = "--" + (prefix + f.name).replace("_", "-")
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        default = None if required else (f.default if f.default is not dataclasses.MISSING else f.default_factory())
        kw = dict(help=f.metadata.get("help", ""), dest=prefix + f.name)
        origin = typing.get_origin(typ)
        if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
            typ = next(a for a in typing.get_args(typ) if a is not type(None))
        if typ is bool:
            parser.add_argument(opt, action=argparse.BooleanOptionalAction, default=default, **kw)
        elif isinstance(typ, type) and issubclass(typ, enum.Enum):
            parser.add_argument(opt, type=_enum_parser(typ), default=default, required=required,
                                metavar="{" + ",".join(str(m.value) for m in typ) + "}", **kw)
        else:  # a type with ``parse`` (text → value), Path, or a scalar type
            conv = getattr(typ, "parse", None) or (Path if typ is Path else typ)
            parser.add_argument(opt, type=conv, default=default, required=required, **kw)


def _prefix(f: dataclasses.Field, prefix: str) -> str:
    """Options of a nested dataclass: ``--outer-inner``, or ``--inner`` for a flattened field."""
    return prefix if f.metadata.get("flatten") else prefix + f.name + "_"


def _enum_parser(typ):
    """``--option value`` → member of enum ``typ`` by value; the message names the choices."""
    def parse(value: str):
        try:
            return typ(value)
        except ValueError:
            choices = ", ".join(str(m.value) for m in typ)
            raise argparse.ArgumentTypeError(f"unknown {typ.__name__.lower()} {value!r} ({choices})") from None
    parse.__name__ = typ.__name__
    return parse


def dataclass_from_args(cls, args: argparse.Namespace, prefix: str = ""):
    """Build ``cls`` from the parsed options that ``add_dataclass_arguments`` added."""
    hints = typing.get_type_hints(cls)
    values = {}
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            values[f.name] = dataclass_from_args(hints[f.name], args, _prefix(f, prefix))
        else:
            values[f.name] = getattr(args, prefix + f.name)
    return cls(**values)


def to_jsonable(obj):
    """A dataclass (nested) as plain JSON values (paths as strings)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "to_json"):
        return obj.to_json()
    if isinstance(obj, enum.Enum):
        return obj.value
    return obj


def field(default=dataclasses.MISSING, help: str = "", ge=None, gt=None, le=None, flatten: bool = False, **kw):
    """``dataclasses.field`` with a help line (a dataclass default becomes a factory) and,
    for numbers, an allowed range: ``ge`` (≥), ``gt`` (>), ``le`` (≤); floats must be finite.
    ``flatten``: a nested dataclass whose options take no prefix."""
    meta = {"help": help, "range": (ge, gt, le), "flatten": flatten}
    if dataclasses.is_dataclass(default) and isinstance(default, type):
        return dataclasses.field(default_factory=default, metadata=meta, **kw)
    return dataclasses.field(default=default, metadata=meta, **kw)


def range_problem(value, rng) -> str | None:
    """Why ``value`` is outside ``rng = (ge, gt, le)`` (or not finite), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if isinstance(value, float) and not math.isfinite(value):
        return "must be a finite number"
    ge, gt, le = rng
    if ge is not None and value < ge:
        return f"must be >= {ge}"
    if gt is not None and value <= gt:
        return f"must be > {gt}"
    if le is not None and value > le:
        return f"must be <= {le}"
    return None


def validate(obj, prefix: str = "") -> None:
    """``TesseraError`` naming the first option of dataclass ``obj`` (nested too) whose value
    is outside its range: ``--downscale must be > 0, got 0.0``."""
    from .errors import TesseraError

    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            validate(value, _prefix(f, prefix))
            continue
        problem = range_problem(value, f.metadata.get("range", (None, None, None)))
        if problem:
            raise TesseraError(f"--{(prefix + f.name).replace('_', '-')} {problem}, got {value}")
