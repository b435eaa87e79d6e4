"""``python -m datagen objects``: a corpus of procedural objects, each rendered from many views.

Layout of ``--out``::

    manifest.json                     config, items (seed, category, split, status), failures
    objects/<index>_<category>/
        images/<view>.png             RGBA, transparent background
        depth/<view>.exr              camera-space z in metres ("Z" channel), 0 = no surface
        masks/<view>.png              255 on the object
        transforms.json               ground-truth cameras (OpenGL axes, as the format wants)
        sparse/0/                     the same cameras as a COLMAP text model; points sample the surface
        mesh.npz                      vertices [V, 3], faces [F, 3], parts [F] (world = Blender's Z-up)
        registration.json             two blocks, their perturbations (see datagen.pairs)
        blocks/block_<b>/             each block's cameras and points in its perturbed frame (with
                                      --seen-points only the points its views see)
        item.json                     the item's seed, category, materials, lights (written last)

An object folder appears only when complete (rendered in a temporary folder, then renamed),
so a rerun skips finished objects and redoes the rest.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.cameras import Camera, pixels_in_image
from core.errors import TesseraError
from core.io.atomic import atomic_dir, atomic_write_text
from core.io.colmap import SparseModel, write_colmap
from core.io.transforms import Frame, write_transforms

from .categories import build_object, categories, held_out_categories
from .config import ObjectsConfig, config_json, worker_threads
from .manifest import Manifest, clean_temporaries
from .materials import MaterialSpec, random_materials
from .outputs import read_depth
from .pairs import Block, registration_json, split_blocks
from .runner import Outcome, Task, guarded, processes, run
from .shapes import Mesh, bounding_sphere, surface_samples
from .views import object_cameras

# independent random streams of one item: changing the number of views leaves the mesh alone
MESH, MATERIALS, CAMERAS, LIGHTS, PAIRS, POINTS = range(1, 7)
SPLIT_STREAM, CATEGORY_STREAM = 101, 102


@dataclass
class ObjectItem:
    """One planned object."""

    index: int
    name: str  # folder name, "<index>_<category>"
    category: str
    seed: int  # the item's own seed, derived from the corpus seed and index
    split: str  # "train", "val" or "test"


@dataclass
class ObjectContent:
    """Everything about one object that the seed decides (numpy only, no rendering)."""

    mesh: Mesh
    materials: list[MaterialSpec]
    cameras: list[Camera]  # [C] views
    view_names: list[str]
    lights: dict  # keyword arguments of blender.add_lights
    blocks: list[Block]  # two, or none when there are fewer than 2 views
    points: np.ndarray  # [P, 3] surface samples, world
    colors: np.ndarray  # [P, 3] uint8


def item_seed(seed: int, index: int) -> int:
    """The seed of item ``index`` of a corpus seeded ``seed``."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def split_of(cfg: ObjectsConfig, index: int) -> str:
    u = np.random.default_rng([cfg.seed, index, SPLIT_STREAM]).random()
    return "test" if u < cfg.test_fraction else "val" if u < cfg.test_fraction + cfg.val_fraction else "train"


def plan(cfg: ObjectsConfig) -> list[ObjectItem]:
    """The corpus. Requested categories cycle in the order given; by default, every category
    once per round, each round in a seeded random order (so a small corpus is still varied)."""
    banned = set(held_out_categories()) if cfg.exclude_held_out else set()
    asked = [c.strip() for c in cfg.categories.split(",") if c.strip()]
    names = [c for c in asked if c not in banned]
    if asked and not names:
        raise TesseraError("every category asked for is held out (--exclude-held-out)", cfg.categories)
    every = [c for c in categories() if c not in banned]
    items = []
    for i in range(cfg.count):
        if names:
            cat = names[i % len(names)]
        else:
            rng = np.random.default_rng([cfg.seed, i // len(every), CATEGORY_STREAM])
            order = rng.permutation(len(every))
            cat = every[order[i % len(every)]]
        items.append(ObjectItem(i, f"{i:05d}_{cat}", cat, item_seed(cfg.seed, i), split_of(cfg, i)))
    return items


def _rng(item: ObjectItem, stream: int) -> np.random.Generator:
    return np.random.default_rng([item.seed, stream])


def random_lights(rng: np.random.Generator) -> dict:
    azimuth, elevation = rng.uniform(0, 2 * math.pi), rng.uniform(math.radians(30), math.radians(75))
    toward = -np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                        math.sin(elevation)])
    sky = np.clip(np.array([0.55, 0.6, 0.7]) + rng.normal(scale=0.08, size=3), 0.2, 1.0)
    return {"sky_rgb": sky.tolist(), "sky_strength": float(rng.uniform(0.5, 1.0)),
            "sun_direction": toward.tolist(), "sun_strength": float(rng.uniform(2.0, 4.0))}


