"""The command line: ``python -m datagen objects|scene ...`` (or, in Blender, ``render.py -- ...``).

Each command's options are generated from its config dataclass. A ``TesseraError`` (bad
input) is printed as one line on stderr with exit status 2; a batch in which some items
failed exits with status 1 after finishing the others.
"""

from __future__ import annotations

import argparse
import sys

from core.config import add_dataclass_arguments, dataclass_from_args
from core.errors import TesseraError

from .config import MeshesConfig, ObjectsConfig, SceneConfig


def _objects(cfg: ObjectsConfig) -> int:
    from .objects import main

    return main(cfg)


def _scene(cfg: SceneConfig) -> int:
    from .scene import main

    return main(cfg)


def _meshes(cfg: MeshesConfig) -> int:
    from .meshes import main

    return main(cfg)


COMMANDS = {
    "meshes": (MeshesConfig, _meshes, "object meshes without rendering (training data for registration)"),
    "objects": (ObjectsConfig, _objects, "render a corpus of procedural objects with registration pairs"),
    "scene": (SceneConfig, _scene, "render a procedural town from an aerial or street trajectory"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m datagen",
                                     description="Tessera synthetic datasets (Blender)")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (cls, _, help_) in COMMANDS.items():
        add_dataclass_arguments(sub.add_parser(name, help=help_, description=cls.__doc__), cls)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cls, run, _ = COMMANDS[args.command]
    try:
        return run(dataclass_from_args(cls, args))
    except TesseraError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
