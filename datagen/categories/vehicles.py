"""Vehicles: car, truck, plane, boat, rocket, bicycle."""

from __future__ import annotations

import numpy as np

from ..shapes import Mesh, box, cylinder, lathe, merge, moved, prism, rot_x, rot_y, rot_z, sphere, torus, tube
from . import category


def _wheels(xs, half_width: float, radius: float, width: float, part: int) -> list[Mesh]:
    """Pairs of wheels (axles along y) at each x in ``xs``."""
    out = []
    for x in xs:
        for s in (-1, 1):
            y0 = s * half_width
            out.append(tube((x, y0, radius), (x, y0 + s * width, radius), radius, 20, part))
    return out


@category("car")
def car(rng: np.random.Generator) -> Mesh:
    length, width = rng.uniform(3.6, 4.8), rng.uniform(1.6, 1.9)
    wr, clear = rng.uniform(0.3, 0.38), rng.uniform(0.15, 0.25)
    body_h = rng.uniform(0.5, 0.75)
    body = box((length, width, body_h), (0, 0, clear + body_h / 2), 0)
    cab_l, cab_h = length * rng.uniform(0.45, 0.6), rng.uniform(0.45, 0.6)
    x0, top = -cab_l / 2 + rng.uniform(-0.3, 0.1), clear + body_h
    cabin = prism([[x0, top], [x0 + cab_l, top], [x0 + cab_l * 0.8, top + cab_h],
                   [x0 + cab_l * 0.15, top + cab_h]], width * 0.9, 1)
    lights = [box((0.05, 0.25, 0.12), (length / 2, s * width * 0.35, clear + body_h * 0.7), 3)
              for s in (-1, 1)]
    wheels = _wheels((-length * 0.32, length * 0.32), width / 2 - 0.1, wr, 0.2, 2)
    return merge(body, cabin, *lights, *wheels)


@category("truck")
def truck(rng: np.random.Generator) -> Mesh:
    width, wr = rng.uniform(2.2, 2.5), rng.uniform(0.45, 0.55)
    cab_l, cargo_l = rng.uniform(1.8, 2.4), rng.uniform(4.0, 7.0)
    chassis = box((cab_l + cargo_l, width * 0.8, 0.3), (0, 0, wr + 0.1), 2)
    x_cab = (cab_l + cargo_l) / 2 - cab_l / 2
    cab = box((cab_l, width, 2.0), (x_cab, 0, wr + 1.25), 0)
    screen = box((0.05, width * 0.8, 0.7), (x_cab + cab_l / 2, 0, wr + 1.7), 3)
    cargo_h = rng.uniform(2.2, 3.0)
    x_cargo = x_cab - cab_l / 2 - cargo_l / 2 - 0.1
    cargo = box((cargo_l, width, cargo_h), (x_cargo, 0, wr + 0.3 + cargo_h / 2), 1)
    axles = [x_cab] + list(x_cab - cab_l / 2 - cargo_l * np.array([0.6, 0.85]))
    return merge(chassis, cab, screen, cargo, *_wheels(axles, width / 2 - 0.25, wr, 0.3, 2))


@category("plane")
def plane(rng: np.random.Generator) -> Mesh:
    length, r = rng.uniform(8.0, 14.0), rng.uniform(0.5, 0.9)
    s = np.linspace(0, 1, 20)
    radius = r * np.clip(np.sqrt(np.clip(s / 0.12, 0, 1)) * np.clip((1 - s) / 0.35, 0.15, 1), 0, 1)
    fuselage = moved(lathe(np.stack([radius, s * length], -1), 28, 0, cap_top=True), rot_y(np.pi / 2),
                     (-length / 2, 0, 0))
    span, chord = length * rng.uniform(0.8, 1.1), length * rng.uniform(0.12, 0.18)
    wing_x = length * rng.uniform(-0.1, 0.05)
    wing = box((chord, span, 0.12), (wing_x, 0, -r * rng.uniform(0, 0.5)), 1)
    tail = box((chord * 0.5, span * 0.35, 0.08), (-length * 0.44, 0, r * 0.2), 1)
    fin = prism([[-length * 0.5, 0], [-length * 0.32, 0], [-length * 0.47, r * 2.5]], 0.1, 1)
    engines = [tube((wing_x + chord * 0.4, y, -r * 0.6), (wing_x - chord * 0.3, y, -r * 0.6), r * 0.3, 16, 2)
               for y in (-span * 0.25, span * 0.25)]
    gear = [tube((x, 0, -r * 1.7), (x, 0, -r * 0.6), 0.06, 8, 2) for x in (length * 0.3, wing_x)]
    return merge(fuselage, wing, tail, fin, *engines, *gear)


