"""The outputs of pose refinement: the refined cameras as a scene folder and a report.

``OUT/cameras/`` holds ``transforms.json`` and ``sparse/0`` (COLMAP text, with the scene's
sparse points if it had any) with every frame of the scene at full resolution: training
frames at their refined poses (and focal scale), held-out frames turned as the training
cameras turned together in their own frames (``poses.shared_turn``, centres kept: the gauge
cannot take that turn out and the model moved with it) and with the focal scale; image
paths point at the original photos. ``OUT/poses.json``
lists each training camera's correction. Everything is in the initial cameras' frame
(``poses.gauge_to_initial``); the Gaussians are moved into it too.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_write_text
from ..io.colmap_text import write_colmap_text
from ..io.transforms import Frame, write_transforms
from .poses import gauge_to_initial, pose_corrections, shared_turn, turned_in_place, with_focal_scale


def refined_frames(frames: list[Frame], refined: np.ndarray, focal_scale: float = 1.0
                   ) -> tuple[list[Frame], np.ndarray, np.ndarray]:
    """(``frames`` (full resolution) at the ``refined`` cam_from_world ``[C, 4, 4]`` expressed in
    the initial cameras' frame, initial [C, 4, 4], gauge initial_from_refined [4, 4])."""
    initial = np.stack([f.camera.cam_from_world for f in frames]).astype(np.float64)
    cams, gauge = gauge_to_initial(refined, initial)
    out = []
    for f, V in zip(frames, cams):
        c = f.camera
        K = with_focal_scale(c.K, focal_scale)
        out.append(dataclasses.replace(f, camera=dataclasses.replace(c, K=K, cam_from_world=V), split="train"))
    return out, initial, gauge


def held_out_camera(camera, turn: np.ndarray, focal_scale: float = 1.0):
    """A held-out photo's ``Camera`` as the training cameras moved together: turned by
    ``turn [3, 3]`` in its own frame (``poses.shared_turn``) and with the shared focal scale."""
    return dataclasses.replace(camera, K=with_focal_scale(camera.K, focal_scale),
                               cam_from_world=turned_in_place(camera.cam_from_world, turn))


def held_out_frames(frames: list[Frame], turn: np.ndarray, focal_scale: float = 1.0) -> list[Frame]:
    """The held-out ``frames`` (split "test") with ``held_out_camera``'s cameras."""
    return [dataclasses.replace(f, split="test", camera=held_out_camera(f.camera, turn, focal_scale)) for f in frames]


def write_refined(out: Path, train_frames: list[Frame], test_frames: list[Frame], refined: np.ndarray,
                  focal_scale: float, extent: float, points=None) -> np.ndarray:
    """Write ``OUT/cameras`` and ``OUT/poses.json`` from the ``refined`` cam_from_world of
    ``train_frames``; returns the gauge (initial_from_refined [4, 4]) that takes the trained
    Gaussians into the initial cameras' frame. ``points``: the scene's sparse (xyz [P, 3],
    rgb [P, 3] uint8), in that frame too, written with the cameras so that training on them
    starts as the first training did."""
    frames, initial, gauge = refined_frames(train_frames, refined, focal_scale)
    # the split written out: a scene split by "every n-th frame" would split the reordered
    # frames otherwise, and a retrain on OUT/cameras would train on the held-out views
    turn, turn_detail = shared_turn(np.stack([f.camera.cam_from_world for f in frames]), initial)
    held_out = held_out_frames([f for f in test_frames if f is not None], turn, focal_scale)
    folder = out / "cameras"
    write_transforms(folder / "transforms.json", frames + held_out)
    images = Path(frames[0].image_path).parent
    xyz, rgb = points if points is not None else (np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    write_colmap_text(folder / "sparse" / "0", frames + held_out, xyz, rgb, images)
    corr = pose_corrections(np.stack([f.camera.cam_from_world for f in frames]), initial, extent)
    report = dict(frame="initial cameras (Sim3 gauge: refined centres aligned onto the initial ones)",
                  gauge_initial_from_refined=gauge.tolist(), focal_scale=focal_scale,
                  shared_turn=turn_detail,
                  extent=extent, cameras=[dict(name=f.name, rotation_deg=r, center=c, center_pct_extent=p)
                                          for f, r, c, p in zip(frames, corr["rotation_deg"], corr["center"],
                                                                corr["center_pct_extent"])],
                  median_rotation_deg=float(np.median(corr["rotation_deg"])),
                  median_center_pct_extent=float(np.median(corr["center_pct_extent"])))
    atomic_write_text(out / "poses.json", json.dumps(report, indent=2))
    return gauge
