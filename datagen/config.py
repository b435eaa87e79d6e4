"""One dataclass per command; the command line is generated from them (``core.config``)."""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass
from pathlib import Path

from core.config import field


class Layout(enum.StrEnum):
    """Which trajectory a scene-scale dataset flies or drives."""

    AERIAL = "aerial"  # lawnmower survey over the town, nadir and oblique
    STREET = "street"  # a drive along the town's streets at eye height


class ImageFormat(enum.StrEnum):
    JPEG = "jpeg"  # with EXIF GPS tags holding the position prior
    PNG = "png"


@dataclass(kw_only=True)
class RenderJob:
    """How a rendering command renders (Cycles on the CPU): the options both datasets share."""

    workers: int = field(1, help="render worker processes")
    samples: int = field(32, help="Cycles samples per pixel")
    denoise: bool = field(True, help="denoise renders (OpenImageDenoise)")
    threads: int = field(0, help="CPU threads per worker (0: cores / workers)")


@dataclass(kw_only=True)
class ObjectsConfig(RenderJob):
    """``python -m datagen objects``: a corpus of procedural objects with registration pairs."""

    out: Path = field(help="output folder of the corpus")
    count: int = field(30, help="number of objects")
    views: int = field(120, help="views per object")
    resolution: int = field(800, help="image width and height, pixels")
    seed: int = field(0, help="corpus seed: same seed, same objects, cameras and splits")
    categories: str = field("", help="comma-separated categories to cycle through (default: all)")
    exclude_held_out: bool = field(False, help="leave out the registration benchmark's held-out categories "
                                   "(a training corpus for core register-train --corpus)")
    fov_deg: float = field(45.0, help="horizontal field of view, degrees")
    min_distance: float = field(1.2, help="closest view, in multiples of the distance that fits the object")
    max_distance: float = field(1.8, help="farthest view, in multiples of the distance that fits the object")
    min_elevation_deg: float = field(-20.0, help="lowest view elevation above the object's centre, degrees")
    points: int = field(5000, help="mesh surface samples in the COLMAP model")
    max_rotation_deg: float = field(180.0, help="largest block rotation of a registration pair (180: any)")
    max_translation: float = field(0.5, help="largest block translation, in object diameters")
    max_block_gap_deg: float = field(0.0, help="partial pairs: each pair leaves out the views within a band "
                                     "between its blocks (not rendered), the band's width drawn in [0, this] degrees (0: none); an "
                                     "object whose block keeps fewer than 2 views is refused",
                                     ge=0.0, le=180.0)
    seen_points: bool = field(False, help="each block's sparse points are only the surface samples in front "
                              "of the rendered depth of at least 2 of its views, as SfM of the block alone would "
                              "give (default: every sample, seen or not)")
    val_fraction: float = field(0.1, help="fraction of objects in the val split")
    test_fraction: float = field(0.1, help="fraction of objects in the test split")


@dataclass
class MeshesConfig:
    """``python -m datagen meshes``: object meshes only (numpy, no rendering), for training."""

    out: Path = field(help="output folder: one <index>_<category>.npz per mesh")
    count: int = field(400, help="number of meshes", ge=1)
    seed: int = field(0, help="seed: same seed, same meshes")
    held_out: bool = field(False, help="include the held-out categories (the benchmark's; default: excluded)")


@dataclass(kw_only=True)
class SceneConfig(RenderJob):
    """``python -m datagen scene``: a procedural town seen from the air or the street, with GPS priors."""

    out: Path = field(help="output folder of the dataset")
    layout: Layout = field(Layout.AERIAL, help="trajectory: aerial survey or street-level drive")
    images: int = field(200, help="number of images")
    resolution: int = field(800, help="image width, pixels (height is 3/4 of it)")
    seed: int = field(0, help="seed: same seed, same town, cameras and priors")
    gps_sigma: float = field(3.0, help="horizontal position-prior noise (standard deviation), metres")
    gps_sigma_z: float | None = field(None, help="vertical prior noise, metres (default 1.5 x gps-sigma)")
    rotation_sigma_deg: float = field(0.0, help="rotation-prior noise, degrees (0: no rotation prior)")
    blocks: int = field(3, help="the town is a grid of blocks x blocks city blocks")
    altitude: float = field(60.0, help="aerial flight height above the ground, metres")
    oblique_deg: float = field(35.0, help="tilt of aerial oblique views away from nadir, degrees")
    fov_deg: float = field(65.0, help="horizontal field of view, degrees")
    image_format: ImageFormat = field(ImageFormat.JPEG, help="image files: jpeg (with EXIF GPS) or png")
    points: int = field(20000, help="scene surface samples in the ground-truth COLMAP model")
    origin_lat: float = field(47.3769, help="latitude of the local frame's origin, degrees")
    origin_lon: float = field(8.5417, help="longitude of the local frame's origin, degrees")
    origin_alt: float = field(408.0, help="altitude of the local frame's origin, metres")


# fields that may change between runs into the same folder without changing any item
RUN_ONLY_FIELDS = ("out", "count", "workers", "threads")
# options added after datasets were made: a manifest without one was made as with this value
ADDED_LATER = {"exclude_held_out": False, "max_block_gap_deg": 0.0, "seen_points": False}


def config_json(cfg) -> dict:
    """``cfg`` as plain JSON values (paths and enums as strings)."""
    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        out[f.name] = str(v) if isinstance(v, (Path, enum.Enum)) else v
    return out


def worker_threads(requested: int, workers: int) -> int:
    """CPU threads each of ``workers`` render processes may use."""
    import os

    if requested > 0:
        return requested
    return max(1, (os.cpu_count() or 1) // max(workers, 1))
