"""The learned registration: attention over two fields' surface points → correspondences.

Input per field: its coarse surface points ``[N, 3]`` with normals, FPFH descriptors and
view-averaged colours (``classical.Cloud``). Each point's token is an MLP of features that
no rigid motion changes — the FPFH histogram, the colour, and the point's distance to the
cloud's centroid over the cloud's RMS radius — so the network needs no rotation
augmentation to be equivariant. Then ``layers`` blocks of self-attention within a field,
biased per head by the tokens' pairwise distances (radial basis functions of the
distance over the RMS radius, as GeoTransformer's geometric structure embedding does with
distances; also invariant), and cross-attention between the fields; per point an overlap
logit and assignment logits over the other field's points — a prior from the distance
between the classical descriptors (FPFH and colour) plus the attention's own scores,
gated. Each point's most likely partner, both ways, weighted by overlap × assignment
probability, are the matches: the better half go to RANSAC, whose candidates are judged
as the classical path judges its own (``classical.pick``), then ICP refines.

This replaces the 3D CNN over density grids that DReg-NeRF uses: a grid CNN has to learn
SO(3) equivariance from augmentation, which a CPU training budget does not buy; the grid
(``grid.py``) is kept for a later model. Weights: ``weights.pt`` beside this file, made by
``python -m core register-train`` (see ``train_model``) from datagen meshes and a
rendered, trained corpus of object pairs.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .train_config import WEIGHTS

MAX_POINTS = 512  # tokens per field (a deterministic subset of the coarse points when more)


@dataclass
class ModelConfig:
    dim: int = 64
    heads: int = 4
    layers: int = 3
    in_features: int = 33 + 3 + 1  # FPFH / 100, colour, radius ratio
    geometric: bool = True  # self-attention biased by the tokens' pairwise distances


RBF_CENTRES = torch.linspace(0.0, 2.0, 16)  # pairwise distances over the cloud's RMS radius
RBF_WIDTH = 0.125


def distance_rbf(p: torch.Tensor) -> torch.Tensor:
    """``[N, N, 16]`` radial-basis encoding of the distances between points ``p [N, 3]``
    (already divided by their cloud's RMS radius): what no rigid motion changes, so
    self-attention can weigh a point's neighbours by where they are."""
    d = torch.cdist(p, p)
    return torch.exp(-(((d[..., None] - RBF_CENTRES) / RBF_WIDTH) ** 2))


class Block(nn.Module):
    """Self-attention in each field (biased per head by the pairwise distances when given),
    then cross-attention to the other, then an MLP."""

    def __init__(self, dim: int, heads: int, geometric: bool):
        super().__init__()
        self.geo = nn.Linear(len(RBF_CENTRES), heads) if geometric else None
        self.self_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))
        self.norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(3))

    def forward(self, a: torch.Tensor, b: torch.Tensor, ra: torch.Tensor | None = None,
                rb: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``a [1, Na, D]``, ``b [1, Nb, D]`` (and their ``distance_rbf`` ``[Na, Na, 16]``,
        ``[Nb, Nb, 16]`` or None) → updated pair."""
        n0, n1, n2 = self.norms
        bias = lambda r: None if r is None else self.geo(r).permute(2, 0, 1)  # noqa: E731  [heads, N, N]
        a = a + self.self_attn(n0(a), n0(a), n0(a), attn_mask=bias(ra), need_weights=False)[0]
        b = b + self.self_attn(n0(b), n0(b), n0(b), attn_mask=bias(rb), need_weights=False)[0]
        a2 = a + self.cross_attn(n1(a), n1(b), n1(b))[0]
        b2 = b + self.cross_attn(n1(b), n1(a), n1(a))[0]
        return a2 + self.mlp(n2(a2)), b2 + self.mlp(n2(b2))


class Matcher(nn.Module):
    def __init__(self, cfg: ModelConfig = ModelConfig()):
        super().__init__()
        self.cfg = cfg
        d = cfg.dim
        self.embed = nn.Sequential(nn.Linear(cfg.in_features, d), nn.GELU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(Block(d, cfg.heads, cfg.geometric) for _ in range(cfg.layers))
        self.overlap = nn.Linear(d, 1)
        self.key = nn.Linear(d, d)
        self.log_temperature = nn.Parameter(torch.tensor(0.0))
        self.log_beta = nn.Parameter(torch.tensor(3.0))  # sharpness of the descriptor prior
        self.gate = nn.Parameter(torch.tensor(0.1))  # weight of the learned scores over the prior

    def forward(self, fa: torch.Tensor, fb: torch.Tensor, pa: torch.Tensor | None = None,
                pb: torch.Tensor | None = None):
        """Features ``fa [Na, F]``, ``fb [Nb, F]`` (and, for a geometric model, the points
        ``pa [Na, 3]``, ``pb [Nb, 3]`` in any frame and unit) → overlap logits ``[Na]``,
        ``[Nb]`` and assignment logits ``[Na, Nb]`` (a → b; its transpose scores b → a)."""
        ra = rb = None
        if self.cfg.geometric:
            if pa is None or pb is None:
                raise ValueError("a geometric model needs the points: forward(fa, fb, pa, pb)")
            ra, rb = distance_rbf(normalised(pa)), distance_rbf(normalised(pb))
        a, b = self.embed(fa)[None], self.embed(fb)[None]
        for blk in self.blocks:
            a, b = blk(a, b, ra, rb)
        a, b = a[0], b[0]
        learned = self.key(a) @ self.key(b).T / (self.cfg.dim ** 0.5) * torch.exp(self.log_temperature)
        prior = -torch.cdist(descriptor(fa), descriptor(fb)) ** 2 * torch.exp(self.log_beta)
        return self.overlap(a)[:, 0], self.overlap(b)[:, 0], prior + self.gate * learned


def normalised(p: torch.Tensor) -> torch.Tensor:
    """``p [N, 3]`` centred and divided by its RMS radius (the frame and unit drop out)."""
    q = p - p.mean(0)
    return q / (q.square().sum(1).mean().sqrt() + 1e-12)


def descriptor(tokens: torch.Tensor) -> torch.Tensor:
    """The matching descriptor inside the tokens: FPFH / 100 and half the colour — the
    classical matcher's (``classical.descriptors``) up to a factor, so an untrained model
    starts from the classical nearest-neighbour matching and learns corrections to it."""
    return torch.cat([tokens[:, :33], 0.5 * tokens[:, 33:36]], dim=1)


def point_features(points: np.ndarray, features: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """``[N, 37]`` rigid-motion-invariant token features of a cloud (see the module doc)."""
    c = points.mean(0)
    r = np.linalg.norm(points - c, axis=1)
    rms = np.sqrt((r * r).mean()) + 1e-12
    return np.c_[features / 100.0, colors, r / rms].astype(np.float32)


def subset(n: int, seed: int = 0) -> np.ndarray:
    """The indices of at most ``MAX_POINTS`` of ``n`` points (deterministic)."""
    if n <= MAX_POINTS:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, MAX_POINTS, replace=False))


def save_model(model: Matcher, path: Path, meta: dict) -> None:
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    torch.save({"config": asdict(model.cfg), "state": state, "meta": meta}, path)


def load_model(path: Path | None = None) -> Matcher:
    """The shipped (or a given) model; ``TesseraError`` when the file is missing."""
    from ..errors import TesseraError

    path = WEIGHTS if path is None else path
    if not Path(path).is_file():
        raise TesseraError("no weights for the learned registration: run python -m core register-train "
                           "(or use --method fpfh)", path)
    try:
        blob = torch.load(path, weights_only=True)
        model = Matcher(ModelConfig(**blob["config"]))
        model.load_state_dict(blob["state"])
    except (RuntimeError, KeyError, TypeError, ValueError) as e:
        raise TesseraError(f"not weights of this version's learned registration ({type(e).__name__}): "
                           "rerun python -m core register-train", path) from None
    return model.eval()


def hard_matches(model: Matcher, pa: np.ndarray, fa: np.ndarray, pb: np.ndarray,
                 fb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each point's most likely partner in the other field, both directions: ``corr [C, 2]``
    (index into a, index into b; a pair found both ways once) and its confidence ``[C]``
    (overlap probability × assignment probability, the larger of the two ways)."""
    with torch.no_grad():
        oa, ob, s = model(torch.from_numpy(fa), torch.from_numpy(fb), torch.from_numpy(pa).float(),
                          torch.from_numpy(pb).float())
        sa, sb = torch.softmax(s, dim=1), torch.softmax(s.T, dim=1)
        ca, ja = sa.max(1)
        cb, ib = sb.max(1)
        ca, cb = (ca * torch.sigmoid(oa)).numpy(), (cb * torch.sigmoid(ob)).numpy()
    pairs = np.r_[np.c_[np.arange(len(fa)), ja.numpy()], np.c_[ib.numpy(), np.arange(len(fb))]]
    conf = np.r_[ca, cb].astype(np.float64)
    order = np.argsort(-conf, kind="stable")
    _, first = np.unique(pairs[order], axis=0, return_index=True)
    keep = np.sort(order[first])
    return pairs[keep], conf[keep]


def register_learned(model: Matcher, src, tgt, scale: bool, rng: np.random.Generator):
    """``classical.Estimate`` of two ``classical.Cloud``s through the model, then ICP: all the
    model's hard matches go to RANSAC (its confidence is no guide to which are true: on a
    thin bicycle the more confident half held half as large a share of them; README),
    whose candidates are judged as the classical path judges its own."""
    from .classical import pick, refine
    from .ransac import ransac

    i, j = subset(len(src.coarse)), subset(len(tgt.coarse), 1)
    pa, pb = src.coarse[i], tgt.coarse[j]
    corr, _ = hard_matches(model, pa, point_features(pa, src.features[i], src.colors[i]),
                           pb, point_features(pb, tgt.features[j], tgt.colors[j]))
    if len(corr) < 3:
        from .classical import Estimate

        return Estimate(np.eye(4), 0, len(corr), 0.0, float("inf"), 0.0)
    res = ransac(pa, pb, corr, 1.5 * tgt.voxel, rng, scale=scale)
    return refine(src, tgt, pick(res.candidates, src, tgt), scale, len(res.inliers), len(corr))
