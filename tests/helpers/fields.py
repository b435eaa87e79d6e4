"""Gaussian fields on known surfaces, for registration tests (no training needed)."""

from __future__ import annotations

import numpy as np

from core.gaussians import Gaussians, quat_from_rotation


def _frame_from_normal(n: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit normal ``n [3]``."""
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(n, u), n], axis=1)


def surface_samples(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points, normals and colours ``[n, 3]`` on an asymmetric compound: a 1 × 0.6 × 0.4 box,
    a sphere on its top, off centre, and a rod leaning off it (no symmetry to alias a rotation)."""
    k = [n // 2, n // 4, n - n // 2 - n // 4]
    # box faces, area-weighted
    size = np.array([1.0, 0.6, 0.4])
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]])
    axis = rng.choice(3, size=k[0], p=areas / areas.sum())
    p = (rng.uniform(-0.5, 0.5, (k[0], 3))) * size
    side = rng.choice([-1.0, 1.0], size=k[0])
    p[np.arange(k[0]), axis] = 0.5 * side * size[axis]
    nb = np.zeros((k[0], 3))
    nb[np.arange(k[0]), axis] = side
    cb = np.tile([0.8, 0.3, 0.2], (k[0], 1)) + 0.15 * nb
    # sphere
    d = rng.normal(size=(k[1], 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ps = np.array([0.1, 0.05, 0.3]) + 0.2 * d
    cs = np.tile([0.2, 0.7, 0.3], (k[1], 1))
    # rod (cylinder) along a tilted axis
    ax = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R = _frame_from_normal(ax)
    ang, h = rng.uniform(0, 2 * np.pi, k[2]), rng.uniform(0, 0.7, k[2])
    radial = R[:, 0] * np.cos(ang)[:, None] + R[:, 1] * np.sin(ang)[:, None]
    pr = np.array([-0.2, -0.2, 0.2]) + h[:, None] * ax + 0.08 * radial
    cr = np.tile([0.2, 0.3, 0.9], (k[2], 1))
    return np.r_[p, ps, pr], np.r_[nb, d, radial], np.clip(np.r_[cb, cs, cr], 0, 1)


def surface_field(n: int = 6000, seed: int = 0, floaters: int = 0) -> Gaussians:
    """Flat opaque Gaussians on ``surface_samples`` (tangent σ 0.02, normal σ 0.002), and
    ``floaters`` faint random blobs around the object."""
    rng = np.random.default_rng(seed)
    pts, normals, colors = surface_samples(n, rng)
    quats = np.array([quat_from_rotation(_frame_from_normal(nn)) for nn in normals])
    log_scales = np.log(np.tile([0.02, 0.02, 0.002], (n, 1)))
    sh = ((colors - 0.5) / 0.28209479177387814)[:, None, :]
    g = Gaussians(pts.astype(np.float32), quats.astype(np.float32), log_scales.astype(np.float32),
                  np.full(n, 3.0, np.float32), sh.astype(np.float32))
    if floaters:
        f = Gaussians.random(floaters, sh_degree=0, seed=seed + 1, extent=1.5)
        f.opacity_logits = np.full(floaters, -1.0, np.float32)
        from core.register.merge import merge

        g = merge([g, f])
    return g


def cut(g: Gaussians, keep: np.ndarray) -> Gaussians:
    return Gaussians(g.means[keep], g.quats[keep], g.log_scales[keep], g.opacity_logits[keep], g.sh[keep])


def output_folder(out, g: Gaussians, scene):
    """``out`` as ``core train`` leaves it: gaussians.ply and config.json naming ``scene``."""
    import json

    from core.io.ply import write_ply

    out.mkdir()
    write_ply(out / "gaussians.ply", g)
    (out / "config.json").write_text(json.dumps({"scene": str(scene)}))
    return out
