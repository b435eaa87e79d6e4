"""``python -m core register --source A --target B``: ``target_from_source`` of two fields.

A and B are Gaussians files (.ply/.splat) or trained output folders (their cameras then
help the cleaning, see ``field``, and their photos choose between the pose, its
half-turns and its turns about an axis of revolution, see ``photometric``). Writes, with ``--out``, ``registration.json`` (the 4×4
``target_from_source``, method, overlap, fitness, timings) and with ``--apply`` also
``source_in_target.ply`` (every Gaussian of A moved into B's frame, SH rotated) and
``merged.ply`` (that and B). A registration that does not find enough agreeing structure
raises ``RegistrationFailed`` (exit 2) and writes nothing: no transform is reported as a
success unless the two fields overlap after it.
"""

from __future__ import annotations

import enum
import json
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING
from pathlib import Path

import numpy as np

from ..config import field
from ..errors import TesseraError

if TYPE_CHECKING:
    from .field import Field


class Method(str, enum.Enum):
    FPFH = "fpfh"  # FPFH + RANSAC + ICP (classical)
    LEARNED = "learned"  # attention over the two fields' points (core/register/learned.py), then ICP

    def __str__(self) -> str:
        return self.value


class RegistrationFailed(TesseraError):
    """The fields could not be put in one frame (no overlap, too little structure)."""


@dataclass
class RegisterConfig:
    """Registering a source field to a target field."""

    source: Path = field(help="source field: gaussians.ply / .splat, or a trained output folder")
    target: Path = field(help="target field (same kinds): the frame the result is in")
    out: Path | None = field(None, "output folder for registration.json (and --apply's fields)")
    method: Method = field(Method.FPFH, "registration method")
    scale: bool = field(False, "estimate a similarity (fields from separate SfM runs)")
    apply: bool = field(False, "also write source_in_target.ply and merged.ply (needs --out)")
    voxel: float = field(0.02, "voxel size as a fraction of each field's robust diagonal", gt=0, le=0.5)
    min_fitness: float = field(0.2, "least fraction of the source surface within 0.4-1 voxel of the target "
                               "(three times the thinner surface's thickness) after alignment to call it a "
                               "success", ge=0, le=1)
    min_inliers: int = field(6, "least RANSAC inlier correspondences to call it a success", ge=3)
    seed: int = field(0, "RANSAC seed")
    weights: Path | None = field(None, "weights of --method learned (default: the shipped core/register/weights.pt)")
    turns: bool = field(True, "when both fields have their photos (trained output folders): keep the pose or "
                        "one of its half-turns about the target's principal axes, turned about the target's axis "
                        "of revolution if it has one, whichever the photos agree with (each field rendered "
                        "through the other's cameras; a symmetric object seen from two sides)")
    carve: bool = field(True, "with --apply: before merging, remove each field's Gaussians in space the other "
                        "field's cameras saw to be empty (needs trained output folders, which know their cameras)")
    progress_json: bool = field(False, "print one JSON line per stage on stdout (the add-on's progress)")


@dataclass
class Registration:
    target_from_source: np.ndarray  # [4, 4]
    method: Method
    scale: float
    overlap: float
    fitness: float
    rmse: float
    inliers: int
    correspondences: int
    voxel: float  # target voxel size (target units)
    seconds: dict  # load / sample / register / turns (the photos' check)
    fitness_voxels: float = 0.4  # the distance fitness was judged at (target voxels)
    photometric_error: float | None = None  # the photos' error of the chosen pose: mean colour difference,
    # surfaces where the cameras saw empty space counted at 1 (photometric.view_error; None: not compared)
    turn: int | None = None  # 0: the matcher's pose kept; k: its half-turn about the target's axis k
    axial_deg: float | None = None  # then turned this far (degrees) about the target's axis of revolution;
    # None where the photos' check did not run or the target has no such axis

    def to_json(self, cfg: RegisterConfig, src: Field, tgt: Field) -> dict:
        return {"target_from_source": self.target_from_source.tolist(), "method": str(self.method),
                "scale": self.scale, "overlap": self.overlap, "fitness": self.fitness,
                "fitness_voxels": self.fitness_voxels, "rmse": self.rmse,
                "inliers": self.inliers, "correspondences": self.correspondences, "voxel": self.voxel,
                "photometric_error": self.photometric_error, "turn": self.turn, "axial_deg": self.axial_deg, "seconds": self.seconds,
                "source": str(src.path), "target": str(tgt.path),
                "cleaning": {"source": src.removed, "target": tgt.removed},
                "meaning": "p_target = target_from_source @ p_source (homogeneous points)"}


