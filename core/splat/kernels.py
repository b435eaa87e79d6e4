"""Compiled CPU kernels (numba) of tile compositing: forward and its hand-written backward.

Gaussian attributes are [N] arrays; ``ids [M]`` lists the (tile, Gaussian) entries in
tile-then-depth order and ``offsets [T + 1]`` delimits each tile's slice. Each entry's
gradient is written by exactly one thread (no atomics) and then summed into its
Gaussian by ``gather``.

Per pixel p (centre at +0.5), front to back over its tile's entries i:
    power_i = -½(a dx² + c dy²) - b dx dy,   dx = p_x - μ_x, dy = p_y - μ_y
    α_i = min(0.99, o_i exp(power_i)); skipped if power_i > 0 or α_i < 1/255
    stop before i if T·(1 - α_i) < 1e-4; else C += c_i α_i T, D += z_i α_i T, T *= 1 - α_i
    rgb = C + T·bg, alpha = 1 - T.
The reference twin in plain torch is ``composite.composite_torch``.

Arithmetic runs in the arrays' dtype (float32 as on the GPU; float64 in the gradient
tests): pixel centres come from ``centres [max(W, H)]`` and the constants ½, 1, 0.99 from
``k [3]`` (``constants``), since numba types Python literals as float64.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from .jit import njit, prange

ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4


@njit(inline="always")
def _footprint(k, mx, my, ca, cb, cc, op, lim, x0, y0, x_end, y_end):
    """Pixel box [px0, px1) × [py0, py1) inside the tile where Gaussian k can reach α ≥ 1/255
    (``lim`` = ln(255·o) in float64, shared with ``_span_setup``).

    α ≥ 1/255 needs dᵀ·conic·d ≤ 2 ln(255·o): an ellipse whose bounding box has half-sizes
    sqrt(2 ln(255·o)·Σ_xx), sqrt(2 ln(255·o)·Σ_yy). Visiting only those pixels is exactly
    the reference's visit of every tile pixel (the others are skipped by the α rule anyway).
    (Computing it once per Gaussian instead of per entry was measured: no faster.)
    """
    o = op[k]
    if o < ALPHA_MIN:
        return 0, 0, 0, 0
    det = ca[k] * cc[k] - cb[k] * cb[k]
    ext = 2.0 * lim * (1.0 + 1e-4)  # margin for rounding
    hx = math.sqrt(ext * cc[k] / det) + 1e-3
    hy = math.sqrt(ext * ca[k] / det) + 1e-3
    px0 = max(x0, int(math.ceil(mx[k] - hx - 0.5)))
    px1 = min(x_end, int(math.floor(mx[k] + hx - 0.5)) + 1)
    py0 = max(y0, int(math.ceil(my[k] - hy - 0.5)))
    py1 = min(y_end, int(math.floor(my[k] + hy - 0.5)) + 1)
    return px0, px1, py0, py1


@njit(inline="always")
def _span_setup(a, b, c, lim):
    """Per Gaussian, for ``_row_span``: (2·a·L, det) in float64, α ≥ 1/255 holding only where
    ½ dᵀ·conic·d ≤ L. L is ln(255·o) widened by a bound on the rounding of the kernels' float32
    power and of exp, so every pixel whose computed α passes is in the span (the exact test
    still runs on each). The power's terms a·dx², c·dy², |b·dx·dy| are each about
    ≤ 2·ln(255·o)·ac/det inside the footprint box (up to its margins), and its products, sums
    and the difference dx = pₓ − μₓ round by ≈ 20·2⁻²⁴ ≈ 1.2e-6 of them; the slack taken,
    8e-6·ln(255·o)·ac/det + 1e-3, holds that about 6 times over (it would fall short only
    past ac/det ≈ 7e6, where the float32 det of ``_footprint`` itself breaks down).
    (-1, det): no restriction, the whole box (a conic not positive definite)."""
    a64, b64, c64 = np.float64(a), np.float64(b), np.float64(c)
    det = a64 * c64 - b64 * b64
    if not (det > 0.0 and a64 > 0.0):
        return -1.0, det
    return 2.0 * a64 * (lim + 1e-3 + 8e-6 * lim * a64 * c64 / det), det


@njit(inline="always")
def _row_span(two_a_lim, det, a, b, gx, dy, px0, px1):
    """The pixels [lo, hi) ⊆ [px0, px1) of the row at ``dy`` (pixel centre minus μ_y) that can
    reach α ≥ 1/255: between the roots of a dx² + 2b dx dy + c dy² = 2L in dx = pₓ + ½ − μₓ,
    widened by 1e-3 px. Visiting only those is the per-pixel test's result, in fewer steps."""
    if two_a_lim < 0.0:
        return px0, px1
    dy64, a64 = np.float64(dy), np.float64(a)
    q = two_a_lim - det * dy64 * dy64
    if q < 0.0:
        return px0, px0
    half_width = math.sqrt(q) / a64
    mid = np.float64(gx) - 0.5 - np.float64(b) * dy64 / a64
    lo_f, hi_f = math.ceil(mid - half_width - 1e-3), math.floor(mid + half_width + 1e-3) + 1.0
    lo = px0 if not lo_f > px0 else (px1 if lo_f >= px1 else int(lo_f))  # NaN: the whole box
    hi = px1 if not hi_f < px1 else (px0 if hi_f <= px0 else int(hi_f))
    return lo, max(lo, hi)