def srgb8(linear: np.ndarray) -> np.ndarray:
    """uint8 sRGB-ish colours from linear ``[..., 3]`` in [0, 1]."""
    return np.clip(255 * np.clip(linear, 0, 1) ** (1 / 2.2) + 0.5, 0, 255).astype(np.uint8)


def build_content(cfg: ObjectsConfig, item: ObjectItem) -> ObjectContent:
    """Mesh, materials, cameras, lights, blocks and surface points of ``item``."""
    mesh = build_object(item.category, _rng(item, MESH))
    centre, radius = bounding_sphere(mesh)
    materials = random_materials(_rng(item, MATERIALS), mesh.num_parts, 2 * radius)
    cams = object_cameras(centre, radius, cfg.views, cfg.resolution, cfg.resolution,
                          math.radians(cfg.fov_deg), (cfg.min_distance, cfg.max_distance),
                          math.radians(cfg.min_elevation_deg), _rng(item, CAMERAS))
    blocks = []
    if len(cams) >= 2:
        centres = np.array([c.center for c in cams])
        blocks = split_blocks(centres, _rng(item, PAIRS), math.radians(cfg.max_rotation_deg),
                              cfg.max_translation * 2 * radius, math.radians(cfg.max_block_gap_deg), centre)
        cams, blocks = without_unused_views(cams, blocks)
        if (cfg.max_block_gap_deg > 0 or cfg.seen_points) and min(len(b.views) for b in blocks) < 2:
            raise TesseraError(f"a block keeps {min(len(b.views) for b in blocks)} of {cfg.views} views beside its "
                               f"band (seen points need 2); use more --views or a smaller --max-block-gap-deg")
    points, faces = surface_samples(mesh, cfg.points, _rng(item, POINTS))
    colors = srgb8(np.array([m.mean_color for m in materials])[mesh.parts[faces]])
    return ObjectContent(mesh, materials, cams, [f"{i:04d}" for i in range(len(cams))],
                         random_lights(_rng(item, LIGHTS)), blocks, points, colors)


def without_unused_views(cams: list[Camera], blocks: list[Block]) -> tuple[list[Camera], list[Block]]:
    """The views some block uses (a partial pair's band is not rendered), blocks renumbered."""
    used = sorted(set(blocks[0].views) | set(blocks[1].views))
    if len(used) == len(cams):
        return cams, blocks
    new_index = {old: new for new, old in enumerate(used)}
    return ([cams[i] for i in used],
            [dataclasses.replace(b, views=[new_index[i] for i in b.views]) for b in blocks])


# --- worker side ---------------------------------------------------------------------------------


def render_object_task(cfg: ObjectsConfig, item: ObjectItem, threads: int) -> list[Outcome]:
    """Worker entry: render ``item`` completely, or record why not."""
    return [guarded(item.name, render_object, cfg, item, threads)]


def render_object(cfg: ObjectsConfig, item: ObjectItem, threads: int) -> None:
    content = build_content(cfg, item)
    with atomic_dir(item_dir(cfg.out, item)) as tmp:
        tmp = tmp.resolve()
        _render_views(cfg, content, item, tmp, threads)
        write_ground_truth(tmp, content, cfg.seen_points)
        atomic_write_text(tmp / "item.json", json.dumps(_item_json(cfg, item, content), indent=1))


def _render_views(cfg: ObjectsConfig, content: ObjectContent, item: ObjectItem, folder: Path,
                  threads: int) -> None:
    from . import blender

    settings = blender.RenderSettings(cfg.resolution, cfg.resolution, cfg.samples, cfg.denoise, threads,
                                      transparent=True)
    scene = blender.reset_scene()
    blender.configure(scene, settings)
    blender.add_mesh(scene, content.mesh, content.materials, item.category)
    blender.add_lights(scene, **content.lights)
    camera_obj = blender.add_camera(scene)
    for sub in ("images", "depth", "masks"):
        (folder / sub).mkdir()
    for name, cam in zip(content.view_names, content.cameras):
        blender.render_view(scene, camera_obj, cam, folder / "images" / f"{name}.png",
                            folder / "depth" / f"{name}.exr", folder / "masks" / f"{name}.png",
                            folder / ".passes")
    (folder / ".passes").rmdir()


