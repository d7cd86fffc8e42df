"""The paper's findings (gcrflow.report.findings) on synthetic study datasets whose answers are
known by construction: the stable size of a trend flat below 3 mm, the BS ratio closest to the
lab table, a missing measure reported as not determined with its reason."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from gcrflow.report.findings import (
    AGREES,
    DISAGREES,
    NOT_DETERMINED,
    PAPER,
    bs_finding,
    findings_figures,
    lab_finding,
    size_finding,
    study_findings,
    zone_finding,
)

LAB = """quantity,value,tolerance,kind,units,material,source
cbr,80,,min,percent,crushed rock,rule of thumb
peak_friction_angle,55,6,point,degree,gravel,test source
residual_friction_angle,41.2,2,point,degree,gravel,test source
"""
CONFINING = [1e5, 2e5]


def lab_table(tmp_dir=None) -> pd.DataFrame:
    """The lab table above, read as gcrflow report reads params/lab.csv."""
    import tempfile
    from pathlib import Path

    from gcrflow.report.study import load_lab_table

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "lab.csv"
        path.write_text(LAB)
        return load_lab_table(path)


def study(runs: list[dict]) -> xr.Dataset:
    """A study dataset shaped as gcrflow merge writes it, from one dict per run (keys: the swept
    parameters and per-run values; a scalar is broadcast over the confinements)."""
    n, nc = len(runs), len(CONFINING)

    def col(key, default=np.nan):
        return np.array([r.get(key, default) for r in runs], dtype=float)

    def per_conf(key):
        return np.repeat(col(key)[:, None], nc, axis=1)

    ds = xr.Dataset(coords={
        "run": np.arange(n), "base_diameter": ("run", col("d")), "bs_ratio": ("run", col("bs", 0)),
        "friction": ("run", col("mu", 0.5)),
        "replicate": ("run", np.array([r.get("rep", 0) for r in runs])),
        "confining": ("confining", CONFINING), "biaxial_state": ("biaxial_state", ["peak"]),
        "cbr_state": ("cbr_state", ["2.54mm"])})
    ds["status"] = ("run", np.array([r.get("status", 0) for r in runs], np.int8))
    ds["peak_friction_angle"] = (("run", "confining"), per_conf("phi"))
    ds["residual_friction_angle"] = (("run", "confining"), per_conf("phi_r"))
    for name in ("fabric_a", "force_a_n", "force_a_t"):
        ds[name] = (("run", "confining", "biaxial_state"), per_conf(name)[:, :, None])
    ds["cbr"] = ("run", col("cbr"))
    if any("zone" in r for r in runs):
        ds["cbr_zone_strong_fraction"] = (("run", "cbr_state"), col("zone")[:, None])
        ds["cbr_zone_area_fraction"] = (("run", "cbr_state"), col("area", 0.14)[:, None])
        ds["cbr_zone_depth"] = (("run", "cbr_state"), col("depth", 0.0248)[:, None])
        ds["zone_strong_fraction"] = (("run", "confining", "biaxial_state"),
                                      per_conf("wall_zone")[:, :, None])
        ds["zone_area_fraction"] = (("run", "confining", "biaxial_state"),
                                    np.full((n, nc, 1), 0.2))
    if any("bonds" in r for r in runs):
        ds["bonds"] = ("run", col("bonds"))
        ds["cbr_zone_broken_bond_fraction"] = (("run", "cbr_state"), col("broken_zone")[:, None])
    return ds


SIZES_MM = (0.8, 1.5, 2.0, 3.0, 4.5, 6.0)
NOISE = (-0.2, 0.0, 0.2)  # the replicates' deviation, in units of the quantity's noise


def size_sweep(a_sign: float = 1.0, replicates: int = 3) -> list[dict]:
    """Friction angle and a flat below 3 mm (seed noise only), rising from 3 mm on (a falling
    with ``a_sign`` -1)."""
    runs = []
    for d in SIZES_MM:
        rise = max(0.0, d - 2.0)
        for rep in range(replicates):
            e = NOISE[rep]
            runs.append({"d": d * 1e-3, "rep": rep, "phi": 30 + 2.0 * rise + e,
                         "phi_r": 25 + 1.0 * rise + e,
                         "fabric_a": 0.2 + a_sign * 0.03 * rise + 0.01 * e,
                         "force_a_n": 0.3 + 0.02 * rise + 0.01 * e, "force_a_t": 0.05 + 0.01 * e})
    return runs


def test_size_flat_below_3mm_gives_that_size_and_agrees():
    f = size_finding(study(size_sweep()))
    assert f.verdict == AGREES, f.reason
    assert "peak friction angle 2 mm, a 2 mm" in f.answer
    assert "at 3 mm the change" in f.reason
    assert f.statement == PAPER["size"]
    # the table holds each size's mean and seed spread (sd of -0.2, 0, 0.2 = 0.2)
    row = next(r for r in f.data["long"] if r["quantity"].startswith("peak")
               and r["d_mm"] == 6.0)
    assert row["mean"] == pytest.approx(38.0) and row["spread"] == pytest.approx(0.2)
    assert row["replicates"] == 3
    assert f.rows[-1]["d_mm"] == 6.0 and f.rows[-1]["peak friction angle (deg)"] == "38 +- 0.2"


def test_size_opposite_trends_disagree():
    f = size_finding(study(size_sweep(a_sign=-1.0)))
    assert f.verdict == DISAGREES
    assert "Spearman rank correlation of the mean peak friction angle with the mean a" in f.reason
    assert "= -1.00" in f.reason


def test_size_change_everywhere_disagrees_with_stable_below_3mm():
    runs = [{**r, "phi": r["phi"] + 3 * r["d"] * 1e3} for r in size_sweep()]
    f = size_finding(study(runs))
    assert "peak friction angle 0.8 mm" in f.answer  # changes already at 1.5 mm
    assert f.verdict == DISAGREES


def test_size_one_replicate_is_not_determined_with_reason():
    f = size_finding(study(size_sweep(replicates=1)))
    assert f.verdict == NOT_DETERMINED
    assert "no seed spread" in f.reason


def test_size_keeps_a_run_whose_cbr_failed_not_one_whose_biaxial_failed():
    """A run's status is its first failed stage: a failed CBR test leaves its biaxial values,
    which the size finding uses; a failed biaxial test leaves NaN, which it cannot."""
    runs = size_sweep(replicates=2)
    runs[0] = {**runs[0], "status": 1, "cbr": np.nan}  # d = 0.8 mm: the CBR failed
    f = size_finding(study(runs))
    row = next(r for r in f.data["long"] if r["quantity"].startswith("peak")
               and r["d_mm"] == 0.8)
    assert row["replicates"] == 2, f.reason
    runs[0] = {**runs[0], **{k: np.nan for k in ("phi", "phi_r", "fabric_a", "force_a_n",
                                                 "force_a_t")}}
    f = size_finding(study(runs))
    assert f.verdict == NOT_DETERMINED and "0.8 mm has 1 finished replicate" in f.reason


def test_size_one_size_is_not_determined():
    f = size_finding(study([r for r in size_sweep() if r["d"] == 3e-3]))
    assert f.verdict == NOT_DETERMINED
    assert "1 base size(s)" in f.reason


def bs_sweep(best: float, replicates: int = 2) -> list[dict]:
    """Clumped runs BS / d = 3..8 at d = 3 mm whose friction angles are closest to the lab
    (55 deg peak, 41.2 residual) at ``best``; every CBR above the 80 % floor."""
    runs = []
    for bs in (3.0, 4.0, 5.0, 6.0, 7.0, 8.0):
        for rep in range(replicates):
            off = 3.0 * abs(bs - best) + 0.1 * rep
            runs.append({"d": 3e-3, "bs": bs, "rep": rep, "phi": 55 - off, "phi_r": 41.2 - off,
                         "cbr": 120.0})
    return runs


def test_bs_closest_to_lab_is_chosen():
    f = bs_finding(study(bs_sweep(best=5.0)), lab_table())
    best = [r for r in f.rows if r["best"]]
    assert [r["bs_ratio"] for r in best] == [5.0]
    assert best[0]["score"] == pytest.approx(np.mean([0.05 / 6, 0.05 / 2]))
    assert f.verdict == DISAGREES  # BS 6 is 3 deg off, far beyond the 0.1 deg seed spread
    assert "Best BS / d = 5" in f.answer and "rank 2 of 6" in f.answer
    six = next(r for r in f.rows if r["bs_ratio"] == 6.0)
    assert six["bounds_passed"] == six["bounds"] == 1


def test_bs_six_best_agrees_and_floors_decide():
    assert bs_finding(study(bs_sweep(best=6.0)), lab_table()).verdict == AGREES
    # closest at BS 5 (1.2 deg off) but failing the CBR floor: BS 6 (1.8 deg off), the best of
    # those passing every floor, is chosen
    runs = [{**r, "cbr": 50.0 if r["bs"] == 5.0 else 120.0} for r in bs_sweep(best=5.4)]
    f = bs_finding(study(runs), lab_table())
    assert [r["bs_ratio"] for r in f.rows if r["best"]] == [6.0]
    assert f.verdict == AGREES
    five = next(r for r in f.rows if r["bs_ratio"] == 5.0)
    assert five["bounds_passed"] == 0 and five["score"] < f.rows[3]["score"]


def test_bs_within_seed_spread_is_not_determined():
    runs = bs_sweep(best=5.0)
    for r in runs:  # a seed scatter of 4 deg: BS 5 and 6 cannot be told apart
        r["phi"] += 4.0 * (-1) ** r["rep"]
        r["phi_r"] += 4.0 * (-1) ** r["rep"]
    f = bs_finding(study(runs), lab_table())
    assert f.verdict == NOT_DETERMINED
    assert "within their combined seed spread" in f.reason


def test_bs_missing_measures_not_determined():
    f = bs_finding(study(size_sweep()), lab_table())
    assert f.verdict == NOT_DETERMINED and "no finished run with coarse aggregates" in f.reason
    assert bs_finding(study(bs_sweep(best=5.0)), None).reason == "no lab table"
    other = lab_table().assign(quantity=["cbr", "mc_cohesion", "mc_cohesion"])
    f = bs_finding(study(bs_sweep(best=5.0)), other)
    assert f.verdict == NOT_DETERMINED and "point rows is predicted" in f.reason


def test_lab_finding_at_bs_six():
    f = lab_finding(study(bs_sweep(best=6.0)), lab_table())
    assert f.verdict == AGREES and "3 of 3 predicted lab rows agree" in f.answer
    f = lab_finding(study(bs_sweep(best=3.0)), lab_table())  # 9 deg off at BS 6
    assert f.verdict == DISAGREES


def test_zones_concentrated_under_piston_agrees_no_bonds_said():
    runs = [{**r, "zone": 0.40 + 0.01 * r["rep"], "area": 0.14, "wall_zone": 0.15}
            for r in bs_sweep(best=6.0)]
    f = zone_finding(study(runs))
    assert f.verdict == AGREES, f.reason
    assert "No bonds in this study: fractures not measured" in f.answer
    row = next(r for r in f.rows if r["test"] == "CBR" and r["item"] == "strong contacts")
    assert row["concentration"] == pytest.approx(np.mean([0.40, 0.41]) / 0.14)
    assert "side-wall bands" in f.answer and "85.0% in the interior (80.0% of the area)" in f.answer


def test_zones_uniform_not_determined_and_missing_measure():
    runs = [{**r, "zone": 0.14 + 0.02 * (-1) ** r["rep"], "wall_zone": 0.2}
            for r in bs_sweep(best=6.0)]
    f = zone_finding(study(runs))
    assert f.verdict == NOT_DETERMINED and "of 1 (uniform)" in f.reason
    f = zone_finding(study(bs_sweep(best=6.0)))
    assert f.verdict == NOT_DETERMINED
    assert "has no cbr_zone_strong_fraction" in f.reason and "rerun gcrflow analyze" in f.reason


def test_zones_broken_bonds():
    runs = [{**r, "zone": 0.4, "wall_zone": 0.2, "bonds": 200.0, "broken_zone": 0.05}
            for r in bs_sweep(best=6.0)]
    f = zone_finding(study(runs))
    assert f.verdict == DISAGREES and "broken bonds do not concentrate" in f.reason
    runs = [{**r, "broken_zone": 0.6} for r in runs]
    f = zone_finding(study(runs))
    assert f.verdict == AGREES and "broke under the piston" in f.answer


def test_all_findings_and_figures():
    runs = size_sweep() + [{**r, "zone": 0.4, "wall_zone": 0.15} for r in bs_sweep(best=6.0)]
    findings = study_findings(study(runs), lab_table())
    assert [f.key for f in findings] == ["size", "bs", "lab", "zones"]
    assert [f.verdict for f in findings] == [AGREES, AGREES, AGREES, AGREES]
    figs = findings_figures(findings)
    assert set(figs) == {"findings_size", "findings_bs", "findings_zones"}


def test_size_uncorrelated_trends_not_determined():
    """a rises only at 4.5 mm and falls back at 6 mm: rank correlation with the friction angle
    below 0.5, no common trend determined."""
    runs = size_sweep()
    for r in runs:
        d = round(r["d"] * 1e3, 1)
        r["fabric_a"] = 0.2 + (0.05 if d == 0.8 else 0.1 if d == 4.5 else 0.0) + 0.01 * (
            r["rep"] - 1) * 0.2
    f = size_finding(study(runs))
    assert f.verdict in (NOT_DETERMINED, DISAGREES)
    assert "not determined" in f.answer.split("Same trend: ")[1][:20]


def test_zones_broken_bonds_at_the_last_cbr_state():
    """Bonds break as the piston goes in: the broken-bond measure is read at the last analysed
    CBR state, the strong contacts at the first."""
    runs = [{**r, "zone": 0.4, "wall_zone": 0.2, "bonds": 200.0, "broken_zone": 0.6}
            for r in bs_sweep(best=6.0)]
    ds = study(runs)
    ds = xr.concat([ds.isel(cbr_state=[0]), ds.isel(cbr_state=[0]).assign_coords(
        cbr_state=["end"])], dim="cbr_state", data_vars="minimal")
    ds["cbr_zone_broken_bond_fraction"][:, 0] = np.nan  # none broken at 2.54 mm
    ds["cbr_zone_strong_fraction"][:, 1] = 0.01  # not read: the strong network at 2.54 mm
    f = zone_finding(ds)
    assert f.verdict == AGREES, f.reason
    assert "Broken bonds (CBR state end)" in f.answer
    ds["cbr_zone_broken_bond_fraction"][:, 1] = np.nan
    f = zone_finding(ds)
    assert "no bond had broken at the last analysed CBR state (end)" in f.answer
