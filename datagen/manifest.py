"""The manifest of a dataset folder: its config, every item with its seed, split and status, failures.

It is rewritten (atomically) after each finished item, so an interrupted run leaves an
accurate record, and a rerun into the same folder must use the same settings.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from core.errors import TesseraError
from core.io.atomic import atomic_write_text

from .config import ADDED_LATER, RUN_ONLY_FIELDS

MANIFEST = "manifest.json"
VERSION = 1


@dataclass
class Manifest:
    """What a dataset folder holds and how each item fared."""

    path: Path  # the manifest file
    kind: str  # "objects" or "scene"
    config: dict  # the command's config as JSON
    items: dict[str, dict] = field(default_factory=dict)  # name -> record (with "status")

    @classmethod
    def open(cls, out: Path, kind: str, config: dict) -> Manifest:
        """The folder's manifest, created if absent; raises if ``out`` is unusable, differs in
        settings, or is a folder of other files (datagen writes into it: it must be its own)."""
        if out.is_dir() and not (out / MANIFEST).is_file() and any(out.iterdir()):
            raise TesseraError("output folder is not empty and holds no datagen manifest: choose a new or "
                               "empty folder (nothing was changed)", out)
        if out.exists() and not out.is_dir():
            raise TesseraError("the output is a file, not a folder", out)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise TesseraError(f"cannot create the output folder: {e.strerror}", out) from None
        path = out / MANIFEST
        manifest = cls(path, kind, config)
        if path.is_file():
            manifest._load_previous()
        manifest.save()
        return manifest

    def _load_previous(self) -> None:
        try:
            old = json.loads(self.path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise TesseraError(f"cannot read the manifest of a previous run: {e}", self.path) from None
        if old.get("kind") != self.kind:
            raise TesseraError(f"holds a {old.get('kind')!r} dataset, not {self.kind!r}; use another --out",
                               self.path.parent)
        before = {**{k: v for k, v in ADDED_LATER.items() if k in self.config}, **old.get("config", {})}
        changed = sorted(k for k in set(before) | set(self.config)
                         if k not in RUN_ONLY_FIELDS and before.get(k) != self.config.get(k))
        if changed:
            raise TesseraError(f"was made with other settings ({', '.join(changed)}); rerun with the same "
                               "settings to resume, or use another --out", self.path.parent)
        self.items = old.get("items", {})

    def add(self, name: str, **record) -> None:
        """Register a planned item (keeping the status of one already recorded)."""
        self.items[name] = {"status": "pending", **self.items.get(name, {}), **record}

    def record_outcome(self, outcome) -> None:
        """Record a runner ``Outcome`` (name, error, seconds), save, and say so if it failed."""
        import sys

        self.record(outcome.name, outcome.error, outcome.seconds)
        self.save()
        if outcome.error:
            print(f"datagen: failed: {outcome.error}", file=sys.stderr)

    def record(self, name: str, error: str | None, seconds: float | None = None) -> None:
        """The outcome of rendering item ``name``."""
        item = self.items.setdefault(name, {})
        item.pop("error", None)
        item["status"] = "failed" if error else "done"
        if error:
            item["error"] = error
        if seconds is not None:
            item["seconds"] = round(seconds, 2)

    def mark_done(self, name: str) -> None:
        self.items[name]["status"] = "done"
        self.items[name].pop("error", None)

    def done(self) -> list[str]:
        return [n for n, it in self.items.items() if it.get("status") == "done"]

    def failures(self) -> list[dict]:
        return [{"item": n, "error": it["error"]} for n, it in self.items.items()
                if it.get("status") == "failed"]

    def to_json(self) -> dict:
        splits: dict[str, list[str]] = {}
        for name, it in self.items.items():
            if "split" in it:
                splits.setdefault(it["split"], []).append(name)
        return {"kind": self.kind, "version": VERSION, "config": self.config,
                "counts": {s: sum(it.get("status") == s for it in self.items.values())
                           for s in ("done", "failed", "pending")},
                "splits": splits, "failures": self.failures(), "items": self.items}

    def save(self) -> None:
        try:
            atomic_write_text(self.path, json.dumps(self.to_json(), indent=1))
        except OSError as e:
            raise TesseraError(f"cannot write the manifest: {e.strerror}", self.path) from None



def clean_temporaries(folder: Path) -> None:
    """Remove what interrupted runs left in ``folder``: hidden ``.*.tmp`` folders and files.

    One run per dataset folder at a time: a concurrent run's work in progress would go too.
    """
    import shutil

    if not folder.is_dir():
        return
    for p in folder.glob(".*.tmp"):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
