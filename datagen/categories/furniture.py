"""Furniture: chair, table, stool, bench, sofa, bed, shelf, cabinet, desk."""

from __future__ import annotations

import numpy as np

from ..shapes import Mesh, box, cylinder, merge, tube
from . import category


def _legs(rng, xs, ys, z_top, radius, part, splay=0.0, round_=None) -> list[Mesh]:
    """Four legs under corners (±xs, ±ys) from z_top to the floor, optionally splayed outwards."""
    round_ = rng.random() < 0.5 if round_ is None else round_
    legs = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            top = np.array([sx * xs, sy * ys, z_top])
            foot = np.array([sx * (xs + splay), sy * (ys + splay), 0.0])
            if round_ or splay:
                legs.append(tube(foot, top, radius, 10, part))
            else:
                legs.append(box((2 * radius, 2 * radius, z_top), (top[0], top[1], z_top / 2), part))
    return legs


@category("chair")
def chair(rng: np.random.Generator) -> Mesh:
    w, d, h = rng.uniform(0.4, 0.55), rng.uniform(0.4, 0.55), rng.uniform(0.42, 0.5)
    t, leg = rng.uniform(0.03, 0.07), rng.uniform(0.015, 0.03)
    back_h = rng.uniform(0.35, 0.6)
    parts = [box((w, d, t), (0, 0, h - t / 2), 0)]
    parts += _legs(rng, w / 2 - leg, d / 2 - leg, h - t, leg, 1, splay=rng.choice([0.0, 0.03]))
    if rng.random() < 0.5:  # solid back
        parts.append(box((w, t, back_h), (0, d / 2 - t / 2, h + back_h / 2), 2))
    else:  # slats between two posts
        n = int(rng.integers(3, 6))
        for x in (-w / 2 + leg, w / 2 - leg):
            parts.append(box((2 * leg, 2 * leg, back_h), (x, d / 2 - leg, h + back_h / 2), 1))
        for i in range(n):
            z = h + back_h * (i + 1) / (n + 1)
            parts.append(box((w - 2 * leg, 0.02, back_h / (2 * n + 2)), (0, d / 2 - leg, z), 2))
    return merge(*parts)


@category("table")
def table(rng: np.random.Generator) -> Mesh:
    h, t = rng.uniform(0.65, 0.8), rng.uniform(0.025, 0.06)
    if rng.random() < 0.5:
        w, d = rng.uniform(0.8, 1.8), rng.uniform(0.6, 1.0)
        top = box((w, d, t), (0, 0, h - t / 2), 0)
        legs = _legs(rng, w / 2 - 0.06, d / 2 - 0.06, h - t, rng.uniform(0.02, 0.04), 1)
        return merge(top, *legs)
    r = rng.uniform(0.35, 0.7)
    top = cylinder(r, t, h - t, 40, 0)
    stem = cylinder(rng.uniform(0.03, 0.07), h - t, 0, 16, 1)
    foot = cylinder(r * rng.uniform(0.4, 0.7), 0.03, 0, 32, 1, radius_top=r * 0.3)
    return merge(top, stem, foot)


@category("stool")
def stool(rng: np.random.Generator) -> Mesh:
    h, r = rng.uniform(0.45, 0.8), rng.uniform(0.15, 0.22)
    seat = cylinder(r, rng.uniform(0.03, 0.06), h - 0.05, 32, 0)
    n = int(rng.integers(3, 5))
    legs = []
    for i in range(n):
        a = 2 * np.pi * i / n
        top = np.array([0.7 * r * np.cos(a), 0.7 * r * np.sin(a), h - 0.05])
        foot = np.array([1.2 * r * np.cos(a), 1.2 * r * np.sin(a), 0.0])
        legs.append(tube(foot, top, 0.018, 10, 1))
    ring = [tube(legs_a, legs_b, 0.01, 8, 1) for legs_a, legs_b in _ring_points(n, r * 0.95, h * 0.35)]
    return merge(seat, *legs, *ring)


def _ring_points(n: int, r: float, z: float):
    pts = [np.array([r * np.cos(2 * np.pi * i / n), r * np.sin(2 * np.pi * i / n), z]) for i in range(n)]
    return [(pts[i], pts[(i + 1) % n]) for i in range(n)]


@category("bench")
def bench(rng: np.random.Generator) -> Mesh:
    w, d, h = rng.uniform(1.2, 2.0), rng.uniform(0.35, 0.5), rng.uniform(0.4, 0.48)
    n = int(rng.integers(3, 6))
    slats = [box((w, d / n * 0.8, 0.03), (0, -d / 2 + d * (i + 0.5) / n, h), 0) for i in range(n)]
    legs = [box((0.06, d, h), (x, 0, h / 2), 1) for x in (-w / 2 + 0.1, w / 2 - 0.1)]
    parts = slats + legs
    if rng.random() < 0.6:  # backrest
        parts += [box((w, 0.03, 0.08), (0, d / 2, h + 0.15 + 0.12 * i), 0) for i in range(3)]
        parts += [box((0.05, 0.04, 0.45), (x, d / 2 + 0.02, h + 0.2), 1) for x in (-w / 2 + 0.1, w / 2 - 0.1)]
    return merge(*parts)


