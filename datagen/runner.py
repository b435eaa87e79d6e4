"""Run render tasks in this process or in spawned worker processes, with a progress bar.

A task is a module-level function and its arguments; it renders one or more items and
returns one ``Outcome`` per item, catching its own failures so that one broken item
never stops the batch. Each worker process imports bpy itself (spawn, never fork: bpy
is not fork-safe). Inside the Blender program (not the bpy module) there is no Python
that can import bpy in a child, so work runs in Blender's own process.
"""

from __future__ import annotations

import multiprocessing
import sys
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

from core.errors import TesseraError


@dataclass
class Outcome:
    """What became of one item."""

    name: str
    error: str | None  # None: finished; else a one-line message naming the item
    seconds: float


@dataclass
class Task:
    """One unit of work for a worker."""

    fn: Callable  # module-level: fn(*args) -> list[Outcome]
    args: tuple
    names: list[str]  # the items it produces
    weight: int  # progress units (views or images) it stands for


def describe(exc: BaseException) -> str:
    """A one-line message for a failure (a user error as is; an OS error with its file)."""
    if isinstance(exc, TesseraError):
        message = str(exc)
    elif isinstance(exc, OSError) and exc.strerror:
        where = f" {exc.filename}" if exc.filename else ""
        message = f"cannot write{where}: {exc.strerror}"
    else:
        message = f"{type(exc).__name__}: {exc}"
    return " ".join(message.split())  # one line (Blender's messages end in newlines)


def guarded(name: str, fn: Callable, *args) -> Outcome:
    """Run ``fn(*args)`` for item ``name``; any exception becomes the outcome's error."""
    start = time.perf_counter()
    try:
        fn(*args)
        error = None
    except Exception as e:  # noqa: BLE001 - one item's failure must not stop the batch
        error = f"{name}: {describe(e)}"
        if not isinstance(e, (TesseraError, OSError)):
            traceback.print_exc(file=sys.stderr)
    return Outcome(name, error, time.perf_counter() - start)


def inside_blender() -> bool:
    """True when running in the Blender program, where child processes cannot import bpy."""
    bpy = sys.modules.get("bpy")
    return bool(bpy is not None and getattr(bpy.app, "binary_path", ""))


def processes(workers: int, tasks: int) -> int:
    """How many render processes ``run`` will use for ``tasks`` tasks (1: this one)."""
    if workers > 1 and inside_blender():
        print("datagen: inside Blender, rendering in this process (use `python -m datagen` "
              "with the bpy module for parallel workers)", file=sys.stderr)
        return 1
    return max(1, min(workers, tasks))


def run(tasks: list[Task], workers: int, on_outcome: Callable[[Outcome], None], unit: str,
        progress: bool = True) -> None:
    """Run ``tasks`` on ``workers`` processes (from ``processes``; 1: here), calling ``on_outcome``
    here for each item."""
    from tqdm import tqdm

    bar = tqdm(total=sum(t.weight for t in tasks), unit=unit, disable=not progress, dynamic_ncols=True)
    try:
        if workers <= 1:
            for task in tasks:
                _report(task, _call(task), on_outcome, bar)
        else:
            _run_pool(tasks, workers, on_outcome, bar)
    finally:
        bar.close()


def _call(task: Task) -> list[Outcome]:
    try:
        return task.fn(*task.args)
    except Exception as e:  # noqa: BLE001 - a task that raised fails its items, not the batch
        return [Outcome(n, f"{n}: {describe(e)}", 0.0) for n in task.names]


def _report(task: Task, outcomes: list[Outcome], on_outcome, bar) -> None:
    for o in outcomes:
        on_outcome(o)
    bar.update(task.weight)


def _run_pool(tasks: list[Task], workers: int, on_outcome, bar) -> None:
    """Keep ``workers`` tasks in flight; a worker that dies fails only its tasks, and a new pool goes on."""
    pending = list(reversed(tasks))
    context = multiprocessing.get_context("spawn")
    while pending:
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker,
                                 initargs=(_bpy_folder(),)) as pool:
            flying = {}
            try:
                while pending or flying:
                    while pending and len(flying) < workers:
                        task = pending.pop()
                        flying[pool.submit(task.fn, *task.args)] = task
                    finished, _ = wait(flying, return_when=FIRST_COMPLETED)
                    for future in finished:
                        outcomes = _result(future, flying[future])
                        _report(flying.pop(future), outcomes, on_outcome, bar)
            except BrokenProcessPool:
                for task in flying.values():
                    msg = "a render worker process died (crash or out of memory) while rendering it"
                    _report(task, [Outcome(n, f"{n}: {msg}", 0.0) for n in task.names], on_outcome, bar)


def _bpy_folder() -> str | None:
    """The bpy module's resource folder (``.../bpy/<version>``), if this process imported bpy."""
    bpy = sys.modules.get("bpy")
    return bpy.utils.resource_path("LOCAL") if bpy is not None else None


def _init_worker(bpy_folder: str | None) -> None:
    """Drop the bpy module's own script folders, inherited from a parent that imported bpy:
    with them first on ``sys.path``, ``import bpy`` would find Blender's inner ``bpy`` package."""
    import os

    if bpy_folder:
        sys.path[:] = [p for p in sys.path if not os.path.abspath(p).startswith(bpy_folder + os.sep)]


def _result(future, task: Task) -> list[Outcome]:
    """The outcomes of a finished future; a task that raised fails all its items (a dead pool re-raises)."""
    try:
        return future.result()
    except BrokenProcessPool:
        raise
    except Exception as e:  # noqa: BLE001
        return [Outcome(n, f"{n}: {describe(e)}", 0.0) for n in task.names]
