"""``python -m core register-train``: the learned registration's weights, from a seed.

Training pairs come from object meshes (``python -m datagen meshes`` writes them; the
held-out categories are left out), made to look like two trained fields of one object
seen from two sides: surface samples coloured per part with a smooth texture; each side
keeps the points on its side of a random plane through the object (so the two overlap in
a slab of random width), loses a few random balls (holes) and gains a few floaters; its
colours get noise and a brightness change; the source side is moved by a uniform random
rotation and a translation up to the object's radius. Then both sides go through the same
sampling as real fields (voxel down-sampling, normals, FPFH at the classical recipe's
radii). With ``--corpus`` (a rendered object corpus, ``python -m datagen objects
--exclude-held-out``), its pairs' blocks are also trained as the benchmark trains its own
(``corpus.trained_pair``, kept in ``--work``) and read as ``register`` reads fields, each
``--real-repeats`` times with the voxel size jittered: trained fields are sparser and
blobbier than any noise model of mesh samples. Loss per pair and direction:
cross-entropy of each overlapping point's assignment against its true nearest neighbour
in the other field, binary cross-entropy of the overlap logits, and a small L1 term on
the predicted positions (in voxels).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import TesseraError
from .classical import Cloud, cloud_from_points
from .fpfh import voxel_downsample
from .learned import Matcher, ModelConfig, point_features, save_model, subset
from .train_config import RegisterTrainConfig
from .rigid import apply, make_transform


@dataclass
class Pair:
    src: Cloud
    tgt: Cloud
    target_from_source: np.ndarray  # [4, 4] truth


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with np.load(path) as z:
        return z["vertices"].astype(np.float64), z["faces"].astype(np.int64), z["parts"].astype(np.int64)


def sample_surface(vertices, faces, parts, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform surface points ``[n, 3]`` and their colours ``[n, 3]`` (a random
    colour per part times a smooth random texture)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    f = rng.choice(len(faces), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    p = a[f] + u[:, None] * (b[f] - a[f]) + v[:, None] * (c[f] - a[f])
    base = rng.uniform(0.1, 0.9, (parts.max() + 1, 3))[parts[f]]
    k = rng.normal(size=(3, 3)) * 6 / (np.ptp(p, axis=0).max() + 1e-9)
    texture = 0.8 + 0.2 * np.sin(p @ k + rng.uniform(0, 6.3, 3)).mean(1, keepdims=True)
    return p, np.clip(base * texture, 0, 1)


def random_rotation(rng) -> np.ndarray:
    from ..gaussians import rotation_from_quat

    return rotation_from_quat(rng.normal(size=4))


def one_side(p, col, centre, radius, u, width, rng) -> tuple[np.ndarray, np.ndarray]:
    """The points on one side of the plane ⟂ ``u`` (reaching ``width`` radii past the
    centre), with holes, floaters, jitter and colour noise."""
    keep = (p - centre) @ u > -width * radius
    for _ in range(rng.integers(0, 4)):  # holes
        hole = p[rng.integers(len(p))]
        keep &= np.linalg.norm(p - hole, axis=1) > rng.uniform(0.05, 0.15) * radius
    q, c = p[keep], col[keep]
    q = q + rng.normal(0, 0.004 * radius, q.shape)
    c = np.clip(c * rng.uniform(0.85, 1.15) + rng.normal(0, 0.03, c.shape), 0, 1)
    n_float = int(rng.uniform(0, 0.03) * len(q))
    fq = centre + rng.uniform(-1.3, 1.3, (n_float, 3)) * radius
    return np.r_[q, fq], np.r_[c, rng.uniform(0, 1, (n_float, 3))]


def make_pair(mesh, rng, cfg: RegisterTrainConfig) -> Pair | None:
    p, col = sample_surface(*mesh, cfg.samples, rng)
    centre = 0.5 * (p.min(0) + p.max(0))
    radius = float(np.linalg.norm(p - centre, axis=1).max())
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    ps, cs = one_side(p, col, centre, radius, u, rng.uniform(0.1, 0.6), rng)
    pt, ct = one_side(p, col, centre, radius, -u, rng.uniform(0.1, 0.6), rng)
    lo, hi = np.percentile(pt, 1, axis=0), np.percentile(pt, 99, axis=0)
    v = cfg.voxel * float(np.linalg.norm(hi - lo))
    T = make_transform(random_rotation(rng), rng.normal(size=3) * radius)  # source_from_world
    ps = apply(T, ps)
    clouds = []
    for q, c in ((ps, cs), (pt, ct)):
        coarse, colors = voxel_downsample(q, v, c)
        fine = voxel_downsample(q, 0.5 * v)[0]
        if len(coarse) < 20:
            return None
        clouds.append(cloud_from_points(coarse, colors, fine, v))
    return Pair(clouds[0], clouds[1], np.linalg.inv(T))


def real_pairs(cfg: RegisterTrainConfig) -> list[Pair]:
    """The corpus's pairs as trained fields (trained into ``cfg.work`` when not there yet),
    cleaned as ``register`` cleans them, then read ``cfg.real_repeats`` times with the voxel
    size jittered by up to ±20 % and the surface cut drawn between register's
    (``CleanConfig.surface_opacity``) and ``cfg.surface_opacity_max`` (other points, other
    features): block 1 the source, block 0 the target."""
    from .classical import make_cloud
    from .corpus import corpus_objects, pair_truth, trained_pair
    from .field import CleanConfig, load_field

    rng = np.random.default_rng([cfg.seed, 7])
    pairs = []
    for obj in corpus_objects(cfg.corpus):
        tgt_dir, src_dir = trained_pair(obj, cfg.work)
        src, tgt = load_field(src_dir), load_field(tgt_dir)
        for _ in range(cfg.real_repeats):
            v = cfg.voxel * tgt.diagonal * rng.uniform(0.8, 1.2)
            opaque = rng.uniform(CleanConfig.surface_opacity, cfg.surface_opacity_max)
            cs, ct = make_cloud(src, v, opaque), make_cloud(tgt, v, opaque)
            if min(len(cs.coarse), len(ct.coarse)) >= 20:
                pairs.append(Pair(cs, ct, pair_truth(obj)))
    return pairs


def make_pairs(cfg: RegisterTrainConfig) -> list[Pair]:
    files = sorted(Path(cfg.meshes).glob("*.npz"))
    if not files:
        raise TesseraError("no mesh .npz files (python -m datagen meshes --out DIR writes them)", cfg.meshes)
    rng = np.random.default_rng(cfg.seed)
    pairs = []
    while len(pairs) < cfg.pairs:
        pair = make_pair(read_mesh(files[len(pairs) % len(files)]), rng, cfg)
        if pair is not None:
            pairs.append(pair)
    return pairs


def tensors(pair: Pair, seed: int = 0):
    """Token features, positions and targets of a pair (both directions)."""
    i, j = subset(len(pair.src.coarse), 2 * seed), subset(len(pair.tgt.coarse), 2 * seed + 1)
    pa, pb = pair.src.coarse[i], pair.tgt.coarse[j]
    fa = point_features(pa, pair.src.features[i], pair.src.colors[i])
    fb = point_features(pb, pair.tgt.features[j], pair.tgt.colors[j])
    from scipy.spatial import cKDTree

    v = pair.tgt.voxel
    a_in_b = apply(pair.target_from_source, pa)
    da, na = cKDTree(pb).query(a_in_b)
    b_in_a = apply(np.linalg.inv(pair.target_from_source), pb)
    db, nb = cKDTree(pa).query(b_in_a)
    t = lambda x, dt=torch.float32: torch.as_tensor(np.ascontiguousarray(x), dtype=dt)  # noqa: E731
    return (t(fa), t(fb), t(pa / v), t(pb / v), t(a_in_b / v), t(b_in_a / v), t(na, torch.long), t(nb, torch.long),
            t(da < 1.5 * v, torch.bool), t(db < 1.5 * v, torch.bool))


def pair_loss(model: Matcher, batch) -> torch.Tensor:
    fa, fb, pa, pb, a_true, b_true, na, nb, oa, ob = batch
    la, lb, s = model(fa, fb, pa, pb)
    loss = (torch.nn.functional.binary_cross_entropy_with_logits(la, oa.float())
            + torch.nn.functional.binary_cross_entropy_with_logits(lb, ob.float()))
    for logits, nearest, over, other, true in ((s, na, oa, pb, a_true), (s.T, nb, ob, pa, b_true)):
        if over.any():
            loss = loss + torch.nn.functional.cross_entropy(logits[over], nearest[over])
            pred = torch.softmax(logits[over], 1) @ other
            loss = loss + 0.1 * (pred - true[over]).abs().sum(1).mean()
    return loss


def check_weights_path(out: Path) -> None:
    """``--out`` may be new or an earlier weights file of this command, nothing else (a
    user's file is never overwritten); its folder must exist. Checked before any work."""
    if out.is_dir():
        raise TesseraError("is a folder: --out names the weights file to write", out)
    if not out.parent.is_dir():
        raise TesseraError("the folder for the weights file does not exist", out.parent)
    if out.exists():
        try:
            ours = "meta" in torch.load(out, weights_only=True)
        except Exception:  # not a torch file at all
            ours = False
        if not ours:
            raise TesseraError("exists and is not a weights file of register-train: not overwriting it", out)


def train(cfg: RegisterTrainConfig) -> dict:
    """Make the pairs, train, write the weights; returns the training record."""
    from ..config import validate

    validate(cfg)
    check_weights_path(Path(cfg.out))
    t0 = time.perf_counter()
    if (cfg.corpus is None) != (cfg.work is None):
        raise TesseraError("--corpus and --work go together (the corpus's fields are trained into --work)",
                           cfg.corpus or cfg.work)
    real = []
    if cfg.corpus is not None:
        from ..io.outdir import claim_output

        # the trained fields' folder: new, empty or this command's own (never a user's folder)
        with claim_output(cfg.work, "register-train", [cfg.corpus, cfg.meshes], option="--work"):
            real = real_pairs(cfg)
    pairs = make_pairs(cfg) + real
    batches = [tensors(p, k) for k, p in enumerate(pairs)]
    torch.manual_seed(cfg.seed)
    model = Matcher(ModelConfig())
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.epochs * len(batches))
    order = np.random.default_rng(cfg.seed + 1)
    history = []
    for epoch in range(cfg.epochs):
        total = 0.0
        for k in order.permutation(len(batches)):
            loss = pair_loss(model, batches[k])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item()
        history.append(total / len(batches))
        print(json.dumps({"epoch": epoch + 1, "epochs": cfg.epochs, "loss": round(history[-1], 4)}), flush=True)
    meta = {"seed": cfg.seed, "pairs": cfg.pairs, "real_pairs": len(real), "epochs": cfg.epochs, "loss": history,
            "surface_opacity_max": cfg.surface_opacity_max,
            "meshes": sorted(p.stem for p in Path(cfg.meshes).glob("*.npz"))[:3] + ["..."],
            "seconds": round(time.perf_counter() - t0, 1)}
    tmp = Path(cfg.out).with_suffix(".tmp")
    save_model(model, tmp, meta)
    tmp.replace(cfg.out)
    return meta
