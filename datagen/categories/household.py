"""Household objects, mostly surfaces of revolution: mug, vase, lamp, bottle, bowl, bucket,
kettle, trophy, candlestick, dumbbell."""

from __future__ import annotations

import numpy as np

from ..shapes import Mesh, box, cylinder, lathe, merge, moved, rot_y, rot_z, sphere, torus, tube
from . import category


def shell(radius, z, thickness: float, segments: int = 40, part: int = 0) -> Mesh:
    """An open-topped vessel: outer wall ``radius(z)`` and an inner wall ``thickness`` inside it.

    ``radius`` and ``z`` are ``[M]`` samples of the outer profile from the bottom (z[0] = 0) up.
    """
    radius, z = np.asarray(radius, dtype=np.float64), np.asarray(z, dtype=np.float64)
    outer = np.stack([radius, z], -1)
    inner = np.stack([np.maximum(radius - thickness, 1e-3), z], -1)[::-1]
    inner = inner[inner[:, 1] >= thickness]
    profile = np.concatenate([[[0.0, 0.0]], outer, inner, [[0.0, thickness]]])
    return lathe(profile, segments, part)


def _handle(span: float, thickness: float, at, part: int) -> Mesh:
    """A half-ring handle of diameter ``span`` sticking out along +x from point ``at``."""
    ring = torus(span / 2, thickness, np.pi, 16, 8, part)
    return moved(ring, rot_y(np.pi / 2), at)


@category("mug")
def mug(rng: np.random.Generator) -> Mesh:
    r, h = rng.uniform(0.035, 0.05), rng.uniform(0.08, 0.12)
    z = np.linspace(0, h, 12)
    radius = r * (1 + rng.uniform(-0.15, 0.15) * z / h)
    body = shell(radius, z, rng.uniform(0.004, 0.007), 40, 0)
    span, thick = h * rng.uniform(0.5, 0.7), rng.uniform(0.005, 0.009)
    handle = _handle(span, thick, (radius.mean() * 0.97, 0, h / 2), 1)
    return merge(body, handle)


@category("vase")
def vase(rng: np.random.Generator) -> Mesh:
    h, r = rng.uniform(0.2, 0.5), rng.uniform(0.05, 0.12)
    z = np.linspace(0, h, 24)
    s = z / h
    radius = r * (0.6 + 0.5 * np.sin(np.pi * s * rng.uniform(0.8, 1.6) + rng.uniform(0, 1)) ** 2
                  + rng.uniform(0, 0.25) * np.sin(2 * np.pi * s * rng.uniform(1, 3)))
    radius = np.maximum(radius, 0.25 * r)
    return merge(shell(radius, z, 0.005, 48, 0), cylinder(radius[0] * 1.05, 0.01, 0, 48, 1))


@category("lamp")
def lamp(rng: np.random.Generator) -> Mesh:
    h = rng.uniform(0.35, 0.7)
    base = cylinder(rng.uniform(0.07, 0.12), 0.025, 0, 32, 0, radius_top=0.06)
    stem = tube((0, 0, 0.02), (0, 0, h), rng.uniform(0.008, 0.015), 12, 1)
    rb, rt, sh = rng.uniform(0.12, 0.2), rng.uniform(0.06, 0.12), rng.uniform(0.15, 0.25)
    z0 = h - sh * 0.4
    profile = [[rb, z0], [rt, z0 + sh], [rt - 0.004, z0 + sh], [rb - 0.004, z0], [rb, z0]]
    shade = lathe(profile, 40, 2)
    bulb = sphere(0.03, (0, 0, h), 8, 16, 3)
    return merge(base, stem, shade, bulb)


@category("bottle")
def bottle(rng: np.random.Generator) -> Mesh:
    r, h = rng.uniform(0.03, 0.05), rng.uniform(0.2, 0.32)
    shoulder, neck = h * rng.uniform(0.55, 0.7), r * rng.uniform(0.3, 0.45)
    z = np.concatenate([np.linspace(0, shoulder, 8), np.linspace(shoulder, h * 0.85, 8)[1:], [h]])
    t = np.clip((z - shoulder) / (h * 0.85 - shoulder), 0, 1)
    radius = r + (neck - r) * (3 * t**2 - 2 * t**3)
    profile = np.concatenate([[[0, 0]], np.stack([radius, z], -1), [[0, h]]])
    body = lathe(profile, 36, 0)
    label = cylinder(r * 1.01, shoulder * 0.5, shoulder * 0.25, 36, 1)
    cap = cylinder(neck * 1.15, h * 0.06, h, 24, 2)
    return merge(body, label, cap)


