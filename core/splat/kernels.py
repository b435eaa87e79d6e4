"""Compiled CPU kernels (numba) of tile compositing: forward and its hand-written backward.

Gaussian attributes are [N] arrays; ``ids [M]`` lists the (tile, Gaussian) entries in
tile-then-depth order and ``offsets [T + 1]`` delimits each tile's slice. Each entry's
gradient is written by exactly one thread (no atomics) and then summed into its
Gaussian by ``scatter``.

Per pixel p (centre at +0.5), front to back over its tile's entries i:
    power_i = -½(a dx² + c dy²) - b dx dy,   dx = p_x - μ_x, dy = p_y - μ_y
    α_i = min(0.99, o_i exp(power_i)); skipped if power_i > 0 or α_i < 1/255
    stop before i if T·(1 - α_i) < 1e-4; else C += c_i α_i T, D += z_i α_i T, T *= 1 - α_i
    rgb = C + T·bg, alpha = 1 - T.
The reference twin in plain torch is ``composite.composite_torch``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4


@njit(inline="always")
def _footprint(k, mx, my, ca, cb, cc, op, x0, y0, x_end, y_end):
    # k is a Gaussian index here
    """Pixel box [px0, px1) × [py0, py1) inside the tile where entry k can reach α ≥ 1/255.

    α ≥ 1/255 needs dᵀ·conic·d ≤ 2 ln(255·o): an ellipse whose bounding box has half-sizes
    sqrt(2 ln(255·o)·Σ_xx), sqrt(2 ln(255·o)·Σ_yy). Visiting only those pixels is exactly
    the reference's visit of every tile pixel (the others are skipped by the α rule anyway).
    """
    o = op[k]
    if o < ALPHA_MIN:
        return 0, 0, 0, 0
    det = ca[k] * cc[k] - cb[k] * cb[k]
    ext = 2.0 * math.log(o / ALPHA_MIN) * (1.0 + 1e-4)  # margin for rounding
    hx = math.sqrt(ext * cc[k] / det) + 1e-3
    hy = math.sqrt(ext * ca[k] / det) + 1e-3
    px0 = max(x0, int(math.ceil(mx[k] - hx - 0.5)))
    px1 = min(x_end, int(math.floor(mx[k] + hx - 0.5)) + 1)
    py0 = max(y0, int(math.ceil(my[k] - hy - 0.5)))
    py1 = min(y_end, int(math.floor(my[k] + hy - 0.5)) + 1)
    return px0, px1, py0, py1


@njit(parallel=True, cache=True, fastmath=False)
def forward(offsets, ids, mx, my, ca, cb, cc, op, col, dep, bg, width, height, tile, tiles_x,
            out_rgb, out_T, out_last, out_depth):
    """Composite every tile. Entry arrays are [M]; outputs [H, W(, 3)].

    Entry-major inside a tile: each entry visits only the pixels of its α ≥ 1/255 box,
    front to back, with per-pixel transmittance, so small Gaussians cost little.
    """
    n_tiles = offsets.shape[0] - 1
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
            k = ids[e]
            px0, px1, py0, py1 = _footprint(k, mx, my, ca, cb, cc, op, x0, y0, x_end, y_end)
            for py in range(py0, py1):
                for px in range(px0, px1):
                    if done[py - y0, px - x0]:
                        continue
                    dx, dy = px + 0.5 - mx[k], py + 0.5 - my[k]
                    power = -0.5 * (ca[k] * dx * dx + cc[k] * dy * dy) - cb[k] * dx * dy
                    if power > 0.0:
                        continue
                    alpha = min(ALPHA_MAX, op[k] * math.exp(power))
                    if alpha < ALPHA_MIN:
                        continue
                    T = out_T[py, px]
                    test_T = T * (1.0 - alpha)
                    if test_T < T_MIN:
                        done[py - y0, px - x0] = True
                        n_live -= 1
                        continue
                    w = alpha * T
                    out_rgb[py, px, 0] += col[k, 0] * w
                    out_rgb[py, px, 1] += col[k, 1] * w
                    out_rgb[py, px, 2] += col[k, 2] * w
                    out_depth[py, px] += dep[k] * w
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
def backward(offsets, ids, mx, my, ca, cb, cc, op, col, dep, bg, width, height, tile, tiles_x,
             out_T, out_last, g_rgb, g_alpha, g_depth,
             g_mean, g_conic, g_op, g_col, g_dep):
    """Gradients per entry e (``g_mean [M, 2]``, ``g_conic [M, 3]``, ``g_op``, ``g_col``, ``g_dep``),
    accumulated into the zero-initialised outputs, back to front per pixel. Each entry
    belongs to one tile, so no two threads write the same row; ``scatter`` sums entries
    into Gaussians."""
    n_tiles = offsets.shape[0] - 1
    for t in prange(n_tiles):
        start = offsets[t]
        x0, y0 = (t % tiles_x) * tile, (t // tiles_x) * tile
        x_end, y_end = min(x0 + tile, width), min(y0 + tile, height)
        T = np.empty((tile, tile), out_T.dtype)  # transmittance in front of the current entry
        acc = np.zeros((tile, tile), out_T.dtype)  # Σ behind (c·g + z·gd) w / T_behind
        tail = np.empty((tile, tile), out_T.dtype)  # T_final (g_alpha − bg·g_rgb)
        last_k = start
        for py in range(y0, y_end):
            for px in range(x0, x_end):
                T[py - y0, px - x0] = out_T[py, px]
                bg_g = bg[0] * g_rgb[py, px, 0] + bg[1] * g_rgb[py, px, 1] + bg[2] * g_rgb[py, px, 2]
                tail[py - y0, px - x0] = out_T[py, px] * (g_alpha[py, px] - bg_g)
                last_k = max(last_k, out_last[py, px])
        for e in range(last_k - 1, start - 1, -1):
            k = ids[e]
            px0, px1, py0, py1 = _footprint(k, mx, my, ca, cb, cc, op, x0, y0, x_end, y_end)
            for py in range(py0, py1):
                for px in range(px0, px1):
                    if e >= out_last[py, px]:
                        continue
                    dx, dy = px + 0.5 - mx[k], py + 0.5 - my[k]
                    power = -0.5 * (ca[k] * dx * dx + cc[k] * dy * dy) - cb[k] * dx * dy
                    if power > 0.0:
                        continue
                    G = math.exp(power)
                    alpha = min(ALPHA_MAX, op[k] * G)
                    if alpha < ALPHA_MIN:
                        continue
                    ly, lx = py - y0, px - x0
                    one_minus = 1.0 - alpha
                    Tk = T[ly, lx] / one_minus
                    T[ly, lx] = Tk
                    w = alpha * Tk
                    gr, gg, gb, gd = g_rgb[py, px, 0], g_rgb[py, px, 1], g_rgb[py, px, 2], g_depth[py, px]
                    g_col[e, 0] += w * gr
                    g_col[e, 1] += w * gg
                    g_col[e, 2] += w * gb
                    g_dep[e] += w * gd
                    own = col[k, 0] * gr + col[k, 1] * gg + col[k, 2] * gb + dep[k] * gd
                    dL_dalpha = Tk * (own - acc[ly, lx]) + tail[ly, lx] / one_minus
                    acc[ly, lx] = alpha * own + one_minus * acc[ly, lx]
                    if op[k] * G > ALPHA_MAX:
                        continue  # clamped: no gradient through α
                    g_op[e] += G * dL_dalpha
                    dL_dpower = alpha * dL_dalpha
                    g_mean[e, 0] += dL_dpower * (ca[k] * dx + cb[k] * dy)
                    g_mean[e, 1] += dL_dpower * (cb[k] * dx + cc[k] * dy)
                    g_conic[e, 0] += -0.5 * dL_dpower * dx * dx
                    g_conic[e, 1] += -dL_dpower * dx * dy
                    g_conic[e, 2] += -0.5 * dL_dpower * dy * dy


@njit(cache=True)
def scatter(ids, entry, out):
    """out[ids[e], :] += entry[e, :] for every entry; ``entry [M, D]``, ``out [N, D]``."""
    for e in range(ids.shape[0]):
        i = ids[e]
        for j in range(entry.shape[1]):
            out[i, j] += entry[e, j]


@njit(cache=True)
def bin_tiles(order, mx, my, rx, ry, width, height, tile):
    """Tile bins of the Gaussians ``order`` (visible, front to back): (ids [M], offsets [T+1]).

    A Gaussian is listed in every tile its box [μ − r, μ + r] touches; counting sort by
    tile keeps the depth order inside each tile.
    """
    tiles_x, tiles_y = (width + tile - 1) // tile, (height + tile - 1) // tile
    n = order.shape[0]
    rect = np.empty((n, 4), np.int64)
    counts = np.zeros(tiles_x * tiles_y + 1, np.int64)
    for j in range(n):
        i = order[j]
        x0 = min(max(int(math.floor((mx[i] - rx[i]) / tile)), 0), tiles_x)
        x1 = min(max(int(math.ceil((mx[i] + rx[i]) / tile)), 0), tiles_x)
        y0 = min(max(int(math.floor((my[i] - ry[i]) / tile)), 0), tiles_y)
        y1 = min(max(int(math.ceil((my[i] + ry[i]) / tile)), 0), tiles_y)
        rect[j, 0], rect[j, 1], rect[j, 2], rect[j, 3] = x0, x1, y0, y1
        for ty in range(y0, y1):
            for tx in range(x0, x1):
                counts[ty * tiles_x + tx + 1] += 1
    offsets = np.cumsum(counts)
    cursor = offsets[:-1].copy()
    ids = np.empty(offsets[-1], np.int64)
    for j in range(n):
        for ty in range(rect[j, 2], rect[j, 3]):
            for tx in range(rect[j, 0], rect[j, 1]):
                t = ty * tiles_x + tx
                ids[cursor[t]] = order[j]
                cursor[t] += 1
    return ids, offsets


def set_threads(n: int | None) -> None:
    """Threads the kernels use (None: numba's default, the number of cores)."""
    numba.set_num_threads(n or numba.config.NUMBA_NUM_THREADS)


def empty_outputs(height: int, width: int, dtype) -> tuple[np.ndarray, ...]:
    return (np.empty((height, width, 3), dtype), np.empty((height, width), dtype),
            np.empty((height, width), np.int64), np.empty((height, width), dtype))