@njit(parallel=True, cache=True, fastmath=False)
def forward(offsets, ids, mx, my, ca, cb, cc, op, col, dep, bg, width, height, tile, tiles_x, centres, k,
            out_rgb, out_T, out_last, out_depth):
    """Composite every tile. Entry arrays are [M]; outputs [H, W(, 3)].

    Entry-major inside a tile: each entry visits, row by row, only the span of its α ≥ 1/255
    ellipse (``_row_span``; on the wide town's blocks a quarter of its box's pixels lie
    outside), front to back, with per-pixel transmittance, so small Gaussians cost little.
    The entry's own values sit in locals (as its gradient sums do in ``backward``): the
    arithmetic and its order are those of a visit of every box pixel, so the result is the
    same to the bit (measured on 6 block photos of the wide town: forward and backward
    equal, 0.82× and 0.84× the time).
    """
    n_tiles = offsets.shape[0] - 1
    half, one, amax = k[0], k[1], k[2]  # in the arrays' dtype: float32 stays float32
    for t in prange(n_tiles):
        start, end = offsets[t], offsets[t + 1]
        x0, y0 = (t % tiles_x) * tile, (t // tiles_x) * tile
        x_end, y_end = min(x0 + tile, width), min(y0 + tile, height)
        for py in range(y0, y_end):
            for px in range(x0, x_end):
                out_T[py, px] = 1.0
                out_last[py, px] = start
                out_rgb[py, px, 0] = out_rgb[py, px, 1] = out_rgb[py, px, 2] = 0.0
                out_depth[py, px] = 0.0
        done = np.zeros((tile, tile), np.bool_)
        n_live = (x_end - x0) * (y_end - y0)
        for e in range(start, end):
            g = ids[e]
            gx, gy, a, b, c, o = mx[g], my[g], ca[g], cb[g], cc[g], op[g]
            lim = math.log(o / ALPHA_MIN)  # float64: ln(255·o)
            px0, px1, py0, py1 = _footprint(g, mx, my, ca, cb, cc, op, lim, x0, y0, x_end, y_end)
            c_r, c_g, c_b, z = col[g, 0], col[g, 1], col[g, 2], dep[g]
            two_a_lim, det = _span_setup(a, b, c, lim)
            for py in range(py0, py1):
                ly = py - y0
                dy = centres[py] - gy
                cyy = c * dy * dy
                lo, hi = _row_span(two_a_lim, det, a, b, gx, dy, px0, px1)
                for px in range(lo, hi):
                    lx = px - x0
                    if done[ly, lx]:
                        continue
                    dx = centres[px] - gx
                    power = -half * (a * dx * dx + cyy) - b * dx * dy
                    if power > 0.0:
                        continue
                    alpha = min(amax, o * math.exp(power))
                    if alpha < ALPHA_MIN:
                        continue
                    T = out_T[py, px]
                    test_T = T * (one - alpha)
                    if test_T < T_MIN:
                        done[ly, lx] = True
                        n_live -= 1
                        continue
                    w = alpha * T
                    out_rgb[py, px, 0] += c_r * w
                    out_rgb[py, px, 1] += c_g * w
                    out_rgb[py, px, 2] += c_b * w
                    out_depth[py, px] += z * w
                    out_T[py, px] = test_T
                    out_last[py, px] = e + 1
            if n_live == 0:
                break
        for py in range(y0, y_end):
            for px in range(x0, x_end):
                T = out_T[py, px]
                out_rgb[py, px, 0] += T * bg[0]
                out_rgb[py, px, 1] += T * bg[1]
                out_rgb[py, px, 2] += T * bg[2]


@njit(parallel=True, cache=True, fastmath=False)
def backward(offsets, ids, mx, my, ca, cb, cc, op, col, dep, bg, width, height, tile, tiles_x, centres, k,
             out_T, out_last, g_rgb, g_alpha, g_depth,
             g_mean, g_conic, g_op, g_col, g_dep):
    """Gradients per entry e (``g_mean [M, 2]``, ``g_conic [M, 3]``, ``g_op [M]``, ``g_col [M, 3]``,
    ``g_dep [M]``: column views of one [M, 10] array; zeroed here), accumulated back to front per pixel. Each entry
    belongs to one tile, so no two threads write the same row; ``gather`` sums entries
    into Gaussians."""
    n_tiles = offsets.shape[0] - 1
    half, one, amax = k[0], k[1], k[2]  # in the arrays' dtype: float32 stays float32
    for t in prange(n_tiles):
        start = offsets[t]
        x0, y0 = (t % tiles_x) * tile, (t // tiles_x) * tile
        x_end, y_end = min(x0 + tile, width), min(y0 + tile, height)
        T = np.empty((tile, tile), out_T.dtype)  # transmittance in front of the current entry
        acc = np.zeros((tile, tile), out_T.dtype)  # Σ behind (c·g + z·gd) w / T_behind
        tail = np.empty((tile, tile), out_T.dtype)  # T_final (g_alpha − bg·g_rgb)
        for e in range(start, offsets[t + 1]):  # this tile's entries: zeroed here, in cache
            g_mean[e, 0] = g_mean[e, 1] = g_op[e] = g_dep[e] = 0.0
            g_conic[e, 0] = g_conic[e, 1] = g_conic[e, 2] = g_col[e, 0] = g_col[e, 1] = g_col[e, 2] = 0.0
        last_k = start
        for py in range(y0, y_end):
            for px in range(x0, x_end):
                T[py - y0, px - x0] = out_T[py, px]
                bg_g = bg[0] * g_rgb[py, px, 0] + bg[1] * g_rgb[py, px, 1] + bg[2] * g_rgb[py, px, 2]
                tail[py - y0, px - x0] = out_T[py, px] * (g_alpha[py, px] - bg_g)
                last_k = max(last_k, out_last[py, px])
        for e in range(last_k - 1, start - 1, -1):
            g = ids[e]
            gx, gy, a, b, c, o = mx[g], my[g], ca[g], cb[g], cc[g], op[g]
            lim = math.log(o / ALPHA_MIN)  # float64: ln(255·o)
            px0, px1, py0, py1 = _footprint(g, mx, my, ca, cb, cc, op, lim, x0, y0, x_end, y_end)
            c_r, c_g, c_b, z = col[g, 0], col[g, 1], col[g, 2], dep[g]
            # this entry's sums, in registers (zeros of the arrays' dtype), stored once at the end
            s_mx, s_my, s_ca, s_cb, s_cc = g_mean[e, 0], g_mean[e, 1], g_conic[e, 0], g_conic[e, 1], g_conic[e, 2]
            s_o, s_r, s_g, s_b, s_z = g_op[e], g_col[e, 0], g_col[e, 1], g_col[e, 2], g_dep[e]
            two_a_lim, det = _span_setup(a, b, c, lim)
            for py in range(py0, py1):
                ly = py - y0
                dy = centres[py] - gy
                cyy = c * dy * dy
                lo, hi = _row_span(two_a_lim, det, a, b, gx, dy, px0, px1)
                for px in range(lo, hi):
                    if e >= out_last[py, px]:
                        continue
                    dx = centres[px] - gx
                    power = -half * (a * dx * dx + cyy) - b * dx * dy
                    if power > 0.0:
                        continue
                    G = math.exp(power)
                    alpha = min(amax, o * G)
                    if alpha < ALPHA_MIN:
                        continue
                    lx = px - x0
                    one_minus = one - alpha
                    Tk = T[ly, lx] / one_minus
                    T[ly, lx] = Tk
                    w = alpha * Tk
                    gR, gG, gB, gD = g_rgb[py, px, 0], g_rgb[py, px, 1], g_rgb[py, px, 2], g_depth[py, px]
                    s_r += w * gR
                    s_g += w * gG
                    s_b += w * gB
                    s_z += w * gD
                    own = c_r * gR + c_g * gG + c_b * gB + z * gD
                    dL_dalpha = Tk * (own - acc[ly, lx]) + tail[ly, lx] / one_minus
                    acc[ly, lx] = alpha * own + one_minus * acc[ly, lx]
                    if o * G > ALPHA_MAX:
                        continue  # clamped: no gradient through α
                    s_o += G * dL_dalpha
                    dL_dpower = alpha * dL_dalpha
                    s_mx += dL_dpower * (a * dx + b * dy)
                    s_my += dL_dpower * (b * dx + c * dy)
                    s_ca += -half * dL_dpower * dx * dx
                    s_cb += -dL_dpower * dx * dy
                    s_cc += -half * dL_dpower * dy * dy
            g_mean[e, 0], g_mean[e, 1], g_conic[e, 0], g_conic[e, 1], g_conic[e, 2] = s_mx, s_my, s_ca, s_cb, s_cc
            g_op[e], g_col[e, 0], g_col[e, 1], g_col[e, 2], g_dep[e] = s_o, s_r, s_g, s_b, s_z


@njit(parallel=True, cache=True)
def gather(order, starts, slots, entry, mean, conic, op, col, dep):
    """Sum each Gaussian's entry gradients over q ∈ [starts[j], starts[j + 1]):
    Σ entry[slots[q]] (``entry [M, 10]``: mean 2, conic 3, opacity, colour 3, depth) into row
    order[j] of ``mean [N, 2]``, ``conic [N, 3]``, ``op [N]``, ``col [N, 3]``, ``dep [N]``
    (rows of hidden Gaussians are left alone: zero them before). Gaussian-major, so the
    Gaussians are split over threads without atomics."""
    for j in prange(order.shape[0]):
        acc = np.zeros(10, entry.dtype)
        for q in range(starts[j], starts[j + 1]):
            e = slots[q]
            for d in range(10):
                acc[d] += entry[e, d]
        g = order[j]
        mean[g, 0], mean[g, 1] = acc[0], acc[1]
        conic[g, 0], conic[g, 1], conic[g, 2] = acc[2], acc[3], acc[4]
        op[g] = acc[5]
        col[g, 0], col[g, 1], col[g, 2] = acc[6], acc[7], acc[8]
        dep[g] = acc[9]


@njit(cache=True)
def depth_order(radii, key_bits, n_passes):
    """Indices of the Gaussians with both ``radii [N, 2] > 0``, front to back.

    ``key_bits [N]``: the depths' IEEE bits as signed integers (int32 or int64 views);
    visible depths are > 0, and positive floats order like their bit patterns. A stable
    LSD radix sort, 11 bits per pass (``n_passes`` = 3 for float32, 6 for float64).
    """
    n = radii.shape[0]
    count = 0
    for i in range(n):
        if radii[i, 0] > 0 and radii[i, 1] > 0:
            count += 1
    idx, keys = np.empty(count, np.int64), np.empty(count, np.int64)
    c = 0
    for i in range(n):
        if radii[i, 0] > 0 and radii[i, 1] > 0:
            idx[c], keys[c] = i, key_bits[i]
            c += 1
    idx2, keys2 = np.empty_like(idx), np.empty_like(keys)
    hist = np.empty(2049, np.int64)
    for p in range(n_passes):
        shift = 11 * p
        hist[:] = 0
        for j in range(count):
            hist[((keys[j] >> shift) & 2047) + 1] += 1
        if hist.max() == count:
            continue  # every key has this digit: the pass would not move anything
        for d in range(2048):
            hist[d + 1] += hist[d]
        for j in range(count):
            d = (keys[j] >> shift) & 2047
            idx2[hist[d]], keys2[hist[d]] = idx[j], keys[j]
            hist[d] += 1
        idx, idx2, keys, keys2 = idx2, idx, keys2, keys
    return idx


BIN_BLOCK = 4096  # Gaussians per parallel work item of the binning


@njit(parallel=True, cache=True)
def bin_tiles(order, mx, my, rx, ry, width, height, tile, active):
    """Tile bins of the Gaussians ``order [V]`` (visible, front to back):
    (ids [M], offsets [T+1], starts [V+1], slots [M]).

    A Gaussian is listed in every tile its box [μ − r, μ + r] touches whose ``active [T]``
    (bool, tiles row-major) is set; the other tiles get empty lists. A counting sort by
    tile keeps the depth order inside each tile. ``slots[starts[j]:starts[j+1]]`` are the
    entries of Gaussian ``order[j]`` (for ``gather``). In parallel over blocks of ``order``:
    per-block tile counts, then each block writes after the blocks in front of it.
    """
    tiles_x, tiles_y = (width + tile - 1) // tile, (height + tile - 1) // tile
    n_tiles, n = tiles_x * tiles_y, order.shape[0]
    n_blocks = (n + BIN_BLOCK - 1) // BIN_BLOCK
    rect = np.empty((n, 4), np.int64)
    counts = np.zeros((n_blocks, n_tiles), np.int64)
    area = np.empty(n + 1, np.int64)
    for b in prange(n_blocks):
        for j in range(b * BIN_BLOCK, min(n, (b + 1) * BIN_BLOCK)):
            i = order[j]
            x0 = min(max(int(math.floor((mx[i] - rx[i]) / tile)), 0), tiles_x)
            x1 = min(max(int(math.ceil((mx[i] + rx[i]) / tile)), 0), tiles_x)
            y0 = min(max(int(math.floor((my[i] - ry[i]) / tile)), 0), tiles_y)
            y1 = min(max(int(math.ceil((my[i] + ry[i]) / tile)), 0), tiles_y)
            rect[j, 0], rect[j, 1], rect[j, 2], rect[j, 3] = x0, x1, y0, y1
            listed = 0
            for ty in range(y0, y1):
                for tx in range(x0, x1):
                    if active[ty * tiles_x + tx]:
                        counts[b, ty * tiles_x + tx] += 1
                        listed += 1
            area[j + 1] = listed
    area[0] = 0
    starts = np.cumsum(area)
    offsets = np.zeros(n_tiles + 1, np.int64)
    cursor = np.empty((n_blocks, n_tiles), np.int64)  # where block b writes into tile t
    total = 0
    for t in range(n_tiles):
        offsets[t] = total
        for b in range(n_blocks):
            cursor[b, t] = total
            total += counts[b, t]
    offsets[n_tiles] = total
    ids, slots = np.empty(total, np.int64), np.empty(total, np.int64)
    for b in prange(n_blocks):
        for j in range(b * BIN_BLOCK, min(n, (b + 1) * BIN_BLOCK)):
            q = starts[j]
            for ty in range(rect[j, 2], rect[j, 3]):
                for tx in range(rect[j, 0], rect[j, 1]):
                    t = ty * tiles_x + tx
                    if not active[t]:
                        continue
                    ids[cursor[b, t]] = order[j]
                    slots[q] = cursor[b, t]
                    cursor[b, t] += 1
                    q += 1
    return ids, offsets, starts, slots


def set_threads(n: int | None) -> None:
    """Threads the kernels use (None: numba's default, the number of cores)."""
    numba.set_num_threads(n or numba.config.NUMBA_NUM_THREADS)


def constants(width: int, height: int, dtype) -> tuple[np.ndarray, np.ndarray]:
    """(pixel centres ``[max(W, H)]``, ``[½, 1, α_max]``) in ``dtype`` for the kernels."""
    return (np.arange(max(width, height), dtype=dtype) + dtype(0.5)).astype(dtype), \
        np.array([0.5, 1.0, ALPHA_MAX], dtype)


def empty_outputs(height: int, width: int, dtype) -> tuple[np.ndarray, ...]:
    return (np.empty((height, width, 3), dtype), np.empty((height, width), dtype),
            np.empty((height, width), np.int64), np.empty((height, width), dtype))


@njit(inline="always")
def _axpy(a, b, w):
    """a += w·b over 1-D views from 0 (a loop LLVM vectorises)."""
    for x in range(a.shape[0]):
        a[x] += w * b[x]


@njit(parallel=True, cache=True)
def blur(src, g, tmp, out):
    """Separable zero-padded blur of ``src [C, H, W]`` with the symmetric 1-D kernel ``g [K]``
    (K odd) along x into ``tmp`` and then along y into ``out`` (all C-contiguous).

    A zero-padded correlation with a symmetric kernel is its own adjoint, so the same call
    is the backward. The inner loops run along contiguous rows and vectorise.
    """
    n_ch, height, width = src.shape
    r = g.shape[0] // 2
    for row in prange(n_ch * height):
        s_row, t_row = src[row // height, row % height], tmp[row // height, row % height]
        t_row[:] = 0.0
        for k in range(g.shape[0]):
            sh = k - r
            lo, hi = max(0, -sh), min(width, width - sh)
            _axpy(t_row[lo:hi], s_row[lo + sh:hi + sh], g[k])
    for row in prange(n_ch * height):
        ch, y = row // height, row % height
        o_row = out[ch, y]
        o_row[:] = 0.0
        for k in range(g.shape[0]):
            yy = y + k - r
            if 0 <= yy < height:
                _axpy(o_row, tmp[ch, yy], g[k])
