"""Render Dataset, the operator: one camera per timer event (modal, Esc cancels), ``execute``
blocks (scripts, background mode). What a run does is ``addon/dataset.py``."""

from __future__ import annotations

import bpy

from ...core.errors import TesseraError
from ..dataset import RUNS, DatasetRender, current_run
from .job_operator import close_progress, open_progress, show_progress

TIMER_S = 0.05


class TESSERA_OT_render_dataset(bpy.types.Operator):
    """Render the scene's cameras into a training scene folder: images, depth, transforms.json, COLMAP model"""

    bl_idname = "tessera.render_dataset"
    bl_label = "Render Dataset"

    _timer = None
    _key = None

    @classmethod
    def poll(cls, context):
        return context.scene is not None and current_run(context.scene) is None

    def begin(self, context) -> bool:
        """Check the settings and open the run; False (reported) if it cannot start."""
        from ..training import work_dir

        try:
            run = DatasetRender(context, context.scene.tessera_dataset.request(work_dir(context)))
        except TesseraError as e:
            self.report({"ERROR"}, str(e))
            return False
        self._key = context.scene.as_pointer()
        RUNS[self._key] = run
        return True

    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        if not self.begin(context):
            return {"CANCELLED"}
        self._timer = open_progress(context, self, TIMER_S)
        self._show(context, RUNS[self._key])
        return {"RUNNING_MODAL"}

    def execute(self, context):
        if not self.begin(context):
            return {"CANCELLED"}
        while (result := self.advance(context)) is None:
            pass
        return result

    def modal(self, context, event):
        if event.type == "ESC":
            return self.end(context, cancelled=True)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        result = self.advance(context)
        if result is None:
            self._show(context, RUNS[self._key])
            return {"PASS_THROUGH"}
        return result

    def advance(self, context):
        """Render one camera (or finish the run); None while cameras remain, else the result."""
        run = RUNS[self._key]
        try:
            if not run.done:
                run.step()
                return None
            message = run.commit(context)
        except (TesseraError, OSError, RuntimeError) as e:
            return self.end(context, error=str(e))
        except BaseException:  # a bug: still leave nothing behind
            self.end(context)
            raise
        RUNS.pop(self._key, None)
        self._close(context)
        self.report({"INFO"}, message)
        return {"FINISHED"}

    def end(self, context, cancelled: bool = False, error: str = ""):
        """Discard the run; report why."""
        run = RUNS.pop(self._key, None)
        if run is not None:
            run.discard()
        self._close(context)
        if error:
            self.report({"ERROR"}, error)
        elif cancelled:
            self.report({"WARNING"}, "Render Dataset cancelled: nothing was written")
        return {"CANCELLED"}

    def cancel(self, context):  # Blender ends the operator (file load, quit)
        self.end(context)

    def _show(self, context, run: DatasetRender) -> None:
        show_progress(context, run.fraction, f"Tessera: {run.status} (Esc cancels)")

    def _close(self, context) -> None:
        if self._timer is not None:  # the progress bar exists only in modal runs
            self._timer = close_progress(context, self._timer)
