"""The scene folder an SfM run writes: undistorted PINHOLE images, the COLMAP model,
transforms.json and report.json, all built in the output's work folder and moved into
place at the end (report.json last: a folder without it is not a finished scene)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from ..io.colmap import read_colmap
from ..io.transforms import write_transforms


def _undistorted(rec, model_dir: Path, image_dir: Path, tmp: Path) -> None:
    """images/ and sparse/0 of ``rec`` undistorted to PINHOLE cameras (pycolmap)."""
    import pycolmap

    work = tmp / ".undistort"
    names = [rec.images[i].name for i in rec.reg_image_ids()]
    pycolmap.undistort_images(work, model_dir, image_dir, image_names=names, output_type="COLMAP")
    shutil.move(str(work / "images"), str(tmp / "images"))
    (tmp / "sparse").mkdir()
    shutil.move(str(work / "sparse"), str(tmp / "sparse" / "0"))
    shutil.rmtree(work)


def _copied(rec, model_dir: Path, image_dir: Path, tmp: Path) -> None:
    """images/ (the registered photos as they are) and sparse/0 (the model as it is)."""
    for i in rec.reg_image_ids():
        name = rec.images[i].name
        (tmp / "images" / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(image_dir / name, tmp / "images" / name)
    shutil.copytree(model_dir, tmp / "sparse" / "0")


SCENE_ENTRIES = ("report.json", "images", "sparse", "transforms.json")


def write_scene(out: Path, work: Path, rec, image_dir: Path, report: dict, undistort: bool = True) -> None:
    """Write ``rec`` (a pycolmap Reconstruction of photos in ``image_dir``) as scene ``out``
    (a folder claimed by ``claim_output``), built in ``work`` (inside ``out``) first."""
    tmp = work / "scene"
    tmp.mkdir()
    model_dir = tmp / ".model"
    model_dir.mkdir()
    rec.write_binary(str(model_dir))
    (_undistorted if undistort else _copied)(rec, model_dir, image_dir, tmp)
    shutil.rmtree(model_dir)
    frames = read_colmap(tmp / "sparse" / "0", tmp / "images").frames
    write_transforms(tmp / "transforms.json", frames)
    (tmp / "report.json").write_text(json.dumps(report, indent=2))
    for name in SCENE_ENTRIES:  # an earlier run's scene goes first: report.json first of all
        old = out / name
        if old.is_dir():
            shutil.rmtree(old)
        elif old.exists():
            old.unlink()
    for name in reversed(SCENE_ENTRIES):
        (tmp / name).rename(out / name)
    # paths inside transforms.json are relative, so the moved folder stays valid
