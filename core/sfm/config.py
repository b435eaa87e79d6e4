"""Settings of ``python -m core sfm``: one dataclass, from which the command line is generated."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

from ..config import field


class Method(enum.Enum):
    """Mapping backend."""

    INCREMENTAL = "incremental"  # COLMAP's incremental mapper
    GLOBAL = "global"  # GLOMAP's global mapper (rotation averaging + global positioning)
    HIERARCHICAL = "hierarchical"  # COLMAP's hierarchical mapper (its clusters, merged)
    ADAPTIVE = "adaptive"  # AdaSfM: guidance, clusters mapped in parallel, aligned and merged

    def __str__(self) -> str:  # argparse shows choices by str()
        return self.value

    @property
    def description(self) -> str:
        """One line for menus (the add-on's method list)."""
        return {Method.INCREMENTAL: "COLMAP's incremental mapper",
                Method.GLOBAL: "GLOMAP's global mapper (rotation averaging, global positioning)",
                Method.HIERARCHICAL: "COLMAP's hierarchical mapper (clusters mapped and merged)",
                Method.ADAPTIVE: "Divide and conquer guided by global SfM (AdaSfM)"}[self]


class Guide(enum.Enum):
    """Adaptive's coarse global frame, against which the clusters are placed and checked."""

    AUTO = "auto"  # the global mapper with the priors when there are any, else none
    GLOBAL = "global"  # the global mapper, with or without priors
    NONE = "none"  # clusters chained through their overlapping images only

    def __str__(self) -> str:
        return self.value


class Priors:
    """What ``--priors`` names: nothing, the photos' EXIF GPS (``exif``), or a JSON file
    ``{image_name: [x, y, z]}`` (any other text is its path)."""

    __slots__ = ("exif", "file")

    def __init__(self, exif: bool = False, file: Path | None = None):
        if exif and file is not None:
            raise ValueError("priors come from EXIF or from a file, not both")
        self.exif, self.file = exif, None if file is None else Path(file)

    @classmethod
    def parse(cls, text: "str | Path | Priors") -> "Priors":
        """``''`` → none, ``'exif'`` → EXIF GPS, else a file path."""
        if isinstance(text, Priors):
            return text
        text = str(text)
        return cls() if not text else cls(exif=True) if text == "exif" else cls(file=Path(text))

    def __bool__(self) -> bool:
        return self.exif or self.file is not None

    def __eq__(self, other) -> bool:
        return isinstance(other, Priors) and (self.exif, self.file) == (other.exif, other.file)

    def __hash__(self) -> int:
        return hash((self.exif, self.file))

    def __str__(self) -> str:  # the option's text (a file named exif is ./exif)
        if self.exif or self.file is None:
            return "exif" if self.exif else ""
        return f"./{self.file}" if str(self.file) == "exif" else str(self.file)

    def __repr__(self) -> str:
        return f"Priors.parse({str(self)!r})"

    def to_json(self) -> str:
        return str(self)


@dataclass
class SfmConfig:
    """Structure from motion on a folder of photos, written as a scene folder."""

    images: Path = field(help="folder of input photos (PNG/JPEG), searched recursively")
    out: Path = field(help="output scene folder (images/, sparse/0, transforms.json, report.json)")
    method: Method = field(Method.ADAPTIVE, help="mapping backend")
    priors: Priors = field(Priors(), help="position priors: a JSON file {image_name: [x, y, z]} or 'exif' "
                           "(the photos' GPS)")
    prior_sigma: float = field(3.0, help="standard deviation of the position priors (their units, metres for GPS) "
                               "in the final bundle adjustment; 0: priors only choose pairs and the frame", ge=0)
    workers: int = field(1, help="processes mapping clusters in parallel (adaptive, hierarchical)", ge=1)
    threads: int = field(-1, help="threads per COLMAP stage (-1: all cores)", ge=-1)
    max_image_size: int = field(1600, help="images are downscaled to this larger side for features", ge=32)
    max_features: int = field(8192, help="SIFT features per image at most", ge=64)
    camera_model: str = field("SIMPLE_RADIAL", help="COLMAP camera model to estimate")
    single_camera: bool = field(True, help="all photos share one camera (same intrinsics)")
    exhaustive_max: int = field(50, help="match every pair up to this many images; above, neighbours only", ge=0)
    knn: int = field(12, help="pairs with each image's nearest neighbours by prior position", ge=0)
    retrieval: int = field(15, help="pairs with each image's most similar images by appearance (VLAD of its "
                           "SIFT features, re-ranked by the coverage of their matches; large sets, with or "
                           "without priors; 0: off)", ge=0)
    sequential: int = field(4, help="pairs with this many next images in file order (large sets)", ge=0)
    max_pair_distance: float = field(0.0, help="drop pairs farther apart (prior positions, metres; 0: auto)", ge=0)
    min_inliers: int = field(15, help="verified matches for a pair to count", ge=1)
    cluster_size: int = field(40, help="adaptive: largest cluster before overlap", ge=3)
    overlap: float = field(0.3, help="adaptive: overlap images added per cluster, fraction of its size", ge=0, le=1)
    guidance: Guide = field(Guide.AUTO, help="adaptive: the global frame the clusters are placed in: the global "
                            "mapper's (with the priors when given), or none (clusters chained through their "
                            "overlaps); auto: global with priors, none without (without priors the global "
                            "mapper must map every photo, which costs as much as the incremental mapper)")
    guidance_max: int = field(60, help="adaptive: the global mapper's guidance uses at most this many images, "
                              "spread over the capture (0: all)", ge=0)
    min_registered: float = field(0.0, help="exit with status 2 when fewer than this fraction of the photos is "
                                  "registered (the scene is still written; a warning below 0.9 either way)",
                                  ge=0, le=1)
    single_max: int = field(100, help="adaptive: up to this many photos, one incremental model (clusters and "
                            "guidance cost more than they save on small sets)", ge=0)
    covisible: int = field(0, help="adaptive: after the merge, match each image with up to this many images "
                           "its recovered view overlaps but that were not matched (0: off)", ge=0)
    undistort: bool = field(True, help="write undistorted PINHOLE images (else the photos and model as is)")
    seed: int = field(0, help="random seed of the mappers and RANSAC")
    progress_json: bool = field(False, help="print one JSON progress record per stage on stdout (the add-on's "
                                "progress bar); the summary line still ends the output")
    verbose: bool = field(False, help="show COLMAP's log on stderr as well (it is always written to OUT/logs)")
    rank_timeout_s: float = field(7200.0, help="under torchrun: how long a rank waits for the others, seconds", gt=0)

    def __post_init__(self):
        self.priors = Priors.parse(self.priors)  # callers may give the option's text
