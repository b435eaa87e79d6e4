"""The command line: ``python -m core <verb> ...``, each verb a thin call into the library.

A ``TesseraError`` (bad input) is printed as one line on stderr with exit status 2;
no traceback reaches the user.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import TesseraError


def _info(args) -> int:
    from .info import main

    return main(args.path)


def _demo(args) -> int:
    from .demo import main

    return main(args.out)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m core", description="Tessera reconstruction tools")
    sub = parser.add_subparsers(dest="verb", required=True)
    p = sub.add_parser("info", help="summarise a PLY/.splat file, scene folder or COLMAP model")
    p.add_argument("path", type=Path)
    p.set_defaults(func=_info)
    p = sub.add_parser("demo", help="run the pipeline on an embedded demo scene")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except TesseraError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
