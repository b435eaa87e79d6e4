"""Blender entry point: ``blender --background --python datagen/render.py -- objects --out DIR ...``.

The arguments after ``--`` are those of ``python -m datagen``. This script is the one
place that edits ``sys.path``: Blender runs it as a file, so it puts the checkout root
first (for ``import datagen`` and ``core``) and, when the checkout has a ``.venv`` for
the same Python version as Blender's, appends its site-packages last, for the packages
Blender's own Python lacks (Pillow, OpenEXR, pycolmap, tqdm; Blender's numpy wins).
It also runs unchanged as ``python datagen/render.py -- ...`` with the bpy module.
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _setup_path() -> None:
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    site = ROOT / ".venv" / "lib" / version / "site-packages"
    if site.is_dir() and str(site) not in sys.path:
        sys.path.append(str(site))


def _argv() -> list[str]:
    return sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []


if __name__ == "__main__":
    _setup_path()
    from datagen.cli import main

    # exit here, with the status, rather than letting Blender carry on and shut down
    sys.exit(main(_argv()))
