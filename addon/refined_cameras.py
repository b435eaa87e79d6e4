"""Refined cameras back into the scene: after training with Refine Cameras, each Blender
camera of a training photo moves to its refined pose (and lens), each of a held-out photo
turns as the training cameras all turned (``OUT/cameras``' poses), the original kept.

A camera belongs to a frame when its name is the frame's photo stem, as Import Cameras and
Reconstruct name them. The first original pose stays on ``tessera_original_matrix`` (16
floats, row-major world matrix) and ``tessera_original_lens``, so refining twice keeps
what the user had; the Train Gaussians operator's undo step moves them back.
Everything is read before anything moves.
"""

from __future__ import annotations

from pathlib import Path

from ..core.errors import TesseraError
from ..core.io.transforms import read_transforms
from ..datagen.blender import pose_camera

ORIGINAL = "tessera_original_matrix"
ORIGINAL_LENS = "tessera_original_lens"


def refined_frames(out_dir: Path) -> dict:
    """``{photo stem: Frame}`` of ``OUT/cameras/transforms.json``; ``TesseraError`` if unreadable."""
    path = Path(out_dir) / "cameras" / "transforms.json"
    if not path.is_file():
        raise TesseraError("the training wrote no refined cameras", path)
    return {Path(f.image_path).stem: f for f in read_transforms(path)}


def move_cameras(scene, frames: dict) -> list[str]:
    """Pose every camera of ``scene`` named after one of ``frames`` (``refined_frames``);
    returns the names moved."""
    moved = []
    for obj in scene.objects:
        frame = frames.get(obj.name)
        if obj.type != "CAMERA" or frame is None:
            continue
        if ORIGINAL not in obj:
            obj[ORIGINAL] = [v for row in obj.matrix_world for v in row]
            obj[ORIGINAL_LENS] = obj.data.lens
        pose_camera(obj, frame.camera)
        moved.append(obj.name)
    return moved