def write_ground_truth(folder: Path, content: ObjectContent, seen_points: bool = False) -> None:
    """transforms.json, COLMAP text model, mesh, registration blocks of a rendered object."""
    images = folder / "images"
    frames = [Frame(images / f"{n}.png", c) for n, c in zip(content.view_names, content.cameras)]
    write_transforms(folder / "transforms.json", frames)
    model = SparseModel(frames, content.points, content.colors)
    write_colmap(folder / "sparse" / "0", model, images, text=True)
    np.savez_compressed(folder / "mesh.npz", vertices=content.mesh.vertices, faces=content.mesh.faces,
                        parts=content.mesh.parts)
    if not content.blocks:
        return
    atomic_write_text(folder / "registration.json",
                      json.dumps(registration_json(content.blocks, content.view_names), indent=1))
    for b, block in enumerate(content.blocks):
        sub = folder / "blocks" / f"block_{b}"
        block_frames = [Frame(frames[i].image_path, dataclasses.replace(
            frames[i].camera, cam_from_world=block.cam_from_block(frames[i].camera.cam_from_world)))
            for i in block.views]
        write_transforms(sub / "transforms.json", block_frames)
        seen = np.ones(len(content.points), bool)
        if seen_points:
            depths = [read_depth(folder / "depth" / f"{content.view_names[i]}.exr") for i in block.views]
            seen = seen_in(content.points, [content.cameras[i] for i in block.views], depths) >= 2
        pts = content.points[seen] @ block.block_from_world[:3, :3].T + block.block_from_world[:3, 3]
        write_colmap(sub / "sparse" / "0", SparseModel(block_frames, pts, content.colors[seen]), images, text=True)


def seen_in(points: np.ndarray, cams: list[Camera], depths: list[np.ndarray], tolerance: float = 0.01) -> np.ndarray:
    """``[N]`` how many of ``cams`` see each of ``points [N, 3]`` (world): inside the image and
    not behind the surface of the camera's rendered depth ``[H, W]`` (0 = no surface) by
    more than ``tolerance`` × its depth plus two pixels' footprint."""
    count = np.zeros(len(points), np.int64)
    for cam, depth in zip(cams, depths):
        idx, x, y, z = pixels_in_image(cam.K, cam.cam_from_world, points, cam.width, cam.height)
        d = depth[y, x]
        front = (d > 0) & (z <= d * (1 + tolerance) + 2 * z / cam.fx)
        count[idx[front]] += 1
    return count


def _item_json(cfg: ObjectsConfig, item: ObjectItem, content: ObjectContent) -> dict:
    centre, radius = bounding_sphere(content.mesh)
    return {"name": item.name, "index": item.index, "category": item.category, "seed": item.seed,
            "split": item.split, "views": len(content.cameras), "resolution": cfg.resolution,
            "bounding_sphere": {"center": centre.tolist(), "radius": radius},
            "materials": [m.to_json() for m in content.materials], "lights": content.lights}


# --- the command -----------------------------------------------------------------------------------


def planned_views(cfg: ObjectsConfig, item: ObjectItem) -> int:
    """The views ``item`` renders (its progress units): fewer than ``--views`` with a band,
    which only building the item's content tells (some 0.06 s an object)."""
    if not cfg.max_block_gap_deg:
        return cfg.views
    try:
        return len(build_content(cfg, item).cameras)
    except Exception:  # noqa: BLE001 - the worker records the item's failure
        return 0


def item_dir(out: Path, item: ObjectItem) -> Path:
    return Path(out) / "objects" / item.name


def is_finished(out: Path, item: ObjectItem) -> bool:
    return (item_dir(out, item) / "item.json").is_file()


def _check(cfg: ObjectsConfig) -> None:
    if cfg.count < 0 or cfg.views < 1 or cfg.resolution < 8 or cfg.samples < 1 or cfg.points < 1:
        raise TesseraError("need --count >= 0, --views >= 1, --resolution >= 8, --samples >= 1, "
                           "--points >= 1")
    if not 0 <= cfg.val_fraction + cfg.test_fraction <= 1 or min(cfg.val_fraction, cfg.test_fraction) < 0:
        raise TesseraError("--val-fraction and --test-fraction must be >= 0 and add up to at most 1")
    if not 0 < cfg.min_distance <= cfg.max_distance:
        raise TesseraError("need 0 < --min-distance <= --max-distance")


def main(cfg: ObjectsConfig, progress: bool = True) -> int:
    """Render the corpus; returns 0 when every object is done, 1 when some failed."""
    _check(cfg)
    items = plan(cfg)
    manifest = Manifest.open(Path(cfg.out), "objects", config_json(cfg))
    clean_temporaries(Path(cfg.out) / "objects")
    for it in items:
        manifest.add(it.name, index=it.index, seed=it.seed, category=it.category, split=it.split)
        if is_finished(cfg.out, it):
            manifest.mark_done(it.name)
    manifest.save()
    todo = [it for it in items if not is_finished(cfg.out, it)]
    workers = processes(cfg.workers, len(todo))
    threads = worker_threads(cfg.threads, workers)
    tasks = [Task(render_object_task, (cfg, it, threads), [it.name], planned_views(cfg, it)) for it in todo]
    print(f"datagen objects: {len(items)} objects, {len(items) - len(todo)} already done, "
          f"{len(todo)} to render", file=sys.stderr)
    run(tasks, workers, manifest.record_outcome, "view", progress)
    failures = manifest.failures()
    print(f"datagen objects: {len(manifest.done())} done, {len(failures)} failed; {manifest.path}",
          file=sys.stderr)
    return 1 if failures else 0

