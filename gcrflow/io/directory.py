"""Atomic replacement of a whole output directory (the report's figures, the RO-Crate): the
directory twin of :func:`gcrflow.io.atomic.atomic_path`; and the scratch directory of the
LAMMPS runs and the benchmark (:func:`work_dir`)."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from gcrflow.io.atomic import _fsync_dir

__all__ = ["atomic_dir", "work_dir"]


def work_dir(workdir: str | os.PathLike | None,
             prefix: str) -> tuple[Path, tempfile.TemporaryDirectory | None]:
    """A directory for scratch files: ``workdir`` (created with its parents if missing, and
    kept), or for None a new temporary directory named ``prefix...``. Returns the path and the
    :class:`tempfile.TemporaryDirectory` the caller cleans up (None for a given ``workdir``)."""
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix=prefix)
        return Path(tmp.name), tmp
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    return work, None


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary directory beside ``path``; on a clean exit it replaces the directory
    ``path`` whole (the old one is renamed aside, then removed). On any exception the
    temporary directory is removed and ``path`` is left as it was."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise FileNotFoundError(f"{path}: directory {str(parent)!r} does not exist")
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it 0700
        old = None
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=parent))
            os.replace(path, old / path.name)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    _fsync_dir(parent)
