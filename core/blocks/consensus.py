"""Consensus on the Gaussians shared by several blocks (DOGS, NeurIPS 2024).

Each block k holds a local copy x_k of the shared Gaussians it contains (rows indexed by
global shared id). Two ways to make the copies agree, a round every ``interval`` steps from
step ``start``:

A halo (``halo``, ``--consensus-halo``) shares no copies. By default the photos choose
(``train.resolve_consensus``): a halo where each block's photos see much beyond its enlarged
box (oblique photos), else averaging by owner from the start (nadir photos).

Averaging (``--consensus-averaging``; from the first steps): z = Σ_k w_k x_k / Σ_k w_k,
then every x_k ← z; between rounds each copy follows its block's photometric gradient
alone; the last step is always a round, so when training ends every copy is z, the value
written. ``weighting``: w_k = 1 for the block whose own box holds the Gaussian and 0 for the
others (owner, the default: the others follow it), or how many of block k's photos see it
(views), or 1 (equal). ``hold`` (owner only): a block leaves the copies other blocks own as
the last round set them, from the first round's step (with start 0: at their initial values
until the first round, at step ``interval``); each shared Gaussian is then trained by its
owner alone and seen by the others at most interval − 1 steps late.

ADMM (``--no-consensus-halo`` without ``--consensus-averaging``; from the end of densification), with scaled duals u_k
and penalty ρ:
    local:   min_x  loss_k(x) + ρ/2 ‖x_k − z + u_k‖²         (the penalty term below)
    global:  x̂_k = α x_k + (1 − α) z_prev  (over-relaxation);  z = mean_k (x̂_k + u_k)
    dual:    u_k ← u_k + x̂_k − z
    ρ by residual balancing: primal r = ‖x − z‖, dual s = ρ‖z − z_prev‖; if r > μ s then
    ρ ← τ ρ, u ← u / τ; if s > μ r then ρ ← ρ / τ, u ← τ u.

Measured (this 2-core machine; held-out PSNR; ``benchmarks.blocks``). Begun when
densification stops (the default until 2026-12-22), every block has long fitted its own
copies, and handed the owner's values it bends its own Gaussians to make up for them: on
the 200-photo datagen town (1000 steps, 4 blocks on 2 workers, 2026-12-18) none 28.69 dB,
ADMM late 28.32, averaging late by views 27.40, by owner 26.84. From the start (2026-12-22
and 23), strip (600 steps) seeds 0–2, seams in brackets: none 33.82 (33.70), 33.99 (33.89),
33.68 (33.78); averaging by owner (the default 12-22 to 23) 34.18 (34.30), 34.20 (34.07), 34.20 (33.99);
held 33.94 (33.97), 33.90 (33.92), 33.77 (33.78); ADMM late 33.76, 33.87, 33.61. Town seeds
0–5: none 28.69, 27.97, 28.54, 27.89, 28.90, 24.92 (mean 27.82); averaging
28.66, 28.05, 28.20, 25.15, 27.96, 25.29 (27.22); held 28.49, 27.43, 27.78, 28.14, 28.05,
26.34 (27.71); ADMM late 28.32, 28.43, 28.15, 27.29, 28.48, 26.54 (27.87). About one town run
in six collapses by ~3 dB, without consensus too (seed 5); on seeds 0–4, 12 of the 15
differences to none are losses: consensus costs the oblique town, ADMM late least. The likely
reason (borne out by ``halo``): a follower handed the owner's values for the initial points in the
overlap lacks the owner's densified Gaussians around them, sees an incomplete neighbour in
its oblique photos and fills it in with Gaussians of its own, some in its own box.
Late, on the strip, residual balancing raised ρ a thousandfold (0.01 → 10.24) because
Adam's decaying steps could not close the copies' gap: the penalty (108 at step 500,
against a photometric loss near 0.03) outweighs the photometric loss of the shared
Gaussians. ``--own-pixels`` (a block's loss reads only the pixels that show its own box,
its render only those and a ring) costs the town 0.53 dB against whole photos. All these
runs train without opacity resets (the benchmark's schedule; with resets every block
resets at the same step).

The global step is one all-reduce of [S, P] sums and [S] counts over ``torch.distributed``
(gloo on CPU, nccl on GPU); with one process the same code runs without it.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import torch
import torch.distributed as dist

from ..config import field, to_jsonable
from ..splat.choices import Choice
from ..splat.model import PARAM_NAMES


class Weighting(Choice):
    """How averaging weighs the copies of a shared Gaussian."""

    OWNER = "owner"
    VIEWS = "views"
    EQUAL = "equal"


RESUME_KEYS = ("averaging", "interval", "weighting", "hold")  # a resumed run keeps these and its first round


def _saved_settings(state: dict) -> dict:
    """The consensus settings (``RESUME_KEYS`` and ``start``) a checkpoint's consensus state
    was trained with, as far as it tells them. One from before the settings were saved tells
    its method and interval by its rounds (ADMM's have ρ > 0) and held nothing; ``hold`` came
    later still (a saved config without it held nothing); one with no rounds tells nothing."""
    if "config" in state:
        saved = {k: state["config"][k] for k in RESUME_KEYS if k != "hold"}
        saved["hold"] = state["config"].get("hold", False)
        if state.get("start_step") is not None:
            saved["start"] = state["start_step"]
        return saved
    steps = [h["step"] for h in state.get("history", [])]
    saved = {} if not steps else dict(averaging=all(h["rho"] == 0.0 for h in state["history"]), hold=False)
    if len(steps) >= 2:
        saved["interval"] = steps[1] - steps[0]
    return saved


def resume_conflicts(state: dict, cfg: "ConsensusConfig", start_step: int) -> list[str]:
    """The consensus settings a checkpoint's consensus ``state`` was trained with that differ
    from ``cfg`` (and ``start_step``, the first round's step), as options; none where the plan
    shares no Gaussians. ``halo`` is compared first (with it only the interval matters); ``hold``
    where the checkpoint averaged by owner, ``weighting`` where it averaged (elsewhere they
    acted on nothing)."""
    was_halo = state.get("config", {}).get("halo", False)
    if was_halo:  # only the exchange's schedule carries over
        if not cfg.halo:
            return ["--consensus-halo"]
        was = state["config"]["interval"]
        return [] if was == cfg.interval else [f"--consensus-interval {was} (now {cfg.interval})"]
    if cfg.halo:  # every other change named at once, as the copies' settings they would need
        return ["--no-consensus-halo", *resume_conflicts(state, dataclasses.replace(cfg, halo=False), start_step)]
    if state.get("n_shared") == 0:
        return []
    now, saved = {**to_jsonable(cfg), "start": start_step}, _saved_settings(state)
    if "hold" in saved and not (saved["averaging"] and saved.get("weighting", "owner") == Weighting.OWNER.value):
        del saved["hold"]
    if not saved.get("averaging", True):  # ADMM read no weighting, so its saved one binds nothing
        saved.pop("weighting", None)
    out = []
    for k, was in saved.items():
        if was == now[k]:
            continue
        if k in ("averaging", "hold"):
            out.append(f"--consensus-{k}" if was else f"--no-consensus-{k}")
        else:
            out.append(f"--consensus-{k} {was} (now {now[k]})")
    return out


@dataclass
class ConsensusConfig:
    """A halo, or consensus of shared Gaussians (ADMM or averaging); by default chosen from
    the photos (``train.resolve_consensus``)."""

    interval: int = field(20, "steps between consensus rounds (with a halo: between exchanges)", ge=1)
    start: int = field(-1, "first consensus step (−1: by the method: averaging from the first steps, ADMM when "
                           "densification stops; see the module's measurements)", ge=-1)
    rho: float = field(1e-2, "initial penalty ρ", gt=0)
    over_relaxation: float = field(1.5, "α of the over-relaxed global step (1: none)", gt=0, le=2)
    balance_mu: float = field(10.0, "residual ratio that triggers a change of ρ", gt=1)
    balance_tau: float = field(2.0, "factor by which ρ changes", gt=1)
    averaging: bool = field(False, "each round sets every copy to z, the weighted mean of the copies (no "
                            "penalty, no duals; from the first steps; the best on a nadir strip, the worst on an "
                            "oblique town); without it, with --no-consensus-halo: ADMM's penalty, from the end of "
                            "densification (see the module's measurements)")
    weighting: Weighting = field(Weighting.OWNER, "averaging: the weight of each block's copy in z. owner: the "
                                 "copy of the block whose own box holds the Gaussian (the others follow it); "
                                 "views: how many of the block's photos see it; equal: the plain mean")
    hold: bool = field(False, "averaging by owner: a block leaves the copies other blocks own as the last round "
                       "set them, from the first round's step (without it: it trains them and each round resets "
                       "them; see the module's measurements)")
    halo: bool | None = field(None, "no shared copies: every Gaussian is trained by the block whose own box holds "
                              "it and rendered as a held copy by the blocks whose photos see it, exchanged every "
                              "--consensus-interval steps (core/blocks/halo.py); --no-consensus-halo: consensus of "
                              "shared copies (ADMM, or --consensus-averaging). Default: by the photos: a halo where "
                              "a block's photos see a share of 0.4 or more of their sparse points beyond its "
                              "enlarged box (oblique aerial, street), else averaging by owner from the start (a "
                              "nadir survey); "
                              "--consensus-averaging or --consensus-hold choose shared copies")
    lr_decay: float = field(1.0, "from the consensus start on, every lr shrinks to this fraction by the end (1: "
                            "kept; a shrink to 0.3 from the end of densification cost 1.1 dB held out on "
                            "benchmarks.blocks' strip)", gt=0, le=1)


def shared_width(params: dict[str, torch.Tensor]) -> int:
    """P: parameters per Gaussian."""
    return sum(int(torch.tensor(params[n].shape[1:]).prod()) for n in PARAM_NAMES)


def flat_shared(params: dict[str, torch.Tensor], rows: torch.Tensor) -> torch.Tensor:
    """``[S_k, P]``: the parameters of the Gaussians at ``rows``, concatenated per Gaussian."""
    return torch.cat([params[n][rows].reshape(len(rows), int(torch.tensor(params[n].shape[1:]).prod()))
                      for n in PARAM_NAMES], dim=1)


def unflatten(flat: torch.Tensor, like: dict) -> dict[str, torch.Tensor]:
    """``flat [S, P]`` (as ``flat_shared`` lays it out) split back into parameters shaped as
    ``like``'s (``{name: [*, ...]}``): ``{name: [S, ...]}``, views of ``flat``."""
    cols, out = 0, {}
    for n in PARAM_NAMES:
        shape = tuple(like[n].shape[1:])
        k = int(torch.tensor(shape).prod())
        out[n] = flat[:, cols:cols + k].reshape((len(flat),) + shape)
        cols += k
    return out


@torch.no_grad()
def set_shared(params: dict[str, torch.Tensor], rows: torch.Tensor, flat: torch.Tensor) -> None:
    """Write ``flat [S_k, P]`` (as ``flat_shared`` lays it out) into the Gaussians at ``rows``."""
    for n, value in unflatten(flat, params).items():
        params[n].data[rows] = value.to(params[n].dtype)


@dataclass
class BlockDual:
    """One block's view of the consensus: which rows are shared, their ids, z and u."""

    rows: torch.Tensor  # [S_k] row index in the block's parameters
    ids: torch.Tensor  # [S_k] global shared id of those rows
    z: torch.Tensor | None = None  # [S_k, P] consensus value (None before the first round)
    u: torch.Tensor | None = None  # [S_k, P] scaled dual
    weight: torch.Tensor | None = None  # [S_k] averaging: this block's weight of each copy in z (None: 1)

    def penalty(self, params, rho: float) -> torch.Tensor:
        """ρ/2 ‖x_k − z + u_k‖² summed over the block's shared Gaussians."""
        if self.z is None or self.u is None or len(self.rows) == 0:
            return torch.zeros(())
        x = flat_shared(params, self.rows)
        return 0.5 * rho * ((x - self.z + self.u) ** 2).sum()


class Consensus:
    """Global step over the blocks of this process; ``all_reduce`` joins the other processes."""

    def __init__(self, cfg: ConsensusConfig, n_shared: int, width: int, distributed: bool,
                 start_step: int | None = None):
        self.cfg, self.n_shared, self.width, self.distributed = cfg, n_shared, width, distributed
        self.rho = cfg.rho
        self.z_prev: torch.Tensor | None = None  # [S, P] global consensus of the previous round
        self.history: list[dict] = []
        self.exchanges: list[dict] = []  # a halo's exchanges: their sizes and times (benchmarks.blocks)
        self.start_step = start_step  # the first round's step, as the trainer resolves it (saved)

    def _reduce(self, *tensors):
        if self.distributed:
            for t in tensors:
                dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return tensors

    @torch.no_grad()
    def round(self, step: int, duals: dict[int, BlockDual], params: dict[int, dict]) -> dict:
        """One global + dual update for this process's blocks; returns the residuals."""
        S, P, cfg = self.n_shared, self.width, self.cfg
        if cfg.averaging:
            return self._average(step, duals, params)
        alpha = cfg.over_relaxation if self.z_prev is not None else 1.0
        total, count = torch.zeros(S, P, dtype=torch.float64), torch.zeros(S, dtype=torch.float64)
        xhat = {}
        for b, d in duals.items():
            x = flat_shared(params[b], d.rows).double()
            zp = self.z_prev[d.ids] if self.z_prev is not None else x
            xhat[b] = (alpha * x + (1 - alpha) * zp, x)
            u = d.u.double() if d.u is not None else torch.zeros_like(x)
            total.index_add_(0, d.ids, xhat[b][0] + u)
            count.index_add_(0, d.ids, torch.ones(len(d.ids), dtype=torch.float64))
        t0 = time.perf_counter()
        self._reduce(total, count)
        reduce_s = time.perf_counter() - t0  # the all-reduce of S × P values (benchmarks.blocks' projection)
        z = total / count.clamp(min=1)[:, None]
        sq = torch.zeros(2, dtype=torch.float64)  # Σ_k ‖x_k − z‖², Σ_k ‖z − z_prev‖² over copies
        for b, d in duals.items():
            xh, x = xhat[b]
            u = d.u.double() if d.u is not None else torch.zeros_like(x)
            d.u = (u + xh - z[d.ids]).float()
            d.z = z[d.ids].float()
            sq[0] += ((x - z[d.ids]) ** 2).sum()
            if self.z_prev is not None:
                sq[1] += ((z[d.ids] - self.z_prev[d.ids]) ** 2).sum()
        self._reduce(sq)
        r, s = float(sq[0].sqrt()), self.rho * float(sq[1].sqrt())
        rec = dict(step=step, primal=r, dual=s, rho=self.rho, reduce_s=reduce_s)
        self._balance(r, s, duals)
        self.z_prev = z
        self.history.append(rec)
        return rec

    def _average(self, step: int, duals: dict[int, BlockDual], params: dict[int, dict]) -> dict:
        """Parameter averaging: z = the (weighted) mean of the copies, then every copy ← z."""
        total = torch.zeros(self.n_shared, self.width, dtype=torch.float64)
        count = torch.zeros(self.n_shared, dtype=torch.float64)
        xs = {}
        for b, d in duals.items():
            xs[b] = flat_shared(params[b], d.rows).double()
            w = d.weight.double() if d.weight is not None else torch.ones(len(d.ids), dtype=torch.float64)
            total.index_add_(0, d.ids, w[:, None] * xs[b])
            count.index_add_(0, d.ids, w)
        t0 = time.perf_counter()
        self._reduce(total, count)
        reduce_s = time.perf_counter() - t0
        z = total / count.clamp(min=1e-12)[:, None]
        sq = torch.zeros(1, dtype=torch.float64)
        for b, d in duals.items():
            sq[0] += ((xs[b] - z[d.ids]) ** 2).sum()
            set_shared(params[b], d.rows, z[d.ids])
            d.z, d.u = z[d.ids].float(), None  # no penalty (also after a resume from an ADMM checkpoint)
        self._reduce(sq)
        self.z_prev = z
        rec = dict(step=step, primal=float(sq[0].sqrt()), dual=0.0, rho=0.0, reduce_s=reduce_s)
        self.history.append(rec)
        return rec

    def _balance(self, r: float, s: float, duals) -> None:
        if s == 0.0:
            return
        mu, tau = self.cfg.balance_mu, self.cfg.balance_tau
        scale = tau if r > mu * s else (1 / tau if s > mu * r else 1.0)
        if scale != 1.0:
            self.rho *= scale
            for d in duals.values():
                d.u = d.u / scale

    def state_dict(self) -> dict:
        return dict(rho=self.rho, z_prev=self.z_prev, history=self.history, config=to_jsonable(self.cfg),
                    start_step=self.start_step, n_shared=self.n_shared, exchanges=self.exchanges)

    def load_state_dict(self, s: dict) -> None:
        self.rho, self.z_prev, self.history = s["rho"], s["z_prev"], s["history"]
        self.exchanges = s.get("exchanges", [])  # none kept before 2026-12-23