@category("bowl")
def bowl(rng: np.random.Generator) -> Mesh:
    r, h = rng.uniform(0.07, 0.15), rng.uniform(0.04, 0.09)
    z = np.linspace(0, h, 14)
    radius = r * (0.45 + 0.55 * np.sqrt(z / h)) ** rng.uniform(0.8, 1.5)
    return merge(shell(radius, z, 0.005, 48, 0), cylinder(radius[0] * 0.9, 0.008, 0, 32, 1))


@category("bucket")
def bucket(rng: np.random.Generator) -> Mesh:
    r, h = rng.uniform(0.1, 0.16), rng.uniform(0.2, 0.3)
    z = np.linspace(0, h, 10)
    radius = r * (0.8 + 0.2 * z / h)
    body = shell(radius, z, 0.006, 40, 0)
    rims = [moved(torus(radius[-1], 0.006, 2 * np.pi, 40, 6, 1), _flat(), (0, 0, zz))
            for zz in (h, h * 0.35)]
    handle = moved(torus(r, 0.004, np.pi, 20, 6, 2), rot_z(rng.uniform(0, np.pi)), (0, 0, h))
    return merge(body, *rims, handle)


def _flat() -> np.ndarray:
    """Rotation taking the xz-plane of ``torus`` to the xy-plane."""
    return np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


@category("kettle")
def kettle(rng: np.random.Generator) -> Mesh:
    r = rng.uniform(0.08, 0.12)
    squash = rng.uniform(0.7, 1.0)
    body = moved(sphere(r, (0, 0, 0), 16, 32, 0, squash=squash), t=(0, 0, r * squash * 0.9))
    top = 2 * r * squash * 0.9
    lid = cylinder(r * 0.45, 0.01, top - 0.02, 24, 1)
    knob = sphere(r * 0.12, (0, 0, top + r * 0.05), 8, 16, 1)
    spout = tube((r * 0.7, 0, r * 0.6), (r * 1.5, 0, r * rng.uniform(1.3, 1.7)), r * 0.1, 12, 2)
    handle = moved(_handle(r * 1.1, r * 0.07, (0, 0, 0), 2), rot_z(np.pi), (-r * 0.85, 0, r * squash))
    return merge(body, lid, knob, spout, handle)


@category("trophy")
def trophy(rng: np.random.Generator) -> Mesh:
    bw = rng.uniform(0.08, 0.14)
    base = box((bw, bw, 0.05), (0, 0, 0.025), 0)
    stem_h = rng.uniform(0.05, 0.12)
    z = np.linspace(0, stem_h, 8)
    stem = lathe(np.stack([0.012 + 0.01 * np.sin(np.pi * z / stem_h * 2) ** 2, z + 0.05], -1), 20, 1)
    cup_h, cup_r = rng.uniform(0.08, 0.14), rng.uniform(0.04, 0.07)
    zc = np.linspace(0, cup_h, 12)
    cup = moved(shell(cup_r * np.sqrt(0.05 + zc / cup_h), zc, 0.003, 40, 1), t=(0, 0, 0.05 + stem_h))
    handles = [moved(_handle(cup_h * 0.6, 0.006, (cup_r * 0.9, 0, 0), 1), rot_z(a),
                     (0, 0, 0.05 + stem_h + cup_h * 0.6)) for a in (0, np.pi)]
    return merge(base, stem, cup, *handles)


@category("candlestick")
def candlestick(rng: np.random.Generator) -> Mesh:
    h = rng.uniform(0.15, 0.3)
    z = np.linspace(0, h, 20)
    s = z / h
    radius = 0.012 + 0.05 * np.exp(-s * 12) + 0.01 * np.sin(np.pi * s * rng.integers(2, 5)) ** 2
    stand = lathe(np.concatenate([[[0, 0]], np.stack([radius, z], -1), [[0, h]]]), 32, 0)
    cr = rng.uniform(0.01, 0.02)
    ch = rng.uniform(0.08, 0.18)
    candle = cylinder(cr, ch, h, 20, 1)
    flame = sphere(cr * 0.6, (0, 0, h + ch + cr), 8, 12, 2, squash=2.0)
    return merge(stand, candle, flame)


@category("dumbbell")
def dumbbell(rng: np.random.Generator) -> Mesh:
    length, r = rng.uniform(0.3, 0.45), rng.uniform(0.06, 0.1)
    bar = tube((-length / 2, 0, r), (length / 2, 0, r), 0.015, 12, 0)
    n = int(rng.integers(1, 4))
    plates = []
    for side in (-1, 1):
        for i in range(n):
            x = side * (length / 2 - 0.03 - 0.03 * i)
            rr = r * (1 - 0.15 * i)
            plates.append(tube((x - 0.012, 0, r), (x + 0.012, 0, r), rr, 24, 1 + i % 2))
    return merge(bar, *plates)
