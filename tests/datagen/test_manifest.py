"""datagen writes only into new, empty or its own earlier dataset folders."""

import pytest

from core.errors import TesseraError
from datagen.manifest import Manifest


def test_a_folder_of_other_files_is_refused_and_untouched(tmp_path):
    (tmp_path / "images").mkdir()
    (tmp_path / "images" / "000.png").write_bytes(b"the user's photo")
    with pytest.raises(TesseraError, match="holds no datagen manifest"):
        Manifest.open(tmp_path, "scene", {})
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["000.png", "images"]
    assert (tmp_path / "images" / "000.png").read_bytes() == b"the user's photo"


def test_new_and_own_folders_are_used(tmp_path):
    Manifest.open(tmp_path / "new", "scene", {})
    Manifest.open(tmp_path / "new", "scene", {})  # its own earlier output
    with pytest.raises(TesseraError, match="not a folder"):
        (tmp_path / "file").write_text("x")
        Manifest.open(tmp_path / "file", "scene", {})
