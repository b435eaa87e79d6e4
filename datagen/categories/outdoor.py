"""Outdoor things and figures: tree, house, barrel, tower, mushroom, cactus, snowman, robot,
fence, streetlamp, tent, windmill, lighthouse."""

from __future__ import annotations

import numpy as np

from ..shapes import Mesh, box, cylinder, lathe, merge, moved, prism, rot_x, rot_y, rot_z, sphere, torus, tube
from . import category


@category("tree")
def tree(rng: np.random.Generator) -> Mesh:
    h = rng.uniform(3.0, 8.0)
    trunk_h, trunk_r = h * rng.uniform(0.3, 0.5), h * rng.uniform(0.03, 0.05)
    trunk = cylinder(trunk_r, trunk_h + h * 0.1, 0, 16, 0, radius_top=trunk_r * 0.7)
    if rng.random() < 0.5:  # conifer: stacked cones
        n = int(rng.integers(2, 5))
        crown = [cylinder(h * 0.3 * (1 - 0.18 * i), (h - trunk_h) / n * 1.6,
                          trunk_h + (h - trunk_h) * i / n * 0.9, 20, 1, radius_top=0.0) for i in range(n)]
    else:  # broadleaf: a cluster of blobs
        n = int(rng.integers(3, 7))
        centres = rng.normal(scale=h * 0.12, size=(n, 3)) + [0, 0, trunk_h + (h - trunk_h) * 0.5]
        crown = [sphere(h * rng.uniform(0.15, 0.25), c, 10, 16, 1, squash=rng.uniform(0.7, 1.0))
                 for c in centres]
    return merge(trunk, *crown)


@category("house")
def house(rng: np.random.Generator) -> Mesh:
    w, d, h = rng.uniform(6, 12), rng.uniform(5, 9), rng.uniform(2.8, 3.2) * int(rng.integers(1, 4))
    walls = box((w, d, h), (0, 0, h / 2), 0)
    roof_h = rng.uniform(1.5, 3.5)
    roof = moved(prism([[-w / 2 - 0.3, h], [w / 2 + 0.3, h], [0, h + roof_h]], d + 0.6, 1),
                 rot_z(np.pi / 2) if rng.random() < 0.5 and d > w else None)
    chimney = box((0.6, 0.6, roof_h + 0.5), (w * rng.uniform(-0.3, 0.3), d * 0.2, h + (roof_h + 0.5) / 2), 2)
    door = box((1.0, 0.1, 2.1), (w * rng.uniform(-0.3, 0.3), -d / 2 - 0.05, 1.05), 3)
    windows = []
    floors = round(h / 3.0)
    for f in range(floors):
        for x in np.linspace(-w / 2 + 1.2, w / 2 - 1.2, max(2, int(w / 2.5))):
            windows.append(box((1.0, 0.08, 1.2), (x, -d / 2 - 0.04, 3.0 * f + 1.7), 4))
    return merge(walls, roof, chimney, door, *windows)


@category("barrel")
def barrel(rng: np.random.Generator) -> Mesh:
    h, r = rng.uniform(0.8, 1.0), rng.uniform(0.28, 0.35)
    z = np.linspace(0, h, 16)
    radius = r * (0.85 + 0.15 * np.sin(np.pi * z / h))
    body = lathe(np.concatenate([[[0, 0]], np.stack([radius, z], -1), [[0, h]]]), 40, 0)
    flat = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    hoops = [moved(torus(np.interp(zz, z, radius) + 0.005, 0.012, 2 * np.pi, 40, 6, 1), flat, (0, 0, zz))
             for zz in (h * 0.1, h * 0.35, h * 0.65, h * 0.9)]
    return merge(body, *hoops)


@category("tower")
def tower(rng: np.random.Generator) -> Mesh:
    r, h = rng.uniform(2.0, 4.0), rng.uniform(8.0, 16.0)
    body = cylinder(r, h, 0, 32, 0, radius_top=r * rng.uniform(0.85, 1.0))
    n = int(rng.integers(8, 14))
    merlons = [box((0.6, 0.6, 0.8), (r * 0.95 * np.cos(a), r * 0.95 * np.sin(a), h + 0.4), 1)
               for a in 2 * np.pi * np.arange(n) / n]
    parts = [body, *merlons]
    if rng.random() < 0.6:
        parts.append(cylinder(r * 0.8, r * 1.5, h, 32, 2, radius_top=0.0))
    parts.append(box((1.0, 0.2, 2.0), (r, 0, 1.0), 3))
    return merge(*parts)


