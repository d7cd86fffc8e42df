"""A killed study restarted with the README command finishes (issue 10): the workflow profile
(profiles/default) makes Snakemake redo incomplete outputs and ignore the stale lock of a
SIGKILLed run, without redoing completed jobs.

Checked on a two-job stand-in workflow that uses the project's profile, so the test is about the
restart mechanics, not the cost of the real stages.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

SNAKEFILE = """
rule all:
    input: "done_fast.txt", "done_slow.txt"

rule fast:
    output: "done_fast.txt"
    shell: "date +%s%N > {output}"

rule slow:
    input: "done_fast.txt"
    output: "done_slow.txt"
    shell: "echo partial > {output}; sleep 5; echo complete > {output}"
"""


def _snakemake(cwd: Path, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "snakemake", "--cores", "1"], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, **kwargs)


@pytest.mark.skipif(shutil.which("sleep") is None, reason="needs sleep")
def test_killed_study_restarts_with_the_readme_command(tmp_path):
    shutil.copytree(ROOT / "profiles" / "default", tmp_path / "profiles" / "default")
    (tmp_path / "Snakefile").write_text(SNAKEFILE)
    first = _snakemake(tmp_path)
    slow = tmp_path / "done_slow.txt"
    deadline = time.monotonic() + 120
    while not slow.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert slow.exists(), first.communicate()[0]
    os.killpg(first.pid, signal.SIGKILL)  # snakemake and its job, mid-way: a stale lock stays
    first.wait()
    fast_stamp = (tmp_path / "done_fast.txt").read_text()
    assert slow.read_text().strip() == "partial"  # killed mid-job: an incomplete output
    # without the profile Snakemake refuses to go on (incomplete output, or a stale lock)
    bare = subprocess.run([sys.executable, "-m", "snakemake", "--cores", "1",
                           "--workflow-profile", "none", "-n"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert bare.returncode != 0 and "ncomplete" in bare.stdout + bare.stderr

    again = _snakemake(tmp_path)
    out, _ = again.communicate(timeout=180)
    assert again.returncode == 0, out
    assert slow.read_text().strip() == "complete"  # the incomplete output was redone
    assert (tmp_path / "done_fast.txt").read_text() == fast_stamp  # completed job kept
