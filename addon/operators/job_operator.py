"""The modal-job operator shared by Train Gaussians and Reconstruct.

From the UI (a window): a modal operator on a timer polls the job, shows progress in the
status bar and the window's progress cursor, cancels on Esc. From scripts or background
mode (no window): ``execute`` blocks until the job ends. One job per scene (``poll``).
A subclass names its ``api``: a module with ``start``, ``tick``, ``current_job``, ``cancel``.
"""

from __future__ import annotations

import time

from ...core.errors import TesseraError
from ..jobs import State

TIMER_S = 0.5


def open_progress(context, operator, interval_s: float = TIMER_S):
    """Run ``operator`` modally on a timer of ``interval_s`` with a progress bar; returns the timer."""
    wm = context.window_manager
    timer = wm.event_timer_add(interval_s, window=context.window)
    wm.modal_handler_add(operator)
    wm.progress_begin(0, 100)
    return timer


def show_progress(context, fraction: float, text: str) -> None:
    """Progress bar, status text and a redraw of the sidebar (modal operators)."""
    context.window_manager.progress_update(int(100 * fraction))
    if context.workspace is not None:
        context.workspace.status_text_set(text)
    for area in context.screen.areas if context.screen else ():
        if area.type == "VIEW_3D":
            area.tag_redraw()


def close_progress(context, timer) -> None:
    """Remove the modal ``timer`` (if any), the progress bar and the status text; returns None."""
    wm = context.window_manager
    if timer is not None:
        wm.event_timer_remove(timer)
    wm.progress_end()
    if context.workspace is not None:
        context.workspace.status_text_set(None)


class JobOperator:
    api = None  # the job module (training, reconstruction)

    _timer = None

    @classmethod
    def poll(cls, context):
        return context.scene is not None and cls.api.current_job(context.scene) is None

    def _start(self, context) -> bool:
        try:
            self.api.start(context)
        except TesseraError as e:
            self.report({"ERROR"}, str(e))
            return False
        return True

    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        if not self._start(context):
            return {"CANCELLED"}
        self._timer = open_progress(context, self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        if not self._start(context):
            return {"CANCELLED"}
        while (outcome := self.api.tick(context)).state is State.RUNNING:
            time.sleep(0.1)
        return self._finish(outcome)

    def modal(self, context, event):
        if event.type == "ESC":
            self.api.cancel(context.scene)
        elif event.type != "TIMER":
            return {"PASS_THROUGH"}
        job = self.api.current_job(context.scene)
        outcome = self.api.tick(context)
        if outcome.state is State.RUNNING:
            self._show(context, job.progress.fraction, f"Tessera: {outcome.message} (Esc cancels)")
            return {"RUNNING_MODAL"} if event.type == "ESC" else {"PASS_THROUGH"}
        self._close(context)
        return self._finish(outcome)

    def _show(self, context, fraction: float, text: str) -> None:
        show_progress(context, fraction, text)

    def _close(self, context) -> None:
        self._timer = close_progress(context, self._timer)

    def cancel(self, context):  # Blender ends the operator (file load, quit)
        self.api.cancel(context.scene)
        self._close(context)

    def _finish(self, outcome):
        for line in outcome.warnings:
            self.report({"WARNING"}, line)
        if outcome.state is State.DONE:
            self.report({"INFO"}, outcome.message)
            return {"FINISHED"}
        self.report({"ERROR"} if outcome.state is State.FAILED else {"WARNING"}, outcome.message)
        return {"CANCELLED"}
