"""Triangle meshes in numpy and the primitives the procedural objects are built from.

A ``Mesh`` is plain arrays so that geometry is deterministic, testable without Blender
and reusable for ground truth (surface samples for COLMAP points, depth checks).
World units are metres; Blender's world is Z-up, so objects stand on z = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class Mesh:
    """A triangle mesh whose faces carry a material slot."""

    vertices: np.ndarray  # [V, 3] float64, metres
    faces: np.ndarray  # [F, 3] int64 vertex indices
    parts: np.ndarray  # [F] int64 material slot of each face

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        self.parts = np.asarray(self.parts, dtype=np.int64).reshape(-1)
        if self.parts.shape[0] != self.faces.shape[0]:
            raise ValueError(f"{self.parts.shape=}, expected ({self.faces.shape[0]},)")

    @property
    def num_parts(self) -> int:
        return int(self.parts.max()) + 1 if len(self.parts) else 0


def merge(*meshes: Mesh) -> Mesh:
    """One mesh holding all of ``meshes`` (vertex indices offset, slots kept)."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]),
        np.concatenate([m.parts for m in meshes]),
    )


def moved(mesh: Mesh, R: np.ndarray | None = None, t=(0.0, 0.0, 0.0), scale=1.0) -> Mesh:
    """``mesh`` scaled (scalar or [3]), then rotated by ``R [3, 3]``, then translated by ``t``."""
    v = mesh.vertices * np.asarray(scale, dtype=np.float64)
    if R is not None:
        v = v @ np.asarray(R).T
    return Mesh(v + np.asarray(t, dtype=np.float64), mesh.faces, mesh.parts)


def with_part(mesh: Mesh, part: int) -> Mesh:
    return Mesh(mesh.vertices, mesh.faces, np.full(len(mesh.faces), part))


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation ``[3, 3]`` taking direction ``a`` to direction ``b``."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-9:  # opposite: half a turn about any axis orthogonal to a
        axis = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


# --- primitives --------------------------------------------------------------------------------


