"""Camera poses of pycolmap reconstructions as arrays, and Sim3 transforms applied to them."""

from __future__ import annotations

import numpy as np

from .align import AlignConfig, Sim3, align_sim3, mean_rotation, rotation_angles


def camera_poses(rec) -> dict[str, np.ndarray]:
    """``cam_from_world [4, 4]`` of every registered image, by name."""
    out = {}
    for i in rec.reg_image_ids():
        im = rec.images[i]
        out[im.name] = np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]])
    return out


def centers(poses: dict[str, np.ndarray], names: list[str]) -> np.ndarray:
    """Camera centres ``[N, 3]`` (world) of ``names``."""
    return np.array([-poses[n][:3, :3].T @ poses[n][:3, 3] for n in names]).reshape(-1, 3)


def world_from_cam_rotations(poses: dict[str, np.ndarray], names: list[str]) -> np.ndarray:
    """``world_from_cam`` rotations ``[N, 3, 3]`` of ``names``."""
    return np.array([poses[n][:3, :3].T for n in names]).reshape(-1, 3, 3)


def to_pycolmap(sim: Sim3):
    """A ``pycolmap.Sim3d`` equal to ``sim`` (same direction)."""
    import pycolmap

    return pycolmap.Sim3d(float(sim.scale), pycolmap.Rotation3d(sim.rotation), sim.translation.reshape(3, 1))


def compare_poses(est: dict[str, np.ndarray], truth: dict[str, np.ndarray],
                  cfg: AlignConfig | None = None) -> dict:
    """Errors of estimated against true ``cam_from_world`` after Sim3 alignment of centres.

    Returns registered count, names, rotation errors (degrees, [N], after the one world rotation that
    best maps the estimated rotations onto the true ones; centres alone leave it uncertain for
    cameras on a line or arc), centre errors (true units, [N], after Sim3 alignment) and that
    alignment (``truth_from_est``).
    """
    names = sorted(set(est) & set(truth))
    out = {"registered": len(names), "names": names}
    if len(names) < 3:
        return out | {"rotation_deg": np.full(len(names), np.inf), "center": np.full(len(names), np.inf)}
    src, tgt = centers(est, names), centers(truth, names)
    spread = float(np.median(np.linalg.norm(tgt - np.median(tgt, 0), axis=1))) or 1.0
    result = align_sim3(src, tgt, cfg or AlignConfig(threshold=0.05 * spread, min_inliers=3))
    truth_from_est = result.target_from_source
    r_est, r_true = world_from_cam_rotations(est, names), world_from_cam_rotations(truth, names)
    rotation = mean_rotation(r_true @ np.swapaxes(r_est, 1, 2))  # best world rotation, not from centres alone
    out["rotation_deg"] = np.rad2deg(rotation_angles(rotation @ r_est, r_true))
    out["center"] = np.linalg.norm(truth_from_est.apply(src) - tgt, axis=1)
    out["truth_from_est"] = truth_from_est  # the Sim3 of the centres
    return out
