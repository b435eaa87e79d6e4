"""A procedural town: textured ground, a street grid, city blocks of varied buildings, and props.

The town is ``blocks x blocks`` square city blocks separated by streets, centred on the
world origin (x east, y north, z up, metres). Everything is one numpy mesh whose face
slots index ``Town.materials``; the same seed gives the same town in every worker.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .categories import build_object
from .materials import MaterialSpec, Pattern, random_material
from .shapes import Mesh, box, merge, moved, rot_z, surface_samples

BLOCK = 24.0  # side of a city block, metres
ROAD = 8.0  # street width, kerb to kerb
KERB = 0.15  # sidewalk height


@dataclass
class Town:
    mesh: Mesh
    materials: list[MaterialSpec]
    roads: np.ndarray  # [blocks + 1] coordinates of street centre lines (the same along x and y)

    @property
    def half_size(self) -> float:
        """Half the side of the built-up square, metres."""
        return float(self.roads[-1] + ROAD / 2)


class _Slots:
    """Material slots by name, created on first use."""

    def __init__(self, rng: np.random.Generator):
        self.rng, self.names, self.specs = rng, [], []

    def __call__(self, name: str, pattern: Pattern | None = None, hue: float | None = None,
                 size: float = 4.0, colors: np.ndarray | None = None) -> int:
        if name not in self.names:
            spec = random_material(self.rng, size, pattern, hue)
            if colors is not None:
                jitter = self.rng.normal(scale=0.04, size=(4, 3))
                tinted = np.clip(np.asarray(colors) + jitter, 0, 1)
                spec = dataclasses.replace(spec, colors=tinted, metallic=0.0)
            self.names.append(name)
            self.specs.append(spec)
        return self.names.index(name)


def road_lines(blocks: int) -> np.ndarray:
    """Street centre-line coordinates ``[blocks + 1]``."""
    pitch = BLOCK + ROAD
    return (np.arange(blocks + 1) - blocks / 2) * pitch


def build_town(blocks: int, rng: np.random.Generator) -> Town:
    slots = _Slots(rng)
    roads = road_lines(blocks)
    half = roads[-1] + ROAD / 2
    parts = [_ground(half, slots), *_streets(roads, half, slots)]
    for i in range(blocks):
        for j in range(blocks):
            centre = np.array([(roads[i] + roads[i + 1]) / 2, (roads[j] + roads[j + 1]) / 2])
            parts += _block(centre, rng, slots)
    return Town(merge(*parts), slots.specs, roads)


def _ground(half: float, slots: _Slots) -> Mesh:
    grass = slots("grass", Pattern.NOISE, colors=np.array([[0.05, 0.15, 0.02], [0.1, 0.25, 0.05],
                                                           [0.2, 0.3, 0.08], [0.15, 0.12, 0.05]]), size=10.0)
    return box((12 * half, 12 * half, 0.1), (0, 0, -0.05), grass)  # wide enough for oblique views


def _streets(roads: np.ndarray, half: float, slots: _Slots) -> list[Mesh]:
    grey = np.array([[0.05, 0.05, 0.05], [0.1, 0.1, 0.1], [0.07, 0.07, 0.08], [0.2, 0.2, 0.2]])
    asphalt = slots("asphalt", Pattern.NOISE, colors=grey, size=4.0)
    paint = slots("paint", Pattern.NOISE, colors=np.full((4, 3), 0.8))
    out = []
    for r in roads:
        # north-south streets sit 1 cm lower: coplanar overlaps would shadow each other at crossings
        out += [box((2 * half, ROAD, 0.04), (0, r, 0.02), asphalt),
                box((ROAD, 2 * half, 0.03), (r, 0, 0.015), asphalt)]
        for s in np.arange(-half + 2, half - 2, 6.0):  # dashed centre lines
            out += [box((3.0, 0.15, 0.01), (s + 1.5, r, 0.045), paint),
                    box((0.15, 3.0, 0.01), (r, s + 1.5, 0.045), paint)]
    return out


def _block(centre: np.ndarray, rng: np.random.Generator, slots: _Slots) -> list[Mesh]:
    """A sidewalk slab, one to four buildings, and props along its kerb."""
    paving = np.array([[0.18, 0.17, 0.15], [0.25, 0.23, 0.2], [0.14, 0.14, 0.16], [0.3, 0.28, 0.25]])
    pave = slots("pavement", Pattern.BRICK, colors=paving, size=3.0)
    out = [box((BLOCK, BLOCK, KERB), (centre[0], centre[1], KERB / 2), pave)]
    n = int(rng.choice([1, 2, 4]))
    lots = [centre + offset for offset in _lot_offsets(n)]
    lot_size = BLOCK / (1 if n == 1 else 2)
    for lot in lots:
        out.append(_building(lot, lot_size - 2 * rng.uniform(2.0, 3.5), rng, slots))
    out += _props(centre, rng, slots)
    return out


def _lot_offsets(n: int) -> list[np.ndarray]:
    q = BLOCK / 4
    if n == 1:
        return [np.zeros(2)]
    if n == 2:
        return [np.array([-q, 0.0]), np.array([q, 0.0])]
    return [np.array([sx * q, sy * q]) for sx in (-1, 1) for sy in (-1, 1)]


def _building(lot: np.ndarray, size: float, rng: np.random.Generator, slots: _Slots) -> Mesh:
    pattern = (Pattern.BRICK, Pattern.CHECKER, Pattern.NOISE)[rng.integers(3)]
    facade = slots(f"facade{int(rng.integers(5))}", pattern, size=3.0)
    roof = slots(f"roof{int(rng.integers(3))}", Pattern.WAVE, hue=rng.uniform(0.0, 0.1), size=6.0)
    glass = slots("glass", Pattern.CHECKER, colors=np.array([[0.05, 0.08, 0.12], [0.1, 0.15, 0.2],
                                                             [0.02, 0.04, 0.06], [0.2, 0.25, 0.3]]), size=1.0)
    if rng.random() < 0.35:  # a gabled house from the object catalogue
        house = build_object("house", rng)
        lut = np.array([facade, roof, roof, facade, glass])
        house = Mesh(house.vertices, house.faces, lut[house.parts])
        return moved(house, rot_z(rng.integers(4) * np.pi / 2), (lot[0], lot[1], KERB))
    w, d = size * rng.uniform(0.6, 1.0), size * rng.uniform(0.6, 1.0)
    floors = int(rng.integers(2, 9))
    h = 3.2 * floors
    body = box((w, d, h), (lot[0], lot[1], KERB + h / 2), facade)
    top = box((w + 0.4, d + 0.4, 0.5), (lot[0], lot[1], KERB + h + 0.25), roof)
    return merge(body, top, *_windows(lot, w, d, floors, glass))


def _windows(lot: np.ndarray, w: float, d: float, floors: int, glass: int) -> list[Mesh]:
    """Rows of window panes standing 5 cm proud of all four facades."""
    out = []
    for f in range(floors):
        z = KERB + 3.2 * f + 1.8
        for along, across, axis in ((w, d, 0), (d, w, 1)):
            for s in np.linspace(-along / 2 + 1.5, along / 2 - 1.5, max(1, int(along / 3.0))):
                for side in (-1, 1):
                    if axis == 0:
                        out.append(box((1.3, 0.1, 1.5), (lot[0] + s, lot[1] + side * across / 2, z), glass))
                    else:
                        out.append(box((0.1, 1.3, 1.5), (lot[0] + side * across / 2, lot[1] + s, z), glass))
    return out


def _props(centre: np.ndarray, rng: np.random.Generator, slots: _Slots) -> list[Mesh]:
    """Trees, street lamps and benches on the sidewalk edge; cars parked at the kerb."""
    tyre = np.full((4, 3), 0.03)
    lut = {"tree": [slots("bark", Pattern.WAVE, hue=0.07, size=1.0),
                    slots("leaves", Pattern.VORONOI, hue=0.3)],
           "streetlamp": [slots("metal", Pattern.NOISE, hue=0.6)] * 2 + [slots("glass")],
           "bench": [slots("wood", Pattern.WAVE, hue=0.08, size=2.0), slots("metal")],
           "car": [slots(f"paint{int(rng.integers(4))}")] * 2
           + [slots("tyre", Pattern.NOISE, colors=tyre), slots("glass")]}
    out = []
    for _ in range(int(rng.integers(4, 9))):
        kind = str(rng.choice(["tree", "tree", "streetlamp", "bench", "car", "car"]))
        side, t = int(rng.integers(4)), rng.uniform(-0.45, 0.45) * BLOCK
        inset = -1.6 if kind == "car" else 1.0  # cars stand on the street, the rest on the sidewalk
        local = np.array([t, BLOCK / 2 - inset])
        angle = side * np.pi / 2
        pos = rot_z(angle)[:2, :2] @ local + centre
        mesh = build_object(kind, rng)
        slot_of_part = np.asarray(lut[kind])
        mesh = Mesh(mesh.vertices, mesh.faces, slot_of_part[np.minimum(mesh.parts, len(slot_of_part) - 1)])
        heading = angle + (0.0 if kind == "car" else rng.uniform(0, 2 * np.pi))
        z = 0.04 if kind == "car" else KERB
        out.append(moved(mesh, rot_z(heading), (pos[0], pos[1], z)))
    return out



def town_points(town: Town, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` surface samples ``[n, 3]`` of the built-up square (not the far fields), their faces ``[n]``."""
    limit = town.half_size + ROAD
    points, faces = np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    while len(points) < n:
        p, f = surface_samples(town.mesh, 4 * n, rng)
        keep = (np.abs(p[:, :2]) <= limit).all(1)
        points, faces = np.concatenate([points, p[keep]]), np.concatenate([faces, f[keep]])
    return points[:n], faces[:n]
