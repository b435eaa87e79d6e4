"""Train Gaussians on the scene's folder in a background job, then import the result.

From the UI (a window): a modal operator on a timer polls the job, shows progress in the
status bar and the window's progress cursor, cancels on Esc. From scripts or background
mode (no window): ``execute`` blocks until the job ends. One job per scene (``poll``).
"""

from __future__ import annotations

import time

import bpy

from ...core.errors import TesseraError
from .. import training
from ..jobs import State

TIMER_S = 0.5


class TESSERA_OT_train_gaussians(bpy.types.Operator):
    """Train 3D Gaussians on the scene folder (resumes a checkpoint in the output folder)"""

    bl_idname = "tessera.train_gaussians"
    bl_label = "Train Gaussians"

    _timer = None

    @classmethod
    def poll(cls, context):
        return context.scene is not None and training.current_job(context.scene) is None

    def _start(self, context) -> bool:
        try:
            training.start_training(context)
        except TesseraError as e:
            self.report({"ERROR"}, str(e))
            return False
        return True

    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        if not self._start(context):
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(TIMER_S, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        if not self._start(context):
            return {"CANCELLED"}
        while (outcome := training.tick(context)).state is State.RUNNING:
            time.sleep(0.1)
        return self._finish(outcome)

    def modal(self, context, event):
        if event.type == "ESC":
            training.cancel(context.scene)
        elif event.type != "TIMER":
            return {"PASS_THROUGH"}
        job = training.current_job(context.scene)
        outcome = training.tick(context)
        if outcome.state is State.RUNNING:
            self._show(context, job.progress.fraction, f"Tessera: {outcome.message} (Esc cancels)")
            return {"RUNNING_MODAL"} if event.type == "ESC" else {"PASS_THROUGH"}
        self._close(context)
        return self._finish(outcome)

    def _show(self, context, fraction: float, text: str) -> None:
        context.window_manager.progress_update(int(100 * fraction))
        if context.workspace is not None:
            context.workspace.status_text_set(text)
        for area in context.screen.areas if context.screen else ():
            if area.type == "VIEW_3D":
                area.tag_redraw()

    def _close(self, context) -> None:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def cancel(self, context):  # Blender ends the operator (file load, quit)
        training.cancel(context.scene)
        self._close(context)

    def _finish(self, outcome: training.Outcome):
        if outcome.state is State.DONE:
            self.report({"INFO"}, outcome.message)
            return {"FINISHED"}
        self.report({"ERROR"} if outcome.state is State.FAILED else {"WARNING"}, outcome.message)
        return {"CANCELLED"}
