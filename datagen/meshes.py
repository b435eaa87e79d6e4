"""``python -m datagen meshes``: the objects' meshes alone, for learning registration.

Writes ``<out>/<index>_<category>.npz`` (vertices [V, 3], faces [F, 3], parts [F], the
arrays of ``objects``' mesh.npz) and ``meshes.json`` (config and names). Categories cycle
through those not held out (``held_out_categories``) unless ``--held-out``. Numpy only:
no Blender, about a millisecond per mesh.
"""

from __future__ import annotations

import json

import numpy as np

from core.io.atomic import atomic_write_text
from core.io.outdir import claim_output

from .categories import build_object, categories, held_out_categories
from .config import MeshesConfig, config_json


def main(cfg: MeshesConfig) -> int:
    names = categories() if cfg.held_out else [c for c in categories() if c not in held_out_categories()]
    with claim_output(cfg.out, "datagen meshes"):
        written = []
        for i in range(cfg.count):
            cat = names[i % len(names)]
            mesh = build_object(cat, np.random.default_rng((cfg.seed, i)))
            name = f"{i:05d}_{cat}"
            np.savez_compressed(cfg.out / f"{name}.npz", vertices=mesh.vertices, faces=mesh.faces, parts=mesh.parts)
            written.append(name)
        atomic_write_text(cfg.out / "meshes.json", json.dumps({"config": config_json(cfg), "meshes": written}))
    print(f"datagen meshes: {len(written)} meshes in {cfg.out}")
    return 0
