"""Load the checkout as Blender loads an extension: a user repository holding ``tessera``."""

from __future__ import annotations

import os
import tempfile

import pytest

bpy = pytest.importorskip("bpy")

REPO = "tessera_test"
MODULE = f"bl_ext.{REPO}.tessera"


def _raise(exc):
    raise exc


@pytest.fixture(scope="session")
def extension_repo(root):
    """A user extension repository whose ``tessera`` entry is this checkout."""
    d = tempfile.mkdtemp(prefix="tessera-ext-")
    os.symlink(root, os.path.join(d, "tessera"))
    repos = bpy.context.preferences.extensions.repos
    repos.new(name=REPO, module=REPO, custom_directory=d, source="USER")
    yield MODULE
    # other tests may have reset the preferences (factory settings) meanwhile
    for repo in list(repos):
        if repo.module == REPO:
            repos.remove(repo)


@pytest.fixture(scope="session")
def root():
    from tests.conftest import ROOT

    return ROOT


def enable(module: str):
    import addon_utils

    mod = addon_utils.enable(module, default_set=True, handle_error=_raise)
    assert mod is not None, f"{module} did not load"
    return mod


def disable(module: str):
    import addon_utils

    addon_utils.disable(module, default_set=True, handle_error=_raise)


@pytest.fixture
def tessera(extension_repo):
    """The enabled extension's module; disabled again afterwards."""
    mod = enable(extension_repo)
    yield mod
    disable(extension_repo)
