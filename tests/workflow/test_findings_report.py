"""The report's Findings section (gcrflow.report.findings), rendered by `gcrflow report` from a
merged study of run directories (tests/workflow/synthetic.py): it comes first, lists the four
statements of the paper with their verdicts, and says why each one this tiny study cannot
answer is not determined."""

from __future__ import annotations

import re

import xarray as xr

from gcrflow import cli
from gcrflow.report.findings import PAPER


def test_report_findings_section(study_dir, tiny, tmp_path):
    assert cli.main(["-q", "merge", "--set", "study.confining=[100000,200000]", "--set",
                     "seed=11", "--table", str(study_dir / "study.tsv"), "--runs",
                     str(study_dir / "runs"), "--out", str(study_dir / "study.nc")]) == 0
    with xr.open_dataset(study_dir / "study.nc") as ds:
        # the zone measures and bond counts are merged (NaN: the synthetic states are no test)
        for name in ("cbr_zone_strong_fraction", "zone_strong_fraction", "zone_area_fraction",
                     "cbr_zone_broken_bond_fraction", "bonds"):
            assert name in ds, name
    lab = tmp_path / "lab.csv"
    lab.write_text("quantity,value,tolerance,kind,units,material,source\n"
                   "peak_friction_angle,35,5,point,degree,gravel,Test source A\n")
    out = tmp_path / "study.html"
    assert cli.main(["-q", "report", str(study_dir / "study.nc"), "--lab", str(lab),
                     "--out", str(out)]) == 0
    html = out.read_text()
    assert html.index('id="findings"') < html.index('id="runs"')
    section = html[html.index('id="findings"'):html.index('id="runs"')]
    for statement in PAPER.values():  # quoted (HTML-escaped apostrophes aside)
        assert statement.split("(")[0][:60] in section
    # 2 sizes at BS 6 only: no base-disk sweep, one BS ratio, no piston zone in the states
    assert "0 base size(s) among the finished runs with bs_ratio 0" in section
    assert "one BS ratio (6)" in section
    assert "no finished run has a finite cbr_zone_strong_fraction" in section
    verdicts = re.findall(r'<td class="text (?:agree|disagree)?">(agrees|disagrees|not '
                          r'determined):', section)
    assert len(verdicts) == 4 and verdicts.count("not determined") == 3
