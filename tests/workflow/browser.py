"""The report in headless Chromium (Debian's ``chromium``): the page renders, every image
loads, no console message; a screenshot is kept (``GCRFLOW_TEST_ARTIFACTS``, default
``results/test-artifacts/``)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: appended to a copy of the page only: the report itself has no script
CHECK = """<script>
window.addEventListener("load", () => {
  const imgs = Array.from(document.images);
  const broken = imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt);
  document.body.setAttribute("data-check", JSON.stringify(
    {images: imgs.length, broken: broken, height: document.body.scrollHeight}));
});
</script>"""


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (.ci/run installs Debian's chromium)")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    return exe


def _run(args: list[str], tmp: Path) -> subprocess.CompletedProcess:
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
             "--disable-dev-shm-usage", f"--user-data-dir={tmp / 'profile'}",
             "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000"]
    return subprocess.run([chromium(), *flags, *args], capture_output=True, text=True,
                          timeout=180, check=False)


def check_report(html: Path, tmp: Path, name: str) -> dict:
    """Load ``html`` in Chromium; returns the page's check (image count, broken images,
    height) and the console lines; keeps ``name.png`` as the screenshot."""
    html, tmp = Path(html).resolve(), Path(tmp).resolve()
    probe = tmp / f"{html.stem}_probe.html"
    probe.write_text(html.read_text().replace("</body>", CHECK + "</body>"))
    proc = _run(["--dump-dom", probe.as_uri()], tmp)
    assert proc.returncode == 0, proc.stderr[-2000:]
    found = re.search(r'data-check="([^"]*)"', proc.stdout)
    assert found, "the page did not finish loading"
    check = json.loads(found.group(1).replace("&quot;", '"'))
    check["console"] = [ln for ln in proc.stderr.splitlines() if "CONSOLE" in ln]
    artifacts = Path(os.environ.get("GCRFLOW_TEST_ARTIFACTS", ROOT / "results" / "test-artifacts"))
    artifacts.mkdir(parents=True, exist_ok=True)
    shot = artifacts / f"{name}.png"
    height = min(max(int(check.get("height", 3000)), 800), 16000)
    proc = _run([f"--screenshot={shot}", f"--window-size=1280,{height}", html.as_uri()], tmp)
    assert proc.returncode == 0 and shot.is_file() and shot.stat().st_size > 10_000, \
        proc.stderr[-2000:]
    check["screenshot"] = shot
    return check