@category("mushroom")
def mushroom(rng: np.random.Generator) -> Mesh:
    h, r = rng.uniform(0.05, 0.2), rng.uniform(0.04, 0.15)
    stem = cylinder(r * rng.uniform(0.2, 0.35), h, 0, 20, 0, radius_top=r * 0.2)
    phi = np.linspace(0, np.pi / 2, 10)
    dome = np.stack([r * np.cos(phi), h + r * 0.7 * np.sin(phi)], -1)
    cap_profile = np.concatenate([[[r * 0.2, h * 0.9]], dome])
    cap = lathe(cap_profile, 36, 1)
    spots = [sphere(r * 0.08, (r * 0.8 * np.cos(a) * np.cos(e), r * 0.8 * np.sin(a) * np.cos(e),
                               h + r * 0.6 * np.sin(e)), 6, 8, 2)
             for a, e in zip(rng.uniform(0, 2 * np.pi, 8), rng.uniform(0.2, 1.2, 8))]
    return merge(stem, cap, *spots)


@category("cactus")
def cactus(rng: np.random.Generator) -> Mesh:
    h, r = rng.uniform(0.8, 2.5), rng.uniform(0.1, 0.25)
    trunk = merge(cylinder(r, h, 0, 16, 0), sphere(r, (0, 0, h), 8, 16, 0))
    arms = []
    for _ in range(int(rng.integers(1, 4))):
        a, z = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 0.7) * h
        out = np.array([np.cos(a), np.sin(a), 0.0]) * r * 2.5
        up = rng.uniform(0.2, 0.4) * h
        arms += [tube((0, 0, z), out + (0, 0, z), r * 0.6, 12, 0),
                 tube(out + (0, 0, z), out + (0, 0, z + up), r * 0.6, 12, 0),
                 sphere(r * 0.6, out + (0, 0, z + up), 6, 12, 0)]
    pot = cylinder(r * 1.6, h * 0.2, -h * 0.15, 24, 1, radius_top=r * 1.9)
    return merge(trunk, *arms, pot)


@category("snowman")
def snowman(rng: np.random.Generator) -> Mesh:
    r0 = rng.uniform(0.3, 0.5)
    radii = r0 * np.array([1.0, rng.uniform(0.65, 0.8), rng.uniform(0.45, 0.55)])
    z, balls = 0.0, []
    for r in radii:
        balls.append(sphere(r, (0, 0, z + r * 0.9), 12, 24, 0))
        z += 1.7 * r
    head_z = z - 0.8 * radii[2]
    hat = merge(cylinder(radii[2] * 0.9, 0.03, head_z + radii[2] * 0.8, 24, 1),
                cylinder(radii[2] * 0.6, radii[2] * 0.8, head_z + radii[2] * 0.8, 24, 1))
    nose = moved(cylinder(radii[2] * 0.12, radii[2] * 0.6, 0, 12, 2, radius_top=0.0), rot_x(-np.pi / 2),
                 (0, -radii[2] * 0.9, head_z))
    buttons = [sphere(0.03, (0, -radii[1] * 0.95, 1.8 * radii[0] + radii[1] * f), 6, 8, 1)
               for f in (0.6, 0.9, 1.2)]
    return merge(*balls, hat, nose, *buttons)


@category("robot")
def robot(rng: np.random.Generator) -> Mesh:
    s = rng.uniform(0.4, 1.5)
    leg_h, torso_h = s * rng.uniform(0.35, 0.5), s * rng.uniform(0.4, 0.6)
    tw = s * rng.uniform(0.3, 0.5)
    legs = [box((tw * 0.3, tw * 0.35, leg_h), (x, 0, leg_h / 2), 1) for x in (-tw * 0.25, tw * 0.25)]
    torso = box((tw, tw * 0.6, torso_h), (0, 0, leg_h + torso_h / 2), 0)
    head = box((tw * 0.6, tw * 0.5, tw * 0.5), (0, 0, leg_h + torso_h + tw * 0.3), 0)
    top = leg_h + torso_h
    eyes = [sphere(tw * 0.06, (x, -tw * 0.25, top + tw * 0.35), 6, 10, 2) for x in (-0.12 * tw, 0.12 * tw)]
    arms = [tube((x, 0, leg_h + torso_h * 0.9), (x * 1.3, -tw * 0.3, leg_h + torso_h * 0.2), tw * 0.08, 10, 1)
            for x in (-tw * 0.6, tw * 0.6)]
    antenna = tube((0, 0, leg_h + torso_h + tw * 0.55), (0, 0, leg_h + torso_h + tw * 0.9), tw * 0.02, 6, 1)
    tip = sphere(tw * 0.05, (0, 0, top + tw * 0.9), 6, 8, 2)
    return merge(*legs, torso, head, *eyes, *arms, antenna, tip)


