"""Pinhole cameras in OpenCV axes, and the one conversion each to the other conventions.

Internal convention (see docs/conventions.md): camera axes x right, y down, z forward;
``cam_from_world [4, 4]`` maps world points to camera points; intrinsics ``K [3, 3]``
map camera points to continuous pixel coordinates whose origin is the top-left corner
of the image, so the centre of pixel (row i, column j) is at (j + 0.5, i + 0.5).

Other conventions appear only at the edges:
- OpenGL / NeRF / Blender camera axes (x right, y up, looking down -z), used by
  transforms.json and by Blender camera objects: ``opencv_from_opengl_cam``.
- Y-up worlds (glTF, some capture apps) versus Blender's Z-up world: ``zup_from_yup``.
- Blender's camera data (lens in mm, sensor size and fit, shift, pixel aspect):
  ``BlenderLens``.

numpy only: the add-on imports this inside Blender.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import TesseraError

# Camera-axis change between OpenCV (y down, z forward) and OpenGL (y up, z backward).
# It is its own inverse: opengl_from_opencv == opencv_from_opengl.
OPENCV_FROM_OPENGL_CAM = np.diag([1.0, -1.0, -1.0, 1.0])

# Rotation of +90 degrees about x: a Y-up world point (x, y, z) is (x, -z, y) Z-up.
ZUP_FROM_YUP = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)

DIST_NAMES = ("k1", "k2", "p1", "p2", "k3")  # OpenCV order of distortion coefficients


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Pinhole intrinsics ``K [3, 3]``."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def focal_from_fov(fov: float, size: float) -> float:
    """Focal length in pixels for a full field of view ``fov`` (radians) over ``size`` pixels."""
    return 0.5 * size / math.tan(0.5 * fov)


def fov_from_focal(focal: float, size: float) -> float:
    """Full field of view (radians) of ``size`` pixels at focal length ``focal`` pixels."""
    return 2.0 * math.atan(0.5 * size / focal)


@dataclass
class Camera:
    """One pinhole camera: image size, intrinsics, optional OpenCV distortion, pose."""

    width: int
    height: int
    K: np.ndarray  # [3, 3] pinhole intrinsics, pixels
    cam_from_world: np.ndarray  # [4, 4] rigid, OpenCV camera axes
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))  # [5] k1 k2 p1 p2 k3

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=np.float64)
        self.cam_from_world = np.asarray(self.cam_from_world, dtype=np.float64)
        self.dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if self.K.shape != (3, 3):
            raise ValueError(f"{self.K.shape=}, expected (3, 3)")
        if self.cam_from_world.shape != (4, 4):
            raise ValueError(f"{self.cam_from_world.shape=}, expected (4, 4)")
        if self.dist.shape != (5,):
            raise ValueError(f"{self.dist.shape=}, expected (5,)")
        if not (np.isfinite(self.K).all() and np.isfinite(self.cam_from_world).all()):
            raise TesseraError("camera has non-finite intrinsics or pose")
        if self.width <= 0 or self.height <= 0:
            raise TesseraError(f"camera has image size {self.width}x{self.height}")

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def world_from_cam(self) -> np.ndarray:
        return rigid_inverse(self.cam_from_world)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, [3]."""
        return self.world_from_cam[:3, 3]

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0))

    def scaled(self, factor: float) -> "Camera":
        """The same camera for an image resized by ``factor`` (0.5 halves width and height)."""
        w, h = round(self.width * factor), round(self.height * factor)
        S = np.diag([w / self.width, h / self.height, 1.0])
        return dataclasses.replace(self, width=w, height=h, K=S @ self.K)

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points ``[N, 3]`` to pixels ``[N, 2]`` and camera-space depth ``[N]``."""
        return project(self.K, self.cam_from_world, points_world, self.dist)

    def sees(self, points_world: np.ndarray) -> np.ndarray:
        """``[N]`` bool: the world points ``[N, 3]`` lie in front of the camera and inside its image."""
        with np.errstate(divide="ignore", invalid="ignore"):  # a point at depth 0 is not seen
            uv, z = self.project(points_world)
        return (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)


def rigid_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid (or similarity-free) transforms ``[..., 4, 4]``."""
    R, t = T[..., :3, :3], T[..., :3, 3:]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1.0
    return out


def distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply OpenCV radial-tangential distortion to normalized coordinates ``[N, 2]``."""
    k1, k2, p1, p2, k3 = dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def project(
    K: np.ndarray, cam_from_world: np.ndarray, points_world: np.ndarray, dist: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection. ``points_world [N, 3]`` → ``pixels [N, 2]``, ``depth [N]`` (camera z)."""
    points_world = np.asarray(points_world, dtype=np.float64)
    if points_world.ndim != 2 or points_world.shape[1] != 3:
        raise ValueError(f"{points_world.shape=}, expected (N, 3)")
    p_cam = points_world @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = p_cam[:, 2]
    xy = p_cam[:, :2] / z[:, None]
    if dist is not None and np.any(dist != 0):
        xy = distort(xy, dist)
    pixels = xy @ K[:2, :2].T + K[:2, 2]
    return pixels, z


