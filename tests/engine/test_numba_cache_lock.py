"""Concurrent processes filling one Numba cache: the lock in gcrflow.engine.source keeps every
specialisation (parallel Snakemake jobs compile different scene variants at the same time)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pytest

TOY = textwrap.dedent(
    """
    from numba import njit

    @njit(cache=True)
    def scaled(x):
        return x * 3
    """
)

# Each worker compiles one specialisation; Numba's index read is slowed so the two
# read-pick-write sequences overlap for sure (the race a real run hits by chance).
WORKER = textwrap.dedent(
    """
    import sys, time
    locked, start, which = sys.argv[1] == "lock", float(sys.argv[2]), int(sys.argv[3])
    from numba.core import caching
    load_index = caching.IndexDataCacheFile._load_index
    def slow_load_index(self):
        began = time.time()
        index = load_index(self)
        time.sleep(0.5)
        with open(f"window{which}", "a") as f:  # when this read-pick-write window was open
            f.write(f"{began} {time.time()}\\n")
        return index
    caching.IndexDataCacheFile._load_index = slow_load_index
    if locked:
        from gcrflow.engine.source import serialise_cache_writes
        serialise_cache_writes()
    import numpy as np
    from toy import scaled
    argument = [np.int64(2), np.ones(3)][which]
    while time.time() < start:
        time.sleep(0.001)
    scaled(argument)
    """
)

CHECK = textwrap.dedent(
    """
    import numpy as np
    from toy import scaled
    assert int(scaled(np.int64(2))) == 6
    assert bool(np.all(scaled(np.ones(3)) == 3.0))
    print(sum(scaled.stats.cache_hits.values()))
    """
)


def _cache_hits_after_concurrent_fill(tmp_path, mode: str) -> int:
    (tmp_path / "toy.py").write_text(TOY)
    (tmp_path / "worker.py").write_text(WORKER)
    (tmp_path / "check.py").write_text(CHECK)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(tmp_path))
    start = time.time() + 4.0  # both interpreters up and numba imported before the start
    workers = [
        subprocess.Popen([sys.executable, "worker.py", mode, str(start), str(which)],
                         cwd=tmp_path, env=env)
        for which in (0, 1)
    ]
    assert [w.wait(timeout=120) for w in workers] == [0, 0]
    check = subprocess.run([sys.executable, "check.py"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stderr
    return int(check.stdout.split()[-1])


def _windows_overlapped(tmp_path) -> bool:
    """Whether the two workers' slowed index reads overlapped in time (a loaded machine can
    start or compile one so late that they do not, and then nothing races)."""
    spans = []
    for which in (0, 1):
        path = tmp_path / f"window{which}"
        if not path.exists():
            return False
        # the last read of each is the one its cache write made (the first, its lookup)
        spans.append(tuple(map(float, path.read_text().split("\n")[-2].split())))
    (a0, a1), (b0, b1) = spans
    return a0 < b1 and b0 < a1


def test_locked_cache_keeps_both_concurrent_specialisations(tmp_path):
    assert _cache_hits_after_concurrent_fill(tmp_path, "lock") == 2


def test_unlocked_numba_cache_loses_an_entry_under_the_same_overlap(tmp_path):
    """The control: without the lock the same overlap drops a specialisation, so the test
    above does test the lock. If this starts passing, Numba has fixed its cache upstream."""
    hits = _cache_hits_after_concurrent_fill(tmp_path, "nolock")
    if hits == 2 and not _windows_overlapped(tmp_path):
        pytest.skip("the two workers' cache writes did not overlap (a loaded machine): no race")
    if hits == 2:
        pytest.fail("unlocked Numba kept both entries: the upstream race may be fixed")
    assert hits == 1


def test_serialise_cache_writes_is_idempotent():
    from numba.core import caching

    from gcrflow.engine.source import serialise_cache_writes

    serialise_cache_writes()
    first = caching.IndexDataCacheFile.save
    serialise_cache_writes()
    assert caching.IndexDataCacheFile.save is first
    assert getattr(first, "_gcrflow_locked", False)


def test_importing_the_engine_starts_the_threading_layer():
    """gcrflow.engine starts Numba's threading layer at import (source.launch_parallel_backend):
    a parallel kernel first run inside a cached non-parallel one would otherwise find it not
    started and crash (docs/engine.md, "Specialisation and the compile cache")."""
    probe = ("import numba.np.ufunc.parallel as p; before = p._is_initialized; "
             "import gcrflow.engine; print(before, p._is_initialized)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, env=dict(os.environ, NUMBA_NUM_THREADS="1"))
    assert out.stdout.split() == ["False", "True"]
