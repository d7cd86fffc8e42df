"""The engine's source hash, and a Numba cache directory keyed by it.

Numba's ``cache=True`` invalidates a function's cache only when the function's own file
changes, not when a function it calls (in another file) does; a stale cache would then run
old physics. Keying the cache directory by the hash of every engine source file makes any
edit start a fresh cache. Numba writes each cache file atomically (a temporary file, then a
rename), but its index is read, extended and rewritten per function: processes compiling
different specialisations of one function at the same moment have been seen to leave a cache
that crashes the next process (a segfault in the first compiled call). Until compilation is
serialised, clear ``~/.cache/gcrflow/numba`` (or give each job its own ``GCRFLOW_CACHE_DIR``)
if that happens.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

ENGINE_DIR = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=8)
def source_hash(root: str | None = None) -> str:
    """``sha256:<hex>`` over the ``*.py`` files under ``root`` (default: the engine), in
    sorted order of their relative paths, each contributing its path and its bytes."""
    base = Path(root) if root is not None else ENGINE_DIR
    files = sorted(
        (p for p in base.rglob("*.py") if "__pycache__" not in p.parts and p.is_file()),
        key=lambda p: p.relative_to(base).as_posix(),
    )
    h = hashlib.sha256()
    for p in files:
        rel = p.relative_to(base).as_posix().encode()
        data = p.read_bytes()
        h.update(len(rel).to_bytes(8, "little") + rel)
        h.update(len(data).to_bytes(8, "little") + data)
    return "sha256:" + h.hexdigest()


def cache_directory() -> Path:
    """``$GCRFLOW_CACHE_DIR`` (default ``$XDG_CACHE_HOME/gcrflow``, else ``~/.cache/gcrflow``)
    ``/numba/<first 16 hex digits of the engine hash>``."""
    base = os.environ.get("GCRFLOW_CACHE_DIR")
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache")
        base = os.path.join(xdg, "gcrflow")
    return Path(base) / "numba" / source_hash().split(":")[1][:16]


def configure_numba_cache() -> None:
    """Point Numba's cache at :func:`cache_directory`, unless ``NUMBA_CACHE_DIR`` is set.

    Must run before the engine's kernels are decorated (``gcrflow.engine`` does it first).
    """
    import numba

    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    directory = cache_directory()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # unwritable home: Numba falls back to __pycache__ beside the sources
    numba.config.CACHE_DIR = str(directory)
