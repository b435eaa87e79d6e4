"""The extension loads through Blender's extension system and (un)registers cleanly."""

import subprocess
import sys
from pathlib import Path

import bpy

from tests.addon.conftest import disable, enable

# bpy.__file__ is <version>/scripts/modules/bpy/__init__.py inside the wheel.
PANELS = ("TESSERA_PT_main", "TESSERA_PT_reconstruct", "TESSERA_PT_train", "TESSERA_PT_render_dataset",
          "TESSERA_PT_gaussians")
OPERATORS = ("import_gaussians", "export_gaussians", "train_gaussians", "reconstruct", "render_dataset", "cancel_job",
             "register_gaussians", "merge_gaussians", "apply_gaussians_transform")
BLENDER_EXT = Path(bpy.__file__).parents[2] / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"


def test_register_unregister_twice(extension_repo):
    for _ in range(2):
        mod = enable(extension_repo)
        assert mod.__name__ == extension_repo
        for panel in PANELS:
            assert hasattr(bpy.types, panel)
        for op in OPERATORS:
            assert hasattr(bpy.ops.tessera, op) and getattr(bpy.ops.tessera, op).get_rna_type()
        assert hasattr(bpy.types, "TESSERA_OT_import_gaussians")
        assert bpy.context.scene.tessera_train.steps == 30_000
        prefs = bpy.context.preferences.addons[extension_repo].preferences
        assert prefs.device == "cpu"
        disable(extension_repo)
        for panel in PANELS:
            assert not hasattr(bpy.types, panel)
        assert not any(hasattr(bpy.types.Scene, p) for p in ("tessera_train", "tessera_sfm", "tessera_dataset"))
        assert not hasattr(bpy.types, "TESSERA_OT_import_gaussians")


def test_addon_modules_live_in_the_extension_package(tessera):
    names = [m for m in sys.modules if m.startswith(tessera.__name__ + ".addon")]
    assert names, "the add-on was not imported through the extension package"


def test_manifest_validates_with_blenders_tool(root):
    assert BLENDER_EXT.is_file(), f"bpy wheel lacks {BLENDER_EXT}"
    r = subprocess.run([sys.executable, str(BLENDER_EXT), "validate", str(root)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Success" in r.stdout