def box(size, center=(0.0, 0.0, 0.0), part: int = 0) -> Mesh:
    """Axis-aligned box of ``size (sx, sy, sz)`` centred at ``center``."""
    corners = np.array([[x, y, z] for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    faces = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    return Mesh(corners * np.asarray(size) + np.asarray(center), faces, np.full(12, part))


def lathe(profile, segments: int = 32, part: int = 0, cap_bottom: bool = False,
          cap_top: bool = False) -> Mesh:
    """Surface of revolution about z of a profile ``[M, 2]`` of (radius, z), bottom to top."""
    profile = np.asarray(profile, dtype=np.float64)
    theta = 2 * np.pi * np.arange(segments) / segments
    r, z = profile[:, 0:1], profile[:, 1:2]
    rings = np.stack([r * np.cos(theta), r * np.sin(theta), np.broadcast_to(z, (len(profile), segments))], -1)
    verts = rings.reshape(-1, 3)
    j, k = np.meshgrid(np.arange(len(profile) - 1), np.arange(segments), indexing="ij")
    a = j * segments + k
    b = j * segments + (k + 1) % segments
    c, d = b + segments, a + segments
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    caps = []
    for flag, ring, flip in ((cap_bottom, 0, True), (cap_top, len(profile) - 1, False)):
        if flag and profile[ring, 0] > 0:
            centre = len(verts) + len(caps)
            caps.append([0.0, 0.0, profile[ring, 1]])
            ks = np.arange(segments)
            tri = np.stack([np.full(segments, centre), ring * segments + ks,
                            ring * segments + (ks + 1) % segments], -1)
            faces = np.concatenate([faces, tri[:, [0, 2, 1]] if flip else tri])
    if caps:
        verts = np.concatenate([verts, np.array(caps)])
    return Mesh(verts, faces, np.full(len(faces), part))


def cylinder(radius: float, height: float, z0: float = 0.0, segments: int = 32, part: int = 0,
             radius_top: float | None = None) -> Mesh:
    """Closed (truncated-cone) cylinder standing on ``z0``."""
    rt = radius if radius_top is None else radius_top
    return lathe([[radius, z0], [rt, z0 + height]], segments, part, cap_bottom=True, cap_top=True)


def sphere(radius: float, center=(0.0, 0.0, 0.0), rings: int = 12, segments: int = 24,
           part: int = 0, squash: float = 1.0) -> Mesh:
    """UV sphere (``squash`` scales its height)."""
    phi = np.linspace(0, np.pi, rings + 1)
    profile = np.stack([radius * np.sin(phi), -radius * squash * np.cos(phi)], -1)
    return moved(lathe(profile, segments, part), t=center)


def tube(p0, p1, radius: float, segments: int = 12, part: int = 0) -> Mesh:
    """Closed cylinder of ``radius`` from point ``p0`` to point ``p1``."""
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    d = p1 - p0
    R = rotation_between(np.array([0.0, 0.0, 1.0]), d)
    return moved(cylinder(radius, float(np.linalg.norm(d)), segments=segments, part=part), R, p0)


def torus(major: float, minor: float, arc: float = 2 * np.pi, major_segments: int = 24,
          minor_segments: int = 10, part: int = 0) -> Mesh:
    """Torus (or an open arc of one) in the xz-plane around the origin, from angle 0 to ``arc``."""
    closed = arc >= 2 * np.pi - 1e-9
    n = major_segments if closed else major_segments + 1
    u = arc * np.arange(n) / major_segments
    w = 2 * np.pi * np.arange(minor_segments) / minor_segments
    uu, ww = np.meshgrid(u, w, indexing="ij")
    rad = major + minor * np.cos(ww)
    verts = np.stack([rad * np.cos(uu), minor * np.sin(ww), rad * np.sin(uu)], -1).reshape(-1, 3)
    i, k = np.meshgrid(np.arange(major_segments if closed else n - 1), np.arange(minor_segments),
                       indexing="ij")
    a = i * minor_segments + k
    b = i * minor_segments + (k + 1) % minor_segments
    c = ((i + 1) % n) * minor_segments + (k + 1) % minor_segments
    d = ((i + 1) % n) * minor_segments + k
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return Mesh(verts, faces, np.full(len(faces), part))


def prism(polygon, depth: float, part: int = 0) -> Mesh:
    """A convex ``polygon [M, 2]`` in the xz-plane extruded along y over ``[-depth/2, depth/2]``."""
    poly = np.asarray(polygon, dtype=np.float64)
    m = len(poly)
    front = np.stack([poly[:, 0], np.full(m, -depth / 2), poly[:, 1]], -1)
    back = front + [0.0, depth, 0.0]
    ks = np.arange(m)
    sides = [np.stack([ks, (ks + 1) % m, m + (ks + 1) % m], -1), np.stack([ks, m + (ks + 1) % m, m + ks], -1)]
    fan = np.stack([np.zeros(m - 2, int), np.arange(1, m - 1), np.arange(2, m)], -1)
    faces = np.concatenate(sides + [fan, fan[:, [0, 2, 1]] + m])
    return Mesh(np.concatenate([front, back]), faces, np.full(len(faces), part))


# --- measures ----------------------------------------------------------------------------------


def face_areas(mesh: Mesh) -> np.ndarray:
    """Area of each face, [F]."""
    a, b, c = (mesh.vertices[mesh.faces[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def surface_samples(mesh: Mesh, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniformly distributed over the surface ``[n, 3]`` and their faces ``[n]``."""
    areas = face_areas(mesh)
    face = rng.choice(len(areas), size=n, p=areas / areas.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    a, b, c = (mesh.vertices[mesh.faces[face, i]] for i in range(3))
    return a + u[:, None] * (b - a) + v[:, None] * (c - a), face


def bounding_sphere(mesh: Mesh) -> tuple[np.ndarray, float]:
    """Centre ``[3]`` (of the bounding box) and radius enclosing every vertex."""
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    centre = 0.5 * (lo + hi)
    return centre, float(np.linalg.norm(mesh.vertices - centre, axis=1).max())


def standing(mesh: Mesh) -> Mesh:
    """``mesh`` moved so that its bounding box is centred on the z axis and rests on z = 0."""
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    return moved(mesh, t=(-0.5 * (lo[0] + hi[0]), -0.5 * (lo[1] + hi[1]), -lo[2]))
