"""The engine's source hash, a Numba cache directory keyed by it, and a lock that makes the
cache safe to fill from several processes at once.

Numba's ``cache=True`` invalidates a function's cache only when the function's own file
changes, not when a function it calls (in another file) does; a stale cache would then run
old physics. Keying the cache directory by the hash of every engine source file makes any
edit start a fresh cache.

Numba writes each cache file atomically (a temporary file, then a rename), but it adds an
entry by reading the function's index, picking the first free data-file number, rewriting the
index and then the data file. Two processes compiling different specialisations of one
function at the same moment (parallel Snakemake jobs do exactly that) both pick number 1: the
index keeps one signature, the data file the other's machine code, and the next process that
loads it crashes. :func:`serialise_cache_writes` makes that read-pick-write sequence hold an
exclusive ``flock`` on ``<index>.lock``, so concurrent writers queue; readers need no lock,
since every file they read is replaced atomically.
"""

from __future__ import annotations

import contextlib
import fcntl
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


@contextlib.contextmanager
def exclusive_file_lock(path: str):
    """Hold an exclusive ``flock`` on ``path`` (created if missing) for the ``with`` block."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def serialise_cache_writes() -> None:
    """Make Numba's cache-entry save hold a per-function file lock (see the module docstring).

    Idempotent; affects every Numba cache written by this process, which is only safer.
    """
    from numba.core import caching

    cache_file = caching.IndexDataCacheFile
    if getattr(cache_file.save, "_gcrflow_locked", False):
        return
    unlocked_save = cache_file.save

    @functools.wraps(unlocked_save)
    def locked_save(self, key, data):
        with contextlib.ExitStack() as stack:
            try:
                stack.enter_context(exclusive_file_lock(self._index_path + ".lock"))
            except OSError:  # a cache directory we cannot lock in: Numba's own behaviour
                pass
            return unlocked_save(self, key, data)

    locked_save._gcrflow_locked = True
    cache_file.save = locked_save


def launch_parallel_backend() -> None:
    """Start Numba's threading layer now, before any kernel runs.

    A ``parallel=True`` kernel loaded from the cache starts the threading layer itself, but
    one that runs inside a cached kernel that is not parallel (``loop.rebuild`` calling
    ``build_wall_pairs``) does not: Numba keeps that start-up only on the outer function's
    own compilation (numba issue 8578), so a process whose first parallel region runs there
    crashes with a segmentation fault. Found on a CBR run restarted from a sample with a
    warm cache; starting the layer up front is what Numba's own reload hook does.
    """
    try:
        from numba.np.ufunc.parallel import _launch_threads
    except ImportError:  # a Numba without it: its own start-up on first use
        return
    _launch_threads()


def configure_numba_cache() -> None:
    """Point Numba's cache at :func:`cache_directory`, unless ``NUMBA_CACHE_DIR`` is set,
    and serialise cache writes across processes.

    Must run before the engine's kernels are decorated (``gcrflow.engine`` does it first).
    """
    import numba

    serialise_cache_writes()
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    directory = cache_directory()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # unwritable home: Numba falls back to __pycache__ beside the sources
    numba.config.CACHE_DIR = str(directory)