@category("boat")
def boat(rng: np.random.Generator) -> Mesh:
    length, beam, depth = rng.uniform(4.0, 8.0), rng.uniform(1.5, 2.5), rng.uniform(0.8, 1.3)
    hull_xy = [[-length / 2, -beam / 2], [length * 0.25, -beam / 2], [length / 2, 0],
               [length * 0.25, beam / 2], [-length / 2, beam / 2]]
    hull = moved(prism(hull_xy, depth, 0), rot_x(np.pi / 2), (0, 0, depth / 2))
    stripe = moved(prism(np.array(hull_xy) * 1.01, 0.15, 1), rot_x(np.pi / 2), (0, 0, depth * 0.8))
    cabin = box((length * 0.3, beam * 0.6, 0.8), (-length * 0.1, 0, depth + 0.4), 2)
    parts = [hull, stripe, cabin]
    if rng.random() < 0.6:  # sail boat
        mast_h = length * rng.uniform(0.8, 1.2)
        parts.append(tube((length * 0.1, 0, depth), (length * 0.1, 0, depth + mast_h), 0.06, 10, 3))
        parts.append(prism([[length * 0.08, depth + 1.0], [-length * 0.35, depth + 1.0],
                            [length * 0.08, depth + mast_h * 0.95]], 0.03, 3))
    return merge(*parts)


@category("rocket")
def rocket(rng: np.random.Generator) -> Mesh:
    h, r = rng.uniform(2.0, 5.0), rng.uniform(0.2, 0.4)
    nose = rng.uniform(0.15, 0.3)
    z = np.linspace(0, h, 24)
    s = np.clip((h - z) / (h * nose), 0, 1)
    radius = r * np.sqrt(s * (2 - s))
    radius[0] *= 0.9
    body = lathe(np.concatenate([np.stack([radius, z], -1), [[0, h]]]), 32, 0, cap_bottom=True)
    band = cylinder(r * 1.02, h * 0.08, h * 0.5, 32, 1)
    fin = prism([[r * 0.9, 0], [r * 2.2, -h * 0.05], [r * 0.9, h * 0.3]], 0.04, 2)
    n = int(rng.integers(3, 5))
    fins = [moved(fin, rot_z(2 * np.pi * i / n)) for i in range(n)]
    nozzle = cylinder(r * 0.5, h * 0.08, -h * 0.08, 24, 3, radius_top=r * 0.3)
    return merge(body, band, *fins, nozzle)


@category("bicycle")
def bicycle(rng: np.random.Generator) -> Mesh:
    wr, base = rng.uniform(0.3, 0.36), rng.uniform(0.95, 1.1)
    wheels = [moved(torus(wr, 0.02, 2 * np.pi, 36, 8, 0), t=(x, 0, wr)) for x in (-base / 2, base / 2)]
    hubs = [tube((x, -0.03, wr), (x, 0.03, wr), 0.03, 10, 1) for x in (-base / 2, base / 2)]
    seat_p = np.array([-base * 0.15, 0, wr + 0.55])
    bar_p = np.array([base * 0.35, 0, wr + 0.6])
    crank = np.array([0.0, 0, wr])
    rear, front = np.array([-base / 2, 0, wr]), np.array([base / 2, 0, wr])
    frame = [tube(a, b, 0.018, 8, 1) for a, b in ((rear, crank), (crank, seat_p), (seat_p, bar_p),
                                                  (crank, bar_p), (rear, seat_p), (front, bar_p))]
    seat = box((0.25, 0.12, 0.05), seat_p + (0, 0, 0.07), 2)
    bars = tube(bar_p + (0, -0.25, 0.1), bar_p + (0, 0.25, 0.1), 0.015, 8, 2)
    bell = sphere(0.03, bar_p + (0, 0.15, 0.13), 6, 10, 3)
    return merge(*wheels, *hubs, *frame, seat, bars, bell)
