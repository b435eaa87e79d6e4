"""Seeded fuzzing of the readers: truncations and byte flips of valid PLY (binary and
ASCII), .splat and transforms.json files. Each case either reads or raises the reader's own
``TesseraError``; nothing else escapes (no IndexError, struct.error, numpy errors, ...)."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import TesseraError
from core.gaussians import Gaussians
from core.io.ply import read_ply, write_ply
from core.io.splat import read_splat, write_splat
from core.io.transforms import read_transforms
from tests.helpers.splat_scene import make_scene

CASES = 120  # per reader


def mutations(data: bytes, seed: int):
    """``CASES`` corrupted copies: truncations, flipped bytes, runs of random bytes."""
    rng = np.random.default_rng(seed)
    for k in range(CASES):
        b = bytearray(data)
        kind = k % 3
        if kind == 0:
            b = b[: int(rng.integers(0, len(b)))]
        elif kind == 1:
            for i in rng.integers(0, len(b), int(rng.integers(1, 8))):
                b[i] ^= 1 << int(rng.integers(0, 8))
        else:
            i = int(rng.integers(0, len(b)))
            b[i:i + 16] = rng.integers(0, 256, min(16, len(b) - i), dtype=np.uint8).tobytes()
        yield bytes(b)


def run_cases(path, data: bytes, read, seed: int) -> int:
    errors = 0
    for b in mutations(data, seed):
        path.write_bytes(b)
        try:
            read(path)
        except TesseraError:
            errors += 1
    return errors


@pytest.mark.parametrize("ascii", [False, True])
def test_ply_reader(tmp_path, ascii):
    p = tmp_path / "g.ply"
    write_ply(p, Gaussians.random(20, sh_degree=1, seed=0), ascii=ascii)
    assert run_cases(p, p.read_bytes(), read_ply, seed=1) > CASES // 3  # most corruptions are caught


def test_splat_reader(tmp_path):
    p = tmp_path / "g.splat"
    write_splat(p, Gaussians.random(20, seed=0))
    assert run_cases(p, p.read_bytes(), read_splat, seed=2) > 0


def test_transforms_reader(tmp_path):
    root = make_scene(tmp_path / "s", n_views=3, size=8)
    p = root / "transforms.json"
    assert run_cases(p, p.read_bytes(), read_transforms, seed=3) > CASES // 3