@category("fence")
def fence(rng: np.random.Generator) -> Mesh:
    n, gap, h = int(rng.integers(4, 9)), rng.uniform(0.15, 0.3), rng.uniform(0.8, 1.5)
    posts = [box((0.08, 0.08, h), (i * gap, 0, h / 2), 0) for i in range(n)]
    posts += [prism([[x - 0.04, h], [x + 0.04, h], [x, h + 0.08]], 0.08, 0) for x in gap * np.arange(n)]
    length = (n - 1) * gap
    rails = [box((length + 0.2, 0.04, 0.08), (length / 2, 0.06, z), 1) for z in (h * 0.25, h * 0.75)]
    return merge(*posts, *rails)


@category("streetlamp")
def streetlamp(rng: np.random.Generator) -> Mesh:
    h = rng.uniform(3.5, 6.0)
    base = cylinder(0.2, 0.4, 0, 16, 0, radius_top=0.12)
    pole = cylinder(0.08, h, 0, 16, 0, radius_top=0.05)
    reach = rng.uniform(0.5, 1.5)
    arm = tube((0, 0, h * 0.97), (reach, 0, h), 0.04, 8, 0)
    head = box((0.5, 0.25, 0.12), (reach, 0, h - 0.05), 1)
    glass = box((0.4, 0.2, 0.03), (reach, 0, h - 0.12), 2)
    return merge(base, pole, arm, head, glass)


@category("tent")
def tent(rng: np.random.Generator) -> Mesh:
    w, length, h = rng.uniform(1.5, 3.0), rng.uniform(2.0, 3.5), rng.uniform(1.0, 2.0)
    body = prism([[-w / 2, 0], [w / 2, 0], [0, h]], length, 0)
    flap = prism([[-w * 0.2, 0], [w * 0.2, 0], [0, h * 0.55]], 0.02, 1)
    flap = moved(flap, t=(0, -length / 2 - 0.01, 0))
    pegs = [tube((x, y, 0), (x * 1.4, y * 1.1, 0.05), 0.015, 6, 2) for x in (-w / 2, w / 2) for y in
            (-length / 2, length / 2)]
    ropes = [tube((0, y, h), (0, y * 1.3, 0), 0.01, 6, 2) for y in (-length / 2, length / 2)]
    return merge(body, flap, *pegs, *ropes)


@category("windmill")
def windmill(rng: np.random.Generator) -> Mesh:
    h, r = rng.uniform(6.0, 12.0), rng.uniform(1.5, 3.0)
    body = cylinder(r, h, 0, 24, 0, radius_top=r * 0.6)
    cap = sphere(r * 0.7, (0, 0, h), 8, 24, 1, squash=0.8)
    hub_y = -r * 0.9
    hub = tube((0, hub_y + 0.3, h), (0, hub_y - 0.4, h), 0.3, 12, 2)
    blade_l = h * rng.uniform(0.4, 0.55)
    a0 = rng.uniform(0, np.pi / 2)
    blade = box((0.12, 0.05, blade_l), (0, 0, blade_l / 2 + 0.3), 2)
    blades = [moved(blade, rot_y(a0 + k * np.pi / 2), (0, hub_y - 0.3, h)) for k in range(4)]
    sails = [moved(box((blade_l * 0.25, 0.03, blade_l * 0.8), (blade_l * 0.13, 0, blade_l * 0.55), 3),
                   rot_y(a0 + k * np.pi / 2), (0, hub_y - 0.35, h)) for k in range(4)]
    door = box((0.9, 0.1, 1.8), (0, -r + 0.05, 0.9), 2)
    return merge(body, cap, hub, *blades, *sails, door)


@category("lighthouse")
def lighthouse(rng: np.random.Generator) -> Mesh:
    h, r = rng.uniform(10.0, 20.0), rng.uniform(1.5, 3.0)
    n = int(rng.integers(3, 6))
    radius = r * (1 - 0.4 * np.arange(n + 1) / n)
    bands = [cylinder(radius[i], h / n, h * i / n, 32, i % 2, radius_top=radius[i + 1]) for i in range(n)]
    top_r = r * 0.6
    gallery = cylinder(top_r * 1.3, 0.2, h, 32, 2)
    lantern = cylinder(top_r * 0.8, 1.5, h + 0.2, 16, 3)
    roof = cylinder(top_r * 1.0, 1.0, h + 1.7, 16, 2, radius_top=0.0)
    flat = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # the torus's xz-plane to the xy-plane
    rail = moved(torus(top_r * 1.25, 0.04, 2 * np.pi, 32, 6, 2), flat, (0, 0, h + 0.9))
    return merge(*bands, gallery, lantern, roof, rail)
