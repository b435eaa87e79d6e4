"""Compiled CPU kernels (numba) of tile compositing: forward and its hand-written backward.

Inputs are gathered per (tile, Gaussian) entry, in tile-then-depth order, so each tile
reads one contiguous slice and each entry's gradient is written by exactly one thread
(no atomics); the caller scatters entry gradients back to Gaussians.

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


@njit(parallel=True, cache=True, fastmath=False)
def forward(offsets, mx, my, ca, cb, cc, op, col, dep, bg, width, height, tile, tiles_x,
            out_rgb, out_T, out_last, out_depth):
    """Composite every tile. ``entry`` arrays are [M]; outputs [H, W(, 3)]."""
    n_tiles = offsets.shape[0] - 1
    for t in prange(n_tiles):
        start, end = offsets[t], offsets[t + 1]
        x0 = (t % tiles_x) * tile
        y0 = (t // tiles_x) * tile
        for py in range(y0, min(y0 + tile, height)):
            for px in range(x0, min(x0 + tile, width)):
                fx, fy = px + 0.5, py + 0.5
                T = 1.0
                r = g = b = d = 0.0
                last = start
                for k in range(start, end):
                    dx, dy = fx - mx[k], fy - my[k]
                    power = -0.5 * (ca[k] * dx * dx + cc[k] * dy * dy) - cb[k] * dx * dy
                    if power > 0.0:
                        continue
                    alpha = min(ALPHA_MAX, op[k] * math.exp(power))
                    if alpha < ALPHA_MIN:
                        continue
                    test_T = T * (1.0 - alpha)
                    if test_T < T_MIN:
                        break
                    w = alpha * T
                    r += col[k, 0] * w
                    g += col[k, 1] * w
                    b += col[k, 2] * w
                    d += dep[k] * w
                    T = test_T
                    last = k + 1
                out_rgb[py, px, 0] = r + T * bg[0]
                out_rgb[py, px, 1] = g + T * bg[1]
                out_rgb[py, px, 2] = b + T * bg[2]
                out_T[py, px] = T
                out_last[py, px] = last
                out_depth[py, px] = d


@njit(parallel=True, cache=True, fastmath=False)
def backward(offsets, mx, my, ca, cb, cc, op, col, dep, bg, width, height, tile, tiles_x,
             out_T, out_last, g_rgb, g_alpha, g_depth,
             g_mean, g_conic, g_op, g_col, g_dep):
    """Gradients per entry (``g_mean [M, 2]``, ``g_conic [M, 3]``, ``g_op``, ``g_col``, ``g_dep``),
    accumulated into the zero-initialised outputs, back to front per pixel."""
    n_tiles = offsets.shape[0] - 1
    for t in prange(n_tiles):
        start = offsets[t]
        x0 = (t % tiles_x) * tile
        y0 = (t // tiles_x) * tile
        for py in range(y0, min(y0 + tile, height)):
            for px in range(x0, min(x0 + tile, width)):
                fx, fy = px + 0.5, py + 0.5
                T_final = out_T[py, px]
                gr, gg, gb = g_rgb[py, px, 0], g_rgb[py, px, 1], g_rgb[py, px, 2]
                gd = g_depth[py, px]
                # d(rgb)/dα and d(alpha)/dα share the factor T_final / (1 - α)
                g_tail = g_alpha[py, px] - (bg[0] * gr + bg[1] * gg + bg[2] * gb)
                g_tail *= T_final
                acc = 0.0  # Σ_{j behind} (c_j·g + z_j·gd) w_j / T_behind, built back to front
                T = T_final
                for k in range(out_last[py, px] - 1, start - 1, -1):
                    dx, dy = fx - mx[k], fy - my[k]
                    power = -0.5 * (ca[k] * dx * dx + cc[k] * dy * dy) - cb[k] * dx * dy
                    if power > 0.0:
                        continue
                    G = math.exp(power)
                    alpha = min(ALPHA_MAX, op[k] * G)
                    if alpha < ALPHA_MIN:
                        continue
                    one_minus = 1.0 - alpha
                    T = T / one_minus  # transmittance in front of entry k
                    w = alpha * T
                    g_col[k, 0] += w * gr
                    g_col[k, 1] += w * gg
                    g_col[k, 2] += w * gb
                    g_dep[k] += w * gd
                    own = col[k, 0] * gr + col[k, 1] * gg + col[k, 2] * gb + dep[k] * gd
                    dL_dalpha = T * (own - acc) + g_tail / one_minus
                    acc = alpha * own + one_minus * acc
                    if op[k] * G > ALPHA_MAX:
                        continue  # clamped: no gradient through α
                    g_op[k] += G * dL_dalpha
                    dL_dpower = alpha * dL_dalpha
                    g_mean[k, 0] += dL_dpower * (ca[k] * dx + cb[k] * dy)
                    g_mean[k, 1] += dL_dpower * (cb[k] * dx + cc[k] * dy)
                    g_conic[k, 0] += -0.5 * dL_dpower * dx * dx
                    g_conic[k, 1] += -dL_dpower * dx * dy
                    g_conic[k, 2] += -0.5 * dL_dpower * dy * dy


def set_threads(n: int | None) -> None:
    """Threads the kernels use (None: numba's default, the number of cores)."""
    numba.set_num_threads(n or numba.config.NUMBA_NUM_THREADS)


def empty_outputs(height: int, width: int, dtype) -> tuple[np.ndarray, ...]:
    return (np.empty((height, width, 3), dtype), np.empty((height, width), dtype),
            np.empty((height, width), np.int64), np.empty((height, width), dtype))
