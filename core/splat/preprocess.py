"""Fused per-Gaussian preprocessing (numba): projection, EWA covariance, SH colour, opacity,
with its hand-written backward. The plain-torch twin is ``project.project`` + ``sh.sh_to_color``
differentiated by autograd; tests compare the two.

Forward, per Gaussian (camera ``cam_from_world = [R | t]``, intrinsics fx, fy, cx, cy):
    p = R μ + t;  J = [[fx/z, 0, −fx u/z²], [0, fy/z, −fy v/z²]] (u, v = clamped x, y)
    Σ = (R_q S)(R_q S)ᵀ;  Σ₂ = (J R) Σ (J R)ᵀ + 0.3 I;  conic = Σ₂⁻¹
    μ₂ = (fx x/z + cx, fy y/z + cy);  colour = max(SH(dir) + 0.5, 0);  o = sigmoid(logit)
A Gaussian outside the depth range, or whose box surely misses the picture (``_surely_outside``,
a bound from its largest scale), gets no covariance and no colour: conics and colours are
defined only where radii > 0 (the compositor reads no others; the cull changes no radius).
The per-Gaussian work sits in the parallel loop itself: on a block of the wide town (248k
Gaussians, a fifth to a half of them in the picture) the cull alone took the forward to 0.87×,
the cull with the former 30-argument call per Gaussian inlined to 0.31×.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from .jit import njit, prange

from .sh import C0, C1, C2, C3

EPS2D = 0.3
BLOCK = 1024  # Gaussians per parallel work item


# Small matrices are tuples (row-major): numba keeps them in registers, no heap arrays.


@njit(cache=True)
def _rotmat(w, x, y, z):
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


@njit(cache=True)
def _mm3(A, B):
    """3×3 @ 3×3."""
    return (A[0] * B[0] + A[1] * B[3] + A[2] * B[6], A[0] * B[1] + A[1] * B[4] + A[2] * B[7],
            A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
            A[3] * B[0] + A[4] * B[3] + A[5] * B[6], A[3] * B[1] + A[4] * B[4] + A[5] * B[7],
            A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
            A[6] * B[0] + A[7] * B[3] + A[8] * B[6], A[6] * B[1] + A[7] * B[4] + A[8] * B[7],
            A[6] * B[2] + A[7] * B[5] + A[8] * B[8])


@njit(cache=True)
def _tr3(A):
    return (A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8])


@njit(cache=True)
def _scale_cols(A, s0, s1, s2):
    return (A[0] * s0, A[1] * s1, A[2] * s2, A[3] * s0, A[4] * s1, A[5] * s2, A[6] * s0, A[7] * s1, A[8] * s2)


@njit(cache=True)
def _camera_tuple(R):
    return (R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2])


@njit(cache=True)
def _jw(R, fx, fy, z, u, v):
    """Rows of T = J R (2×3) as two 3-tuples."""
    a, c = fx / z, -fx * u / (z * z)
    b, d = fy / z, -fy * v / (z * z)
    return ((a * R[0] + c * R[6], a * R[1] + c * R[7], a * R[2] + c * R[8]),
            (b * R[3] + d * R[6], b * R[4] + d * R[7], b * R[5] + d * R[8]))


@njit(cache=True)
def _quad(r, S, q):
    """rᵀ S q for 3-tuples r, q and a 3×3 tuple S."""
    return (r[0] * (S[0] * q[0] + S[1] * q[1] + S[2] * q[2]) + r[1] * (S[3] * q[0] + S[4] * q[1] + S[5] * q[2])
            + r[2] * (S[6] * q[0] + S[7] * q[1] + S[8] * q[2]))


@njit(cache=True)
def _basis(degree, x, y, z, out):
    """SH basis at unit (x, y, z) into out[:(degree+1)²] (constants of sh.py)."""
    out[0] = C0
    if degree >= 1:
        out[1], out[2], out[3] = -C1 * y, C1 * z, -C1 * x
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out[4], out[5] = C2[0] * x * y, C2[1] * y * z
        out[6], out[7], out[8] = C2[2] * (2 * zz - xx - yy), C2[3] * x * z, C2[4] * (xx - yy)
    if degree >= 3:
        xx, yy, zz = x * x, y * y, z * z
        out[9] = C3[0] * y * (3 * xx - yy)
        out[10] = C3[1] * x * y * z
        out[11] = C3[2] * y * (4 * zz - xx - yy)
        out[12] = C3[3] * z * (2 * zz - 3 * xx - 3 * yy)
        out[13] = C3[4] * x * (4 * zz - xx - yy)
        out[14] = C3[5] * z * (xx - yy)
        out[15] = C3[6] * x * (xx - 3 * yy)


@njit(cache=True)
def _basis_grad(degree, x, y, z, coef):
    """∇_dir Σ_k coef[k]·basis_k at unit (x, y, z), treating x, y, z as independent."""
    gx = gy = gz = 0.0
    if degree >= 1:
        gx += -C1 * coef[3]
        gy += -C1 * coef[1]
        gz += C1 * coef[2]
    if degree >= 2:
        gx += C2[0] * y * coef[4] + C2[3] * z * coef[7] - 2 * C2[2] * x * coef[6] + 2 * C2[4] * x * coef[8]
        gy += C2[0] * x * coef[4] + C2[1] * z * coef[5] - 2 * C2[2] * y * coef[6] - 2 * C2[4] * y * coef[8]
        gz += C2[1] * y * coef[5] + 4 * C2[2] * z * coef[6] + C2[3] * x * coef[7]
    if degree >= 3:
        xx, yy, zz = x * x, y * y, z * z
        gx += (C3[0] * 6 * x * y * coef[9] + C3[1] * y * z * coef[10] - C3[2] * 2 * x * y * coef[11]
               - C3[3] * 6 * x * z * coef[12] + C3[4] * (4 * zz - 3 * xx - yy) * coef[13]
               + C3[5] * 2 * x * z * coef[14] + C3[6] * (3 * xx - 3 * yy) * coef[15])
        gy += (C3[0] * (3 * xx - 3 * yy) * coef[9] + C3[1] * x * z * coef[10]
               + C3[2] * (4 * zz - xx - 3 * yy) * coef[11] - C3[3] * 6 * y * z * coef[12]
               - C3[4] * 2 * x * y * coef[13] - C3[5] * 2 * y * z * coef[14] - C3[6] * 6 * x * y * coef[15])
        gz += (C3[1] * x * y * coef[10] + C3[2] * 8 * y * z * coef[11]
               + C3[3] * (6 * zz - 3 * xx - 3 * yy) * coef[12] + C3[4] * 8 * x * z * coef[13]
               + C3[5] * (xx - yy) * coef[14])
    return gx, gy, gz


@njit(cache=True)
def _clamp_lims(fx, fy, cx, cy, width, height):
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    return ((width - cx) / fx + 0.3 * tan_x, cx / fx + 0.3 * tan_x,
            (height - cy) / fy + 0.3 * tan_y, cy / fy + 0.3 * tan_y)


@njit(cache=True)
def _color(i, means, degree, campos, basis):
    """Basis at the view direction into ``basis``; returns (dir, |mean − campos|)."""
    dx, dy, dz = means[i, 0] - campos[0], means[i, 1] - campos[1], means[i, 2] - campos[2]
    dn = math.sqrt(dx * dx + dy * dy + dz * dz)
    dx, dy, dz = dx / dn, dy / dn, dz / dn
    _basis(degree, dx, dy, dz, basis)
    return dx, dy, dz, dn


@njit(cache=True)
def _covariance(quats, log_scales, i):
    """(Σ as a 3×3 tuple, R_q, q normalised, |q|, s)."""
    w, x, y, z = quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3]
    qn = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / qn, x / qn, y / qn, z / qn
    Rq = _rotmat(w, x, y, z)
    s0, s1, s2 = math.exp(log_scales[i, 0]), math.exp(log_scales[i, 1]), math.exp(log_scales[i, 2])
    M = _scale_cols(Rq, s0, s1, s2)
    return _mm3(M, _tr3(M)), Rq, (w, x, y, z), qn, (s0, s1, s2), M


@njit(parallel=True, cache=True)
def forward(means, quats, log_scales, logits, sh0, shr, degree, R, t, campos, fx, fy, cx, cy, width, height,
            near, far, radius_sigma, out_m2d, out_conic, out_col, out_op, out_dep, out_radii):
    n = means.shape[0]
    lxp, lxn, lyp, lyn = _clamp_lims(fx, fy, cx, cy, width, height)
    Rt = _camera_tuple(R)
    nk = (degree + 1) ** 2
    for blk in prange((n + BLOCK - 1) // BLOCK):
        basis = np.empty(16, np.float64)  # one scratch buffer per block, not per Gaussian
        for i in range(blk * BLOCK, min(n, (blk + 1) * BLOCK)):
            out_op[i] = 1.0 / (1.0 + math.exp(-logits[i]))
            mx, my, mz = means[i, 0], means[i, 1], means[i, 2]
            px = Rt[0] * mx + Rt[1] * my + Rt[2] * mz + t[0]
            py = Rt[3] * mx + Rt[4] * my + Rt[5] * mz + t[1]
            z = Rt[6] * mx + Rt[7] * my + Rt[8] * mz + t[2]
            out_dep[i] = z
            out_radii[i, 0] = out_radii[i, 1] = 0
            if not (z > near and z < far):
                out_m2d[i, 0] = out_m2d[i, 1] = out_conic[i, 0] = out_conic[i, 1] = out_conic[i, 2] = 0.0
                out_col[i, 0] = out_col[i, 1] = out_col[i, 2] = 0.0
                continue
            u = z * min(max(px / z, -lxn), lxp)
            v = z * min(max(py / z, -lyn), lyp)
            u2, v2 = fx * px / z + cx, fy * py / z + cy
            if _surely_outside(i, log_scales, fx, fy, z, u, v, u2, v2, width, height, radius_sigma):
                out_m2d[i, 0], out_m2d[i, 1] = u2, v2
                out_conic[i, 0] = out_conic[i, 1] = out_conic[i, 2] = 0.0
                out_col[i, 0] = out_col[i, 1] = out_col[i, 2] = 0.0
                continue
            _color(i, means, degree, campos, basis)
            for ch in range(3):
                acc = 0.5 + basis[0] * sh0[i, 0, ch]
                for k in range(1, nk):
                    acc += basis[k] * shr[i, k - 1, ch]
                out_col[i, ch] = max(acc, 0.0)
            Sigma = _covariance(quats, log_scales, i)[0]
            T0, T1 = _jw(Rt, fx, fy, z, u, v)
            a = _quad(T0, Sigma, T0) + EPS2D
            b = _quad(T0, Sigma, T1)
            c = _quad(T1, Sigma, T1) + EPS2D
            det = max(a * c - b * b, 1e-10)
            out_conic[i, 0], out_conic[i, 1], out_conic[i, 2] = c / det, -b / det, a / det
            out_m2d[i, 0], out_m2d[i, 1] = u2, v2
            rx, ry = math.ceil(radius_sigma * math.sqrt(a)), math.ceil(radius_sigma * math.sqrt(c))
            if u2 + rx > 0 and u2 - rx < width and v2 + ry > 0 and v2 - ry < height:
                out_radii[i, 0], out_radii[i, 1] = rx, ry


@njit(inline="always")
def _surely_outside(i, log_scales, fx, fy, z, u, v, u2, v2, width, height, radius_sigma):
    """Whether Gaussian i's box (radius_sigma·σ of its 2D covariance) misses the image by a
    bound that needs no covariance: Σ₂ = T Σ Tᵀ + 0.3 I with T = J R (R a rotation), |T row| =
    |J row| and Σ's largest eigenvalue exp(2·max log-scale), so Σ₂'s diagonal is at most
    |J row|²·s²_max + 0.3, here widened by 1e-4 for the float32 rounding of Σ and T (tight for
    isotropic Gaussians); the exact radius is the ceiling of radius_sigma·σ: one pixel more.
    Most of a scene's Gaussians are outside a given photo."""
    s = math.exp(2.0 * max(log_scales[i, 0], log_scales[i, 1], log_scales[i, 2])) * (1.0 + 1e-4)
    jx, jy = fx / z, fy / z
    a_max = (jx * jx + (jx * u / z) ** 2) * s + EPS2D
    c_max = (jy * jy + (jy * v / z) ** 2) * s + EPS2D
    rx, ry = radius_sigma * math.sqrt(a_max) + 1.0, radius_sigma * math.sqrt(c_max) + 1.0
    return not (u2 + rx > 0 and u2 - rx < width and v2 + ry > 0 and v2 - ry < height)