def register_fields(src: Field, tgt: Field, cfg: RegisterConfig, seconds: dict | None = None) -> Registration:
    """Register two loaded fields; ``RegistrationFailed`` when the result is not trustworthy."""
    from .classical import make_cloud, register_clouds
    from .field import CleanConfig
    from .rigid import scale_of

    seconds = dict(seconds or {})
    t0 = time.perf_counter()
    v_t = cfg.voxel * tgt.diagonal
    v_s = cfg.voxel * src.diagonal if cfg.scale else v_t
    opaque = CleanConfig.surface_opacity
    cs, ct = make_cloud(src, v_s, opaque), make_cloud(tgt, v_t, opaque)
    t1 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    if cfg.method is Method.LEARNED:
        from .learned import load_model, register_learned

        est = register_learned(load_model(cfg.weights), cs, ct, cfg.scale, rng)
    else:
        est = register_clouds(cs, ct, cfg.scale, rng)
    t2 = time.perf_counter()
    if cfg.turns and est.inliers >= cfg.min_inliers:
        from .photometric import best_turn

        est = best_turn(est, src, tgt, cs, ct, cfg.scale, cfg.min_fitness)
    seconds.update(sample=t1 - t0, register=t2 - t1, turns=time.perf_counter() - t2)
    reg = Registration(est.target_from_source, cfg.method, scale_of(est.target_from_source), est.overlap,
                       est.fitness, est.rmse, est.inliers, est.correspondences, v_t,
                       {k: round(s, 3) for k, s in seconds.items()}, est.fitness_voxels, est.photometric_error, est.turn,
                       est.axial_deg)
    why = _failure(reg, cfg)
    if why:
        raise RegistrationFailed(f"registration failed: {why}; no transform was written "
                                 f"(are the fields of the same place, and do they overlap?)", src.path)
    return reg


def _failure(reg: Registration, cfg: RegisterConfig) -> str | None:
    if reg.inliers < cfg.min_inliers:
        return f"only {reg.inliers} of {reg.correspondences} feature matches agree (need {cfg.min_inliers})"
    if reg.fitness < cfg.min_fitness:
        return (f"after alignment only {reg.fitness:.0%} of the source surface lies within "
                f"{reg.fitness_voxels:.2f} voxel of the target (need {cfg.min_fitness:.0%})")
    return None


def register(cfg: RegisterConfig) -> Registration:
    """Load, register and (with ``cfg.out``) write; see the module doc."""
    from ..config import validate
    from ..io.outdir import check_output
    from .field import load_field

    validate(cfg)
    if cfg.apply and cfg.out is None:
        raise TesseraError("--apply writes the moved fields and needs --out")
    if cfg.out is not None:
        check_output(cfg.out, "register", [cfg.source, cfg.target])
    if cfg.method is Method.LEARNED:
        from .learned import load_model

        load_model(cfg.weights)  # missing weights fail before any work
    stage = _stages(cfg.progress_json)
    t0 = time.perf_counter()
    stage("reading and cleaning the fields")
    src, tgt = load_field(cfg.source), load_field(cfg.target)
    stage("features, matching and ICP")
    reg = register_fields(src, tgt, cfg, {"load": time.perf_counter() - t0})
    if cfg.out is not None:
        stage("writing")
        write_outputs(cfg, reg, src, tgt)
    return reg


def _stages(enabled: bool, total: int = 3):
    """A callable printing ``{"stage", "step", "total"}`` records, one per call (or nothing)."""
    count = [0]

    def stage(text: str) -> None:
        count[0] += 1
        if enabled:
            print(json.dumps({"stage": text, "step": count[0], "total": total}), flush=True)

    return stage


def write_outputs(cfg: RegisterConfig, reg: Registration, src: Field, tgt: Field) -> None:
    from ..io.atomic import atomic_write_text
    from ..io.outdir import claim_output
    from ..io.ply import write_ply

    rep = reg.to_json(cfg, src, tgt)
    with claim_output(cfg.out, "register", [cfg.source, cfg.target]):
        out = Path(cfg.out)
        if cfg.apply:
            moved, merged, rep["carved"] = merged_fields(cfg, reg, src, tgt)
            write_ply(out / "source_in_target.ply", moved)
            write_ply(out / "merged.ply", merged)
            if src.frames and tgt.frames:
                write_scene(out / "scene", reg, src, tgt)
        atomic_write_text(out / "registration.json", json.dumps(rep, indent=2))


def merged_fields(cfg: RegisterConfig, reg: Registration, src: Field, tgt: Field):
    """Every Gaussian of the source moved into the target frame, the merged field, and what
    carving removed from each (None when it did not run: no cameras, or ``--no-carve``)."""
    from .field import read_gaussians, subset
    from .merge import merge

    moved = read_gaussians(src.path).transformed(reg.target_from_source)
    target = read_gaussians(tgt.path)
    if not (cfg.carve and src.cameras and tgt.cameras):
        return moved, merge([target, moved]), None
    from .carve import camera_in_target, carve_pair

    cams_src = [camera_in_target(c, reg.target_from_source) for c in src.cameras]
    keep_src, keep_tgt = carve_pair(moved, cams_src, target, tgt.cameras)
    carved = {"source": int((~keep_src).sum()), "target": int((~keep_tgt).sum())}
    return moved, merge([subset(target, keep_tgt), subset(moved, keep_src)]), carved


def write_scene(folder: Path, reg: Registration, src: Field, tgt: Field) -> None:
    """A scene folder holding both fields' training photos with their cameras in the target
    frame (the source's moved by the estimate) and the target's held-out views, if it has
    them: ``core train --scene DIR --init merged.ply`` then fine-tunes the merged field on
    both captures."""
    from dataclasses import replace

    from ..io.transforms import write_transforms
    from .carve import camera_in_target

    frames = [replace(f, camera=camera_in_target(f.camera, reg.target_from_source))
              for f in src.frames if f.split == "train"] + list(tgt.frames)  # the target's test split stays
    folder.mkdir(exist_ok=True)
    write_transforms(folder / "transforms.json", frames)