def pixels_in_image(K: np.ndarray, cam_from_world: np.ndarray, points_world: np.ndarray, width: int,
                    height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The points (``[N, 3]``) a pinhole camera sees in its ``width`` × ``height`` image:
    their indices ``[M]``, integer pixel column and row ``[M]`` and depth ``[M]``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        uv, z = project(K, cam_from_world, points_world)
    x, y = np.floor(uv[:, 0]), np.floor(uv[:, 1])
    idx = np.flatnonzero((z > 1e-6) & (x >= 0) & (x < width) & (y >= 0) & (y < height))
    return idx, x[idx].astype(np.int64), y[idx].astype(np.int64), z[idx]


# --- OpenGL / NeRF / Blender camera axes -------------------------------------------------


def cam_from_world_from_opengl(world_from_cam_gl: np.ndarray) -> np.ndarray:
    """OpenCV ``cam_from_world`` from an OpenGL-axes camera-to-world matrix ``[..., 4, 4]``.

    ``world_from_cam_gl`` is what transforms.json calls ``transform_matrix`` and what a
    Blender camera object's ``matrix_world`` is (without scale).
    """
    return rigid_inverse(np.asarray(world_from_cam_gl, dtype=np.float64) @ OPENCV_FROM_OPENGL_CAM)


def opengl_from_cam_from_world(cam_from_world: np.ndarray) -> np.ndarray:
    """OpenGL-axes camera-to-world matrix (transforms.json, Blender) from OpenCV ``cam_from_world``."""
    return rigid_inverse(np.asarray(cam_from_world, dtype=np.float64)) @ OPENCV_FROM_OPENGL_CAM


# --- worlds ----------------------------------------------------------------------------------


def change_world(cam_from_world: np.ndarray, new_from_old: np.ndarray) -> np.ndarray:
    """``cam_from_world`` expressed in a new world frame: ``cam_from_old @ old_from_new``."""
    return np.asarray(cam_from_world) @ np.linalg.inv(new_from_old)


def zup_from_yup() -> np.ndarray:
    """Transform from a Y-up world (glTF, OpenGL apps) to Blender's Z-up world, [4, 4]."""
    return ZUP_FROM_YUP.copy()


# --- Blender camera data ----------------------------------------------------------------------


@dataclass
class BlenderLens:
    """The camera data fields of a Blender camera (``bpy.types.Camera``) plus pixel aspect.

    Blender's view plane (``BKE_camera_params_compute_viewplane``): the fitted sensor
    dimension spans the fitted image dimension; shift is in units of that dimension;
    pixel aspect ``ycor = pixel_aspect_y / pixel_aspect_x`` stretches rows.
    """

    lens: float  # focal length, mm
    sensor_width: float  # mm
    sensor_height: float  # mm
    sensor_fit: str  # "HORIZONTAL" or "VERTICAL"
    shift_x: float
    shift_y: float
    pixel_aspect_x: float = 1.0
    pixel_aspect_y: float = 1.0


def blender_lens_from_intrinsics(K: np.ndarray, width: int, height: int, sensor: float = 36.0) -> BlenderLens:
    """Blender camera data reproducing pinhole ``K`` at ``width`` x ``height`` pixels.

    The sensor is fitted to the larger image dimension (what AUTO would choose), with
    ``sensor`` mm on that side. fx != fy is expressed by pixel aspect (Blender allows
    values >= 1 only, so the smaller one is 1).
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    ycor = fx / fy
    aspx, aspy = (1.0, ycor) if ycor >= 1 else (1.0 / ycor, 1.0)
    horizontal = width >= height
    if horizontal:
        viewfac, lens = width, fx * sensor / width
    else:
        viewfac, lens = ycor * height, fx * sensor / (ycor * height)
    shift_x = (0.5 * width - cx) / viewfac
    shift_y = (cy - 0.5 * height) * ycor / viewfac
    return BlenderLens(
        lens=float(lens),
        sensor_width=sensor,
        sensor_height=sensor,
        sensor_fit="HORIZONTAL" if horizontal else "VERTICAL",
        shift_x=float(shift_x),
        shift_y=float(shift_y),
        pixel_aspect_x=float(aspx),
        pixel_aspect_y=float(aspy),
    )


def intrinsics_from_blender_lens(lens: BlenderLens, width: int, height: int) -> np.ndarray:
    """Pinhole ``K [3, 3]`` of a Blender camera rendered at ``width`` x ``height`` pixels."""
    ycor = lens.pixel_aspect_y / lens.pixel_aspect_x
    # AUTO fits the larger (aspect-corrected) dimension and always uses sensor_width.
    sensor = lens.sensor_height if lens.sensor_fit == "VERTICAL" else lens.sensor_width
    fit = lens.sensor_fit
    if fit == "AUTO":
        fit = "HORIZONTAL" if lens.pixel_aspect_x * width >= lens.pixel_aspect_y * height else "VERTICAL"
    if fit == "HORIZONTAL":
        viewfac = width
    elif fit == "VERTICAL":
        viewfac = ycor * height
    else:
        raise TesseraError(f"unknown Blender sensor fit {lens.sensor_fit!r}")
    fx = lens.lens / sensor * viewfac
    fy = fx / ycor
    cx = 0.5 * width - lens.shift_x * viewfac
    cy = 0.5 * height + lens.shift_y * viewfac / ycor
    return intrinsics(fx, fy, cx, cy)
