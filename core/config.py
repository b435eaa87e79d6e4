"""Command lines generated from dataclasses, so the saved config and the CLI are one object.

Each field's ``metadata["help"]`` is its one-line description; booleans become
``--flag/--no-flag``; ``Path`` and scalar types are parsed by their constructor.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import typing
from pathlib import Path


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls) -> None:
    """Add one ``--field-name`` option per field of dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        opt = "--" + f.name.replace("_", "-")
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        default = None if required else (f.default if f.default is not dataclasses.MISSING else f.default_factory())
        kw = dict(help=f.metadata.get("help", ""), dest=f.name)
        origin = typing.get_origin(typ)
        if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
            typ = next(a for a in typing.get_args(typ) if a is not type(None))
        if typ is bool:
            parser.add_argument(opt, action=argparse.BooleanOptionalAction, default=default, **kw)
        elif isinstance(typ, type) and issubclass(typ, enum.Enum):
            parser.add_argument(opt, type=typ, choices=list(typ), default=default, required=required, **kw)
        else:
            conv = Path if typ is Path else typ
            parser.add_argument(opt, type=conv, default=default, required=required, **kw)


def dataclass_from_args(cls, args: argparse.Namespace):
    """Build ``cls`` from the parsed options that ``add_dataclass_arguments`` added."""
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})


def field(default=dataclasses.MISSING, help: str = "", **kw):
    """``dataclasses.field`` with a help line."""
    return dataclasses.field(default=default, metadata={"help": help}, **kw)