@category("sofa")
def sofa(rng: np.random.Generator) -> Mesh:
    w, d = rng.uniform(1.4, 2.4), rng.uniform(0.8, 1.0)
    seat_h, arm = rng.uniform(0.38, 0.46), rng.uniform(0.1, 0.22)
    parts = [box((w, d, seat_h - 0.1), (0, 0, (seat_h - 0.1) / 2 + 0.1), 0)]
    arm_h = seat_h + 0.2
    parts += [box((arm, d, arm_h), (s * (w / 2 - arm / 2), 0, arm_h / 2 + 0.1), 0) for s in (-1, 1)]
    parts.append(box((w, 0.2, 0.45), (0, d / 2 - 0.1, seat_h + 0.2), 0))
    n = int(rng.integers(2, 4))
    cw = (w - 2 * arm) / n
    parts += [box((cw * 0.96, d - 0.25, 0.12), (-w / 2 + arm + cw * (i + 0.5), -0.1, seat_h + 0.05), 1)
              for i in range(n)]
    parts += _legs(rng, w / 2 - 0.05, d / 2 - 0.05, 0.1, 0.025, 2)
    return merge(*parts)


@category("bed")
def bed(rng: np.random.Generator) -> Mesh:
    w, length = rng.uniform(0.9, 1.8), rng.uniform(1.9, 2.1)
    frame_h, mat_h = rng.uniform(0.25, 0.4), rng.uniform(0.15, 0.25)
    parts = [box((w, length, frame_h - 0.1), (0, 0, frame_h / 2 + 0.05), 0),
             box((w * 0.97, length * 0.97, mat_h), (0, 0, frame_h + mat_h / 2), 1),
             box((w, 0.06, rng.uniform(0.7, 1.1)), (0, length / 2, 0.45), 0)]
    n = 1 if w < 1.3 else 2
    parts += [box((w / n * 0.8, 0.35, 0.12), (-w / 2 + w / n * (i + 0.5), length / 2 - 0.3,
                                               frame_h + mat_h + 0.06), 2) for i in range(n)]
    parts += _legs(rng, w / 2 - 0.04, length / 2 - 0.04, 0.1, 0.03, 0, round_=False)
    return merge(*parts)


@category("shelf")
def shelf(rng: np.random.Generator) -> Mesh:
    w, d, h = rng.uniform(0.6, 1.2), rng.uniform(0.25, 0.4), rng.uniform(1.0, 2.0)
    t, n = 0.02, int(rng.integers(3, 6))
    parts = [box((t, d, h), (s * (w / 2 - t / 2), 0, h / 2), 0) for s in (-1, 1)]
    parts.append(box((w, t, h), (0, d / 2 - t / 2, h / 2), 0))
    for i in range(n + 1):
        z = t / 2 + (h - t) * i / n
        parts.append(box((w, d, t), (0, 0, z), 0))
        if i < n:
            parts += _books(rng, w - 2 * t, d * 0.9, z + t / 2, (h - t) / n - t)
    return merge(*parts)


def _books(rng, width, depth, z, gap) -> list[Mesh]:
    books, x = [], -width / 2
    while True:
        bw = rng.uniform(0.02, 0.06)
        if x + bw > width / 2 or rng.random() < 0.05:
            return books
        bh = gap * rng.uniform(0.55, 0.9)
        books.append(box((bw * 0.95, depth * rng.uniform(0.7, 1.0), bh), (x + bw / 2, 0, z + bh / 2),
                         1 + int(rng.integers(2))))
        x += bw


@category("cabinet")
def cabinet(rng: np.random.Generator) -> Mesh:
    w, d, h = rng.uniform(0.5, 1.2), rng.uniform(0.35, 0.6), rng.uniform(0.6, 1.4)
    parts = [box((w, d, h - 0.08), (0, 0, h / 2 + 0.04), 0)]
    doors = int(rng.integers(1, 3))
    rows = int(rng.integers(1, 4))
    for i in range(doors):
        for j in range(rows):
            x = -w / 2 + w * (i + 0.5) / doors
            z = 0.08 + (h - 0.08) * (j + 0.5) / rows
            parts.append(box((w / doors * 0.92, 0.02, (h - 0.08) / rows * 0.92), (x, -d / 2 - 0.01, z), 1))
            parts.append(box((0.08, 0.03, 0.02), (x, -d / 2 - 0.035, z + (h - 0.08) / rows * 0.3), 2))
    parts += _legs(rng, w / 2 - 0.03, d / 2 - 0.03, 0.08, 0.02, 2)
    return merge(*parts)


@category("desk")
def desk(rng: np.random.Generator) -> Mesh:
    w, d, h = rng.uniform(1.0, 1.6), rng.uniform(0.55, 0.8), rng.uniform(0.7, 0.78)
    parts = [box((w, d, 0.03), (0, 0, h - 0.015), 0)]
    dw = rng.uniform(0.35, 0.45)
    side = rng.choice([-1, 1])
    parts.append(box((dw, d * 0.95, h - 0.03), (side * (w / 2 - dw / 2), 0, (h - 0.03) / 2), 1))
    n = int(rng.integers(2, 5))
    for i in range(n):
        z = (h - 0.03) * (i + 0.5) / n
        front = (h - 0.03) / n * 0.85
        parts.append(box((dw * 0.9, 0.015, front), (side * (w / 2 - dw / 2), -d * 0.48, z), 2))
    x = -side * (w / 2 - 0.03)
    parts += [box((0.04, 0.04, h - 0.03), (x, s * (d / 2 - 0.04), (h - 0.03) / 2), 1) for s in (-1, 1)]
    return merge(*parts)