POSE_TERMS = 15  # per block: dL/dR through p and T (9), dL/dp summed (3), dL/dcampos summed (3)


@njit(parallel=True, cache=True)
def backward(means, quats, log_scales, sh0, shr, degree, R, t, campos, fx, fy, cx, cy, width, height,
             col, op, radii, g_m2d, g_conic, g_col, g_op, g_dep,
             gr_means, gr_quats, gr_logs, gr_logits, gr_sh0, gr_shr, gr_pose):
    """Gradients wrt the Gaussian parameters, written into the ``gr_*`` outputs; with
    ``gr_pose`` of shape [blocks, POSE_TERMS] (else [0, POSE_TERMS]) each block's partial
    sums for the camera gradient too (``pose_gradient`` turns them into dL/d cam_from_world)."""
    n = means.shape[0]
    lims = _clamp_lims(fx, fy, cx, cy, width, height)
    Rt = _camera_tuple(R)
    pose = gr_pose.shape[0] > 0
    for blk in prange((n + BLOCK - 1) // BLOCK):
        basis, coef = np.empty(16, np.float64), np.empty(16, np.float64)
        acc = np.zeros(POSE_TERMS, np.float64)
        for i in range(blk * BLOCK, min(n, (blk + 1) * BLOCK)):
            if _no_gradient(i, g_m2d, g_conic, g_col, g_op, g_dep):  # not in the picture: every gradient 0
                _zero_rows(i, gr_means, gr_quats, gr_logs, gr_logits, gr_sh0, gr_shr)
                continue
            _backward_one(i, means, quats, log_scales, sh0, shr, degree, Rt, t, campos, fx, fy, lims, col, op,
                          radii, g_m2d, g_conic, g_col, g_op, g_dep, gr_means, gr_quats, gr_logs,
                          gr_logits, gr_sh0, gr_shr, basis, coef, pose, acc)
        if pose:
            gr_pose[blk, :] = acc


@njit(cache=True)
def _no_gradient(i, g_m2d, g_conic, g_col, g_op, g_dep):
    """Whether every gradient reaching Gaussian i is 0 (most of the Gaussians a photo does not
    show): the backward is linear in them, so all of its gradients, pose terms too, are 0
    (for finite parameters; the full backward would give NaN where its Jacobian is not)."""
    return (g_m2d[i, 0] == 0.0 and g_m2d[i, 1] == 0.0 and g_conic[i, 0] == 0.0 and g_conic[i, 1] == 0.0
            and g_conic[i, 2] == 0.0 and g_col[i, 0] == 0.0 and g_col[i, 1] == 0.0 and g_col[i, 2] == 0.0
            and g_op[i] == 0.0 and g_dep[i] == 0.0)


@njit(cache=True)
def _zero_rows(i, gr_means, gr_quats, gr_logs, gr_logits, gr_sh0, gr_shr):
    """Gaussian i's rows of every parameter gradient set to 0."""
    gr_means[i, :] = 0.0
    gr_quats[i, :] = 0.0
    gr_logs[i, :] = 0.0
    gr_logits[i] = 0.0
    gr_sh0[i, :, :] = 0.0
    gr_shr[i, :, :] = 0.0


@njit(cache=True)
def _backward_one(i, means, quats, log_scales, sh0, shr, degree, Rt, t, campos, fx, fy, lims, col, op,
                  radii, g_m2d, g_conic, g_col, g_op, g_dep, gr_means, gr_quats, gr_logs,
                  gr_logits, gr_sh0, gr_shr, basis, coef, pose, acc):
    gr_logits[i] = g_op[i] * op[i] * (1.0 - op[i])
    gmx, gmy, gmz = _backward_color(i, means, sh0, shr, degree, campos, col, g_col, gr_sh0, gr_shr, basis, coef)
    mx, my, mz = means[i, 0], means[i, 1], means[i, 2]
    p = (Rt[0] * mx + Rt[1] * my + Rt[2] * mz + t[0], Rt[3] * mx + Rt[4] * my + Rt[5] * mz + t[1],
         Rt[6] * mx + Rt[7] * my + Rt[8] * mz + t[2])
    gp = (0.0, 0.0, g_dep[i])
    if radii[i, 0] > 0 and radii[i, 1] > 0:
        gp = _backward_projection(i, p, gp, quats, log_scales, Rt, fx, fy, lims, g_m2d, g_conic,
                                  gr_quats, gr_logs, pose, acc)
    else:
        gr_quats[i, 0] = gr_quats[i, 1] = gr_quats[i, 2] = gr_quats[i, 3] = 0.0
        gr_logs[i, 0] = gr_logs[i, 1] = gr_logs[i, 2] = 0.0
    if pose:  # p = R μ + t: dL/dR += gp μᵀ; the view direction's dL/dcampos = −dL/dμ (colour part)
        for r in range(3):
            acc[3 * r] += gp[r] * mx
            acc[3 * r + 1] += gp[r] * my
            acc[3 * r + 2] += gp[r] * mz
            acc[9 + r] += gp[r]
        acc[12] -= gmx
        acc[13] -= gmy
        acc[14] -= gmz
    gr_means[i, 0] = gmx + Rt[0] * gp[0] + Rt[3] * gp[1] + Rt[6] * gp[2]
    gr_means[i, 1] = gmy + Rt[1] * gp[0] + Rt[4] * gp[1] + Rt[7] * gp[2]
    gr_means[i, 2] = gmz + Rt[2] * gp[0] + Rt[5] * gp[1] + Rt[8] * gp[2]


@njit(cache=True)
def _backward_color(i, means, sh0, shr, degree, campos, col, g_col, gr_sh0, gr_shr, basis, coef):
    """SH coefficient gradients into gr_sh0[i], gr_shr[i] (every entry written, 0 above the
    active degree); returns the gradient wrt the mean (through the view direction)."""
    dx, dy, dz, dn = _color(i, means, degree, campos, basis)
    coef[:] = 0.0
    nk = (degree + 1) ** 2
    for ch in range(3):
        g = g_col[i, ch] if col[i, ch] > 0.0 else 0.0  # clamped at 0: no gradient
        gr_sh0[i, 0, ch] = basis[0] * g
        coef[0] += sh0[i, 0, ch] * g
        for k in range(1, nk):
            gr_shr[i, k - 1, ch] = basis[k] * g
            coef[k] += shr[i, k - 1, ch] * g
        for k in range(max(nk, 1), shr.shape[1] + 1):
            gr_shr[i, k - 1, ch] = 0.0  # coefficients above the active degree
    if degree == 0:
        return 0.0, 0.0, 0.0
    gx, gy, gz = _basis_grad(degree, dx, dy, dz, coef)
    dot = gx * dx + gy * dy + gz * dz
    return (gx - dot * dx) / dn, (gy - dot * dy) / dn, (gz - dot * dz) / dn


@njit(cache=True)
def _backward_projection(i, p, gp, quats, log_scales, Rt, fx, fy, lims, g_m2d, g_conic, gr_quats, gr_logs,
                         pose, acc):
    """Chain μ₂ and conic gradients to the camera point (returned), quaternion and log-scales
    (and, with ``pose``, to the camera rotation through T = J R, added into ``acc[:9]``)."""
    lxp, lxn, lyp, lyn = lims
    x, y, z = p
    gpx, gpy, gpz = gp
    rx, ry = x / z, y / z
    u = z * min(max(rx, -lxn), lxp)
    v = z * min(max(ry, -lyn), lyp)
    # μ₂ = (fx x/z + cx, fy y/z + cy)
    gpx += fx / z * g_m2d[i, 0]
    gpy += fy / z * g_m2d[i, 1]
    gpz += -(fx * x * g_m2d[i, 0] + fy * y * g_m2d[i, 1]) / (z * z)
    Sigma, Rq, q, qn, s, M = _covariance(quats, log_scales, i)
    T0, T1 = _jw(Rt, fx, fy, z, u, v)
    a = _quad(T0, Sigma, T0) + EPS2D
    b = _quad(T0, Sigma, T1)
    c = _quad(T1, Sigma, T1) + EPS2D
    det = max(a * c - b * b, 1e-10)
    # conic = Σ₂⁻¹ ⇒ dL/dΣ₂ = −Σ₂⁻¹ G Σ₂⁻¹, G the symmetric conic gradient
    i00, i01, i11 = c / det, -b / det, a / det
    G00, G01, G11 = g_conic[i, 0], 0.5 * g_conic[i, 1], g_conic[i, 2]
    A00, A01 = i00 * G00 + i01 * G01, i00 * G01 + i01 * G11  # inv @ G
    A10, A11 = i01 * G00 + i11 * G01, i01 * G01 + i11 * G11
    C00 = -(A00 * i00 + A01 * i01)
    C01 = -(A00 * i01 + A01 * i11)
    C11 = -(A10 * i01 + A11 * i11)
    # Σ₂ = T Σ Tᵀ: dL/dΣ = Tᵀ C T, dL/dT = 2 C T Σ
    gS = (T0[0] * T0[0] * C00 + (T0[0] * T1[0] + T1[0] * T0[0]) * C01 + T1[0] * T1[0] * C11,
          T0[0] * T0[1] * C00 + (T0[0] * T1[1] + T1[0] * T0[1]) * C01 + T1[0] * T1[1] * C11,
          T0[0] * T0[2] * C00 + (T0[0] * T1[2] + T1[0] * T0[2]) * C01 + T1[0] * T1[2] * C11,
          T0[1] * T0[0] * C00 + (T0[1] * T1[0] + T1[1] * T0[0]) * C01 + T1[1] * T1[0] * C11,
          T0[1] * T0[1] * C00 + (T0[1] * T1[1] + T1[1] * T0[1]) * C01 + T1[1] * T1[1] * C11,
          T0[1] * T0[2] * C00 + (T0[1] * T1[2] + T1[1] * T0[2]) * C01 + T1[1] * T1[2] * C11,
          T0[2] * T0[0] * C00 + (T0[2] * T1[0] + T1[2] * T0[0]) * C01 + T1[2] * T1[0] * C11,
          T0[2] * T0[1] * C00 + (T0[2] * T1[1] + T1[2] * T0[1]) * C01 + T1[2] * T1[1] * C11,
          T0[2] * T0[2] * C00 + (T0[2] * T1[2] + T1[2] * T0[2]) * C01 + T1[2] * T1[2] * C11)
    # rows of T Σ
    S0 = (_quad(T0, Sigma, (1.0, 0.0, 0.0)), _quad(T0, Sigma, (0.0, 1.0, 0.0)), _quad(T0, Sigma, (0.0, 0.0, 1.0)))
    S1 = (_quad(T1, Sigma, (1.0, 0.0, 0.0)), _quad(T1, Sigma, (0.0, 1.0, 0.0)), _quad(T1, Sigma, (0.0, 0.0, 1.0)))
    gT0 = (2 * (C00 * S0[0] + C01 * S1[0]), 2 * (C00 * S0[1] + C01 * S1[1]), 2 * (C00 * S0[2] + C01 * S1[2]))
    gT1 = (2 * (C01 * S0[0] + C11 * S1[0]), 2 * (C01 * S0[1] + C11 * S1[1]), 2 * (C01 * S0[2] + C11 * S1[2]))
    # T = J R ⇒ dL/dJ = dL/dT Rᵀ; only J00, J02, J11, J12 are non-zero
    gJ00 = gT0[0] * Rt[0] + gT0[1] * Rt[1] + gT0[2] * Rt[2]
    gJ02 = gT0[0] * Rt[6] + gT0[1] * Rt[7] + gT0[2] * Rt[8]
    gJ11 = gT1[0] * Rt[3] + gT1[1] * Rt[4] + gT1[2] * Rt[5]
    gJ12 = gT1[0] * Rt[6] + gT1[1] * Rt[7] + gT1[2] * Rt[8]
    if pose:  # dL/dR = Jᵀ dL/dT, J = [[fx/z, 0, −fx u/z²], [0, fy/z, −fy v/z²]]
        ja, jb, jc, jd = fx / z, fy / z, -fx * u / (z * z), -fy * v / (z * z)
        for k in range(3):
            acc[k] += ja * gT0[k]
            acc[3 + k] += jb * gT1[k]
            acc[6 + k] += jc * gT0[k] + jd * gT1[k]
    gpz += (-fx * gJ00 + 2 * fx * u / z * gJ02 - fy * gJ11 + 2 * fy * v / z * gJ12) / (z * z)
    g_u, g_v = -fx / (z * z) * gJ02, -fy / (z * z) * gJ12
    if rx < -lxn or rx > lxp:
        gpz += g_u * u / z
    else:
        gpx += g_u
    if ry < -lyn or ry > lyp:
        gpz += g_v * v / z
    else:
        gpy += g_v
    # Σ = M Mᵀ, M = R_q diag(s): dL/dM = 2 gS M
    gM = _mm3(gS, M)
    gM = (2 * gM[0], 2 * gM[1], 2 * gM[2], 2 * gM[3], 2 * gM[4], 2 * gM[5], 2 * gM[6], 2 * gM[7], 2 * gM[8])
    for j in range(3):
        gs = gM[j] * Rq[j] + gM[3 + j] * Rq[3 + j] + gM[6 + j] * Rq[6 + j]
        gr_logs[i, j] = gs * s[j]
    _backward_quat(i, q, qn, _scale_cols(gM, s[0], s[1], s[2]), gr_quats)
    return gpx, gpy, gpz


@njit(cache=True)
def _backward_quat(i, q, qn, g, gr_quats):
    """Gradient of the rotation matrix (3×3 tuple ``g``) of normalised q wrt the raw quaternion."""
    w, x, y, z = q
    gw = 2 * (-z * g[1] + y * g[2] + z * g[3] - x * g[5] - y * g[6] + x * g[7])
    gx = 2 * (y * g[1] + z * g[2] + y * g[3] - 2 * x * g[4] - w * g[5] + z * g[6] + w * g[7] - 2 * x * g[8])
    gy = 2 * (-2 * y * g[0] + x * g[1] + w * g[2] + x * g[3] + z * g[5] - w * g[6] + z * g[7] - 2 * y * g[8])
    gz = 2 * (-2 * z * g[0] - w * g[1] + x * g[2] + w * g[3] - 2 * z * g[4] + y * g[5] + x * g[6] + y * g[7])
    dot = gw * w + gx * x + gy * y + gz * z
    gr_quats[i, 0] = (gw - dot * w) / qn
    gr_quats[i, 1] = (gx - dot * x) / qn
    gr_quats[i, 2] = (gy - dot * y) / qn
    gr_quats[i, 3] = (gz - dot * z) / qn


class Preprocess(torch.autograd.Function):
    """(means, quats, log_scales, logits, sh0, sh_rest) → (means2d, conics, colors, opacities,
    depths), radii. ``sh0 [N, 1, 3]`` is the DC term and ``sh_rest [N, K − 1, 3]`` the others,
    kept apart as the trainer stores them (no concatenation per step). Conics and colours are
    defined (and differentiated) only for Gaussians with radii > 0; ``cam_from_world`` rigid."""

    @staticmethod
    def forward(ctx, means, quats, log_scales, logits, sh0, sh_rest, K, cam_from_world, width, height,
                degree, near, far, radius_sigma):
        arrays = [np.ascontiguousarray(a.detach().numpy()) for a in (means, quats, log_scales, logits, sh0, sh_rest)]
        Kn, V = K.detach().double().numpy(), cam_from_world.detach().double().numpy()  # camera in f64
        R, t = np.ascontiguousarray(V[:3, :3]), np.ascontiguousarray(V[:3, 3])
        campos = -R.T @ t
        n, dt = means.shape[0], arrays[0].dtype
        # every entry is written by the kernel: no fill
        m2d, conic, col = np.empty((n, 2), dt), np.empty((n, 3), dt), np.empty((n, 3), dt)
        op, dep, radii = np.empty(n, dt), np.empty(n, dt), np.empty((n, 2), np.int32)
        cam = (Kn[0, 0], Kn[1, 1], Kn[0, 2], Kn[1, 2], width, height)
        forward(*arrays, degree, R, t, campos, *cam, near, far, radius_sigma, m2d, conic, col, op, dep, radii)
        ctx.state = (arrays, degree, R, t, campos, cam, col, op, radii)
        ctx.pose_dtype = cam_from_world.dtype
        out = [torch.from_numpy(x) for x in (m2d, conic, col, op, dep)]
        radii_t = torch.from_numpy(radii)
        ctx.mark_non_differentiable(radii_t)
        return (*out, radii_t)

    @staticmethod
    def backward(ctx, g_m2d, g_conic, g_col, g_op, g_dep, _g_radii):
        arrays, degree, R, t, campos, cam, col, op, radii = ctx.state
        means, quats, log_scales, logits, sh0, sh_rest = arrays
        grads = [np.empty_like(a) for a in arrays]  # every entry is written by the kernel
        g = [np.ascontiguousarray(x.numpy()) for x in (g_m2d, g_conic, g_col, g_op, g_dep)]
        want_pose = ctx.needs_input_grad[7]
        blocks = (len(means) + BLOCK - 1) // BLOCK if want_pose else 0
        gr_pose = np.zeros((blocks, POSE_TERMS), np.float64)
        backward(means, quats, log_scales, sh0, sh_rest, degree, R, t, campos, *cam, col, op, radii, *g, *grads,
                 gr_pose)
        g_pose = pose_gradient(gr_pose.sum(0), R, t, ctx.pose_dtype) if want_pose else None
        return (*(torch.from_numpy(x) for x in grads), None, g_pose, None, None, None, None, None, None)


def pose_gradient(terms: np.ndarray, R: np.ndarray, t: np.ndarray, dtype) -> torch.Tensor:
    """dL/d cam_from_world ``[4, 4]`` from the summed kernel terms: dL/dR (through p and T),
    dL/dt = Σ dL/dp, and the view direction's dL/dcampos with campos = −Rᵀ t."""
    gR, gt, gc = terms[:9].reshape(3, 3), terms[9:12].copy(), terms[12:15]
    gR = gR - np.outer(t, gc)  # campos_k = −Σ_j R_jk t_j
    gt = gt - R @ gc
    out = np.zeros((4, 4))
    out[:3, :3], out[:3, 3] = gR, gt
    return torch.from_numpy(out).to(dtype)
