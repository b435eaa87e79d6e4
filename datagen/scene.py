"""``python -m datagen scene``: a procedural town from an aerial survey or a street-level drive.

Layout of ``--out``::

    manifest.json           config, every image with its status, failures
    images/<i>.jpg|png      colour; JPEGs carry the (noisy) position prior as EXIF GPS tags
    depth/<i>.exr           camera-space z in metres ("Z" channel), 0 = sky
    transforms.json         ground-truth cameras in the local metric frame (x east, y north, z up)
    sparse/0/               the same cameras as a COLMAP text model; points sample the town
    priors.json             noisy GPS-like positions (and rotations), kept apart from the truth
    town.npz                the town mesh: vertices [V, 3], faces [F, 3], parts [F]

Each image is rendered into a temporary folder and moved into place (depth first, the
image last), so a rerun renders only the missing images. The ground-truth files and
priors are rewritten at the end of every run for the images that exist.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.cameras import Camera
from core.errors import TesseraError
from core.io.atomic import atomic_write_text
from core.io.colmap import SparseModel, write_colmap
from core.io.transforms import Frame, write_transforms

from .config import ImageFormat, Layout, SceneConfig, config_json, worker_threads
from .gps import GeoOrigin, exif_gps, latlonalt_from_local
from .manifest import Manifest, clean_temporaries
from .objects import srgb8
from .runner import Outcome, Task, guarded, processes, run
from .town import Town, build_town, town_points
from .trajectory import aerial_cameras, street_cameras

TOWN, CAMERAS, PRIORS, POINTS = range(1, 5)
EYE_HEIGHT = 1.7  # street cameras, metres above the road


@dataclass
class SceneImage:
    """One planned image: its true camera and its priors."""

    index: int
    name: str  # file stem
    camera: Camera  # ground truth, world = local metric frame
    prior_position: np.ndarray  # [3] noisy camera centre, local metres
    prior_latlonalt: np.ndarray  # [3] the same in degrees, degrees, metres
    prior_rotation: np.ndarray | None  # [3, 3] noisy cam_from_world rotation, or None


def _rng(cfg: SceneConfig, stream: int) -> np.random.Generator:
    return np.random.default_rng([cfg.seed, stream])


def image_height(cfg: SceneConfig) -> int:
    return max(1, round(cfg.resolution * 3 / 4))


def town_of(cfg: SceneConfig) -> Town:
    """The town of ``cfg.seed`` (the same in every process)."""
    return build_town(cfg.blocks, _rng(cfg, TOWN))


def true_cameras(cfg: SceneConfig, town: Town) -> list[Camera]:
    rng, w, h, fov = _rng(cfg, CAMERAS), cfg.resolution, image_height(cfg), math.radians(cfg.fov_deg)
    if cfg.layout == Layout.AERIAL:
        return aerial_cameras(cfg.images, town.half_size, cfg.altitude, math.radians(cfg.oblique_deg),
                              w, h, fov, rng)
    return street_cameras(cfg.images, town.roads, EYE_HEIGHT, w, h, fov, rng)


def plan(cfg: SceneConfig, town: Town) -> list[SceneImage]:
    """Ground truth and priors of every image (priors drawn from their own seeded stream)."""
    rng = _rng(cfg, PRIORS)
    sigma = np.array([cfg.gps_sigma, cfg.gps_sigma, sigma_z(cfg)])
    origin = GeoOrigin(cfg.origin_lat, cfg.origin_lon, cfg.origin_alt)
    images = []
    for i, cam in enumerate(true_cameras(cfg, town)):
        position = cam.center + rng.normal(size=3) * sigma
        rotation = None
        if cfg.rotation_sigma_deg > 0:
            noise = rotation_from_vector(rng.normal(scale=math.radians(cfg.rotation_sigma_deg), size=3))
            rotation = noise @ cam.cam_from_world[:3, :3]
        lla = latlonalt_from_local(position, origin)[0]
        images.append(SceneImage(i, f"{i:05d}", cam, position, lla, rotation))
    return images


def rotation_from_vector(v: np.ndarray) -> np.ndarray:
    """The rotation ``[3, 3]`` about axis ``v / |v|`` by ``|v|`` radians (Rodrigues)."""
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = np.asarray(v) / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def sigma_z(cfg: SceneConfig) -> float:
    return 1.5 * cfg.gps_sigma if cfg.gps_sigma_z is None else cfg.gps_sigma_z


def image_path(cfg: SceneConfig, name: str) -> Path:
    return Path(cfg.out) / "images" / f"{name}.{'jpg' if cfg.image_format == ImageFormat.JPEG else 'png'}"


def depth_path(cfg: SceneConfig, name: str) -> Path:
    return Path(cfg.out) / "depth" / f"{name}.exr"


def is_finished(cfg: SceneConfig, name: str) -> bool:
    return image_path(cfg, name).is_file() and depth_path(cfg, name).is_file()


# --- worker side -------------------------------------------------------------------------------------

_WORKER_SCENE: dict = {}  # one built town per worker process, reused by its tasks


def _town_scene(cfg: SceneConfig, threads: int):
    """The bpy scene of the town (built once per process) and its camera object."""
    from . import blender

    key = (cfg.seed, cfg.blocks, cfg.resolution, cfg.samples, cfg.denoise, threads)
    if _WORKER_SCENE.get("key") != key:
        town = town_of(cfg)
        scene = blender.reset_scene()
        settings = blender.RenderSettings(cfg.resolution, image_height(cfg), cfg.samples, cfg.denoise,
                                          threads, transparent=False, persistent=True)
        blender.configure(scene, settings)
        blender.add_mesh(scene, town.mesh, town.materials, "town")
        blender.add_lights(scene, (0.45, 0.6, 0.85), 0.6, (0.4, 0.25, -0.8), 2.5)
        _WORKER_SCENE.update(key=key, scene=scene, camera=blender.add_camera(scene))
    return _WORKER_SCENE["scene"], _WORKER_SCENE["camera"]


def render_images_task(cfg: SceneConfig, images: list[SceneImage], threads: int) -> list[Outcome]:
    """Worker entry: render a chunk of images, each on its own (one failure does not stop the rest)."""
    return [guarded(im.name, render_image, cfg, im, threads) for im in images]


def render_image(cfg: SceneConfig, im: SceneImage, threads: int) -> None:
    from . import blender
    from .outputs import write_jpeg

    scene, camera_obj = _town_scene(cfg, threads)
    final_image, final_depth = image_path(cfg, im.name), depth_path(cfg, im.name)
    tmp = Path(tempfile.mkdtemp(prefix=f".{im.name}.", suffix=".tmp", dir=cfg.out))
    try:
        png, depth = tmp / f"{im.name}.png", tmp / f"{im.name}.exr"
        blender.render_view(scene, camera_obj, im.camera, png, depth, None, tmp / "passes")
        color = png
        if cfg.image_format == ImageFormat.JPEG:
            color = tmp / f"{im.name}.jpg"
            lat, lon, alt = im.prior_latlonalt
            write_jpeg(png, color, exif_gps(lat, lon, alt, cfg.gps_sigma))
        os.replace(depth, final_depth)
        os.replace(color, final_image)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --- the command -------------------------------------------------------------------------------------


def _check(cfg: SceneConfig) -> None:
    if cfg.images < 1 or cfg.resolution < 8 or cfg.samples < 1 or cfg.blocks < 1 or cfg.points < 1:
        raise TesseraError("need --images >= 1, --resolution >= 8, --samples >= 1, --blocks >= 1, "
                           "--points >= 1")
    if cfg.gps_sigma < 0 or sigma_z(cfg) < 0 or cfg.rotation_sigma_deg < 0:
        raise TesseraError("prior noise (--gps-sigma, --gps-sigma-z, --rotation-sigma-deg) must be >= 0")
    if cfg.layout == Layout.AERIAL and cfg.altitude <= 0:
        raise TesseraError("--altitude must be > 0")


def main(cfg: SceneConfig, progress: bool = True) -> int:
    """Render the dataset; returns 0 when every image is done, 1 when some failed."""
    _check(cfg)
    out = Path(cfg.out)
    manifest = Manifest.open(out, "scene", config_json(cfg))
    clean_temporaries(out)
    town = town_of(cfg)
    images = plan(cfg, town)
    for sub in ("images", "depth"):
        try:
            (out / sub).mkdir(exist_ok=True)
        except OSError as e:
            raise TesseraError(f"cannot create a folder: {e.strerror}", out / sub) from None
    for im in images:
        manifest.add(im.name, index=im.index)
        if is_finished(cfg, im.name):
            manifest.mark_done(im.name)
    manifest.save()
    todo = [im for im in images if not is_finished(cfg, im.name)]
    chunk = max(1, min(16, math.ceil(len(todo) / max(1, 4 * cfg.workers))))
    chunks = [todo[i:i + chunk] for i in range(0, len(todo), chunk)]
    workers = processes(cfg.workers, len(chunks))
    threads = worker_threads(cfg.threads, workers)
    tasks = [Task(render_images_task, (cfg, c, threads), [im.name for im in c], len(c)) for c in chunks]
    print(f"datagen scene: {len(images)} images, {len(images) - len(todo)} already done, "
          f"{len(todo)} to render", file=sys.stderr)
    run(tasks, workers, manifest.record_outcome, "image", progress)
    write_ground_truth(cfg, town, [im for im in images if is_finished(cfg, im.name)])
    failures = manifest.failures()
    print(f"datagen scene: {len(manifest.done())} done, {len(failures)} failed; {manifest.path}",
          file=sys.stderr)
    return 1 if failures else 0


def write_ground_truth(cfg: SceneConfig, town: Town, done: list[SceneImage]) -> None:
    """transforms.json, sparse/0 (truth), priors.json and town.npz for the rendered images."""
    out = Path(cfg.out).resolve()
    mesh = town.mesh
    np.savez_compressed(out / "town.npz", vertices=mesh.vertices, faces=mesh.faces, parts=mesh.parts)
    if not done:
        return
    frames = [Frame(image_path(cfg, im.name).resolve(), im.camera) for im in done]
    write_transforms(out / "transforms.json", frames)
    points, faces = town_points(town, cfg.points, _rng(cfg, POINTS))
    colors = srgb8(np.array([m.mean_color for m in town.materials])[town.mesh.parts[faces]])
    write_colmap(out / "sparse" / "0", SparseModel(frames, points, colors), out / "images", text=True)
    atomic_write_text(out / "priors.json", json.dumps(priors_json(cfg, done, out), indent=1))


def priors_json(cfg: SceneConfig, done: list[SceneImage], out: Path) -> dict:
    entries = []
    for im in done:
        e = {"file_path": os.path.relpath(image_path(cfg, im.name).resolve(), out).replace(os.sep, "/"),
             "position": im.prior_position.tolist(),
             "lat": float(im.prior_latlonalt[0]), "lon": float(im.prior_latlonalt[1]),
             "alt": float(im.prior_latlonalt[2])}
        if im.prior_rotation is not None:
            e["rotation_cam_from_world"] = im.prior_rotation.tolist()
        entries.append(e)
    return {
        "meaning": "noisy priors, not ground truth (that is transforms.json and sparse/0): 'position' is the "
                   "camera centre in the local frame plus Gaussian noise; 'lat'/'lon'/'alt' the same point "
                   "(WGS84, local tangent plane at 'origin'); 'rotation_cam_from_world' (OpenCV axes) "
                   "the true rotation times a random rotation",
        "frame": "local metric frame = the world of transforms.json: x east, y north, z up, metres",
        "origin": {"lat": cfg.origin_lat, "lon": cfg.origin_lon, "alt": cfg.origin_alt},
        "position_sigma": [cfg.gps_sigma, cfg.gps_sigma, sigma_z(cfg)],
        "rotation_sigma_deg": cfg.rotation_sigma_deg if cfg.rotation_sigma_deg > 0 else None,
        "frames": entries,
    }
