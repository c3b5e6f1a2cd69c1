"""Run directories that are never clobbered and never mixed.

A run writes into a fresh directory:

- no ``--out``: ``runs/<time>-<scenario>`` (``-2``, ``-3``, ... when taken), created atomically;
- ``--out DIR``: DIR must be absent or an empty directory, unless ``force``: then an existing DIR
  is moved aside (``.DIR.replaced-<pid>`` beside it) and removed only once the new run has
  started (its first tick is in its log); if the new run fails before that, the new directory
  is removed and the old one is put back.

A run that fails before its first tick (its world never advanced) leaves no directory behind
(``RunDir.abandon``).
``check_out`` validates ``--out`` before anything is created.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Optional


class RunDirError(ValueError):
    """``--out`` cannot be used: names the path and why."""


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_out(out: Optional[Path], force: bool, base: Path = Path("runs")) -> None:
    """Raise ``RunDirError`` when ``out`` (None: a new directory under ``base``) cannot take a new
    run; creates nothing."""
    target = Path(out) if out is not None else Path(base)
    label = f"--out {target}" if out is not None else str(target)
    if target.exists() or target.is_symlink():
        if not target.is_dir():
            raise RunDirError(f"{label}: exists and is not a directory")
        busy = out is not None and any(target.iterdir())
        if busy and not force:
            raise RunDirError(f"{label}: exists and is not empty (a run never writes into another run's "
                              "directory; --force replaces it once the new run has started)")
        where = target.parent if busy else target  # force: moved aside and made anew in its parent
    else:
        where = _nearest_existing(target)
        if not where.is_dir():
            raise RunDirError(f"{label}: {where} is not a directory")
    if not os.access(where, os.W_OK | os.X_OK):
        raise RunDirError(f"{label}: cannot write in {where}")


class RunDir:
    """One run's directory (module doc): ``path``, and the old directory it replaces, if any."""

    def __init__(self, path: Path, replaced: Optional[Path] = None):
        self.path = path
        self.replaced = replaced  # the moved-aside old directory (force), until ``started``
        self.committed = False

    @classmethod
    def create(cls, out: Optional[Path], name: str, force: bool = False, base: Path = Path("runs")) -> "RunDir":
        """The fresh directory of a new run; ``RunDirError`` / ``OSError`` when it cannot be made."""
        check_out(out, force, base)
        if out is None:
            try:
                base.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RunDirError(f"{base}: cannot create it: {exc.strerror or exc}") from None
            stamp = time.strftime("%Y%m%d-%H%M%S")
            n = 1
            while True:
                path = base / (f"{stamp}-{name}" if n == 1 else f"{stamp}-{name}-{n}")
                try:
                    path.mkdir()
                    return cls(path)
                except FileExistsError:
                    n += 1
        path = Path(out)
        replaced = None
        if path.exists() and any(path.iterdir()):
            replaced = path.parent / f".{path.name}.replaced-{os.getpid()}"
            if replaced.exists():
                shutil.rmtree(replaced)
            path.rename(replaced)
        try:
            path.mkdir(parents=True, exist_ok=True)
        except BaseException as exc:
            if replaced is not None:
                replaced.rename(path)
            if isinstance(exc, OSError):
                raise RunDirError(f"--out {path}: cannot create it: {exc.strerror or exc}") from None
            raise
        return cls(path, replaced)

    def has_ticks(self) -> bool:
        """The run has started: its world advanced once (the log holds the header, tick 0 and
        a next frame, whole)."""
        import msgpack

        try:
            with open(self.path / "ticks.log", "rb") as f:
                kinds = []
                for _ in range(3):
                    n = int.from_bytes(f.read(4), "little")
                    body = f.read(n)
                    if n == 0 or len(body) != n:
                        return False
                    kinds.append(msgpack.unpackb(body, raw=False, strict_map_key=False).get("k"))
                return kinds == ["header", "tick", "tick"]
        except (OSError, ValueError, AttributeError):
            return False

    def started(self) -> None:
        """The new run is under way: the directory it replaces goes (idempotent)."""
        if self.committed:
            return
        self.committed = True
        if self.replaced is not None:
            shutil.rmtree(self.replaced, ignore_errors=True)
            self.replaced = None

    def abandon(self) -> None:
        """The run failed before its first tick: remove its directory, put back the one it replaced."""
        if self.committed:
            return
        shutil.rmtree(self.path, ignore_errors=True)
        if self.replaced is not None:
            self.replaced.rename(self.path)
            self.replaced = None

    def finish(self) -> bool:
        """At the end of a run, however it ended: keep it if it started (True), else abandon it."""
        if self.committed or self.has_ticks():
            self.started()
            return True
        self.abandon()
        return False
