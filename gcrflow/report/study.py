"""The study report: one self-contained HTML page (figures embedded as PNG data URIs) from the
merged study dataset (:mod:`gcrflow.io.merge`), a Jinja2 template and matplotlib.

Sections: runs and their status; coordination number, anisotropies ``a``, ``a_n``, ``a_t`` and
friction angle against each swept parameter (mean and seed spread); stress-strain and
volumetric curves; pressure-penetration curves with the CBR; rose diagrams and force-chain maps
of one run's saved states; Mohr-Coulomb fits; the lab-agreement table (``params/lab.csv``);
run times per stage. :func:`study_report` returns the page and the figures, so the CLI, the
Snakemake rule and a notebook share it.
"""

from __future__ import annotations

import base64
import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr
from matplotlib.figure import Figure

from gcrflow.analysis.figures import _new_figure
from gcrflow.report.calibration import calibration_section

__all__ = ["LabTableError", "Report", "load_lab_table", "lab_agreement", "study_report",
           "stage_times", "LAB_COLUMNS"]

#: the columns of params/lab.csv
LAB_COLUMNS = ("quantity", "value", "tolerance", "kind", "units", "material", "source")
#: the swept parameters the report plots against, with their axis labels
SWEEPS = {"base_diameter": ("base particle diameter d (mm)", 1e3),
          "bs_ratio": ("breaking sieve ratio BS / d", 1.0),
          "friction": ("inter-particle friction coefficient", 1.0)}
#: the meso and macro quantities plotted against each swept parameter
SWEEP_QUANTITIES = {"coordination_number": "coordination number Nc",
                    "fabric_a": "contact anisotropy a", "force_a_n": "normal-force anisotropy a_n",
                    "force_a_t": "tangential-force anisotropy a_t",
                    "peak_friction_angle": "peak friction angle (deg)"}


class LabTableError(ValueError):
    """A bad lab table: names the file, the row and the column."""


@dataclass
class Report:
    """The rendered page and its figures (name -> PNG bytes), written by the caller."""

    html: str
    figures: dict[str, bytes] = field(default_factory=dict)


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def load_lab_table(path: str | os.PathLike) -> pd.DataFrame:
    """``params/lab.csv``: one laboratory or specification value per row, each with its
    source. ``kind`` is ``point`` (agreement: within ``tolerance``, in the row's units),
    ``min`` (a floor) or ``max`` (a ceiling); ``quantity`` names a variable of the study
    dataset."""
    path = Path(path)
    try:
        table = pd.read_csv(path, comment="#", skipinitialspace=True)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise LabTableError(f"{path}: not a readable CSV table ({exc})") from None
    missing = [c for c in LAB_COLUMNS if c not in table.columns]
    if missing:
        raise LabTableError(f"{path}: column {missing[0]!r} is missing (expected "
                            f"{', '.join(LAB_COLUMNS)})")
    for i, row in table.iterrows():
        where = f"{path}: row {i + 1}"
        if not str(row["source"]).strip() or pd.isna(row["source"]):
            raise LabTableError(f"{where}: column 'source' is empty (a row without its source "
                                "is not a measurement)")
        if row["kind"] not in ("point", "min", "max"):
            raise LabTableError(f"{where}: column 'kind' = {row['kind']!r}: must be point, min "
                                "or max")
        if not math.isfinite(float(row["value"])):
            raise LabTableError(f"{where}: column 'value' = {row['value']!r}: not a number")
        if row["kind"] == "point" and not float(row["tolerance"]) >= 0:
            raise LabTableError(f"{where}: column 'tolerance' = {row['tolerance']!r}: a point "
                                "value needs a tolerance >= 0")
    return table


def lab_agreement(study: xr.Dataset, lab: pd.DataFrame) -> list[dict]:
    """Each lab row against the study's prediction: the mean (and standard deviation) of
    ``quantity`` over the runs that finished, and whether it agrees (within the tolerance, or
    on the right side of a floor or ceiling)."""
    ok = study["status"] == 0
    rows = []
    for _, row in lab.iterrows():
        name = str(row["quantity"])
        entry = {k: row[k] for k in LAB_COLUMNS}
        if name not in study:
            entry.update(predicted=np.nan, spread=np.nan, agrees=None,
                         note=f"{name!r} is not a variable of the study dataset")
            rows.append(entry)
            continue
        values = study[name].where(ok).values.ravel()
        values = values[np.isfinite(values)]
        pred = float(values.mean()) if values.size else np.nan
        spread = float(values.std()) if values.size > 1 else np.nan
        value = float(row["value"])
        if not np.isfinite(pred):
            agrees = None
        elif row["kind"] == "min":
            agrees = pred >= value
        elif row["kind"] == "max":
            agrees = pred <= value
        else:
            agrees = abs(pred - value) <= float(row["tolerance"])
        entry.update(predicted=pred, spread=spread, agrees=agrees, note="")
        rows.append(entry)
    return rows


def stage_times(study: xr.Dataset, benchmarks: str | os.PathLike | None = None) -> list[dict]:
    """Wall time per stage: the sum over a run's files of each stage (provenance
    ``wall_time_s``), mean and total over the runs; with ``benchmarks`` (the workflow's
    benchmark directory) also Snakemake's measured seconds and peak memory per stage."""
    wall = study["wall_time_s"].groupby(study["file_stage"]).sum(min_count=1)
    bench: dict[str, dict[str, float]] = {}
    if benchmarks is not None and Path(benchmarks).is_dir():
        for tsv in sorted(Path(benchmarks).rglob("*.tsv")):
            try:
                frame = pd.read_csv(tsv, sep="\t")
            except (pd.errors.ParserError, pd.errors.EmptyDataError):
                continue
            stage = tsv.stem.split("_", 1)[0]
            b = bench.setdefault(stage, {"s": 0.0, "max_rss": 0.0, "jobs": 0})
            b["s"] += float(frame["s"].sum())
            b["max_rss"] = max(b["max_rss"], float(pd.to_numeric(
                frame.get("max_rss", pd.Series([np.nan])), errors="coerce").max()))
            b["jobs"] += 1
    out = []
    for stage in wall["file_stage"].values:
        per_run = wall.sel(file_stage=stage).values
        b = bench.get(str(stage), {})
        out.append({"stage": str(stage), "mean_s": float(np.nanmean(per_run)),
                    "total_s": float(np.nansum(per_run)), "bench_s": b.get("s", np.nan),
                    "bench_jobs": b.get("jobs", 0), "max_rss_mb": b.get("max_rss", np.nan)})
    return out


# --------------------------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------------------------


def _sweep_figure(study: xr.Dataset, param: str) -> Figure | None:
    """The meso and macro quantities at the first analysed biaxial state against ``param``:
    mean over the runs sharing a value (other parameters pooled) with the seed spread (one
    standard deviation) as error bars, one line per confinement."""
    ok = study.where(study["status"] == 0, drop=False)
    values = np.unique(study[param].values[np.isfinite(study[param].values)])
    if values.size < 2:
        return None
    label, scale = SWEEPS[param]
    names = list(SWEEP_QUANTITIES)
    fig = _new_figure((3.2 * len(names), 3.0))
    axes = fig.subplots(1, len(names))
    for ax, name in zip(axes, names, strict=True):
        var = ok[name]
        if "biaxial_state" in var.dims:
            var = var.isel(biaxial_state=0)
        for c in study["confining"].values:
            v = var.sel(confining=c)
            grouped = v.groupby(study[param])
            mean, std = grouped.mean(), grouped.std()
            ax.errorbar(mean[param].values * scale, mean.values, yerr=std.values, marker="o",
                        capsize=3, label=f"s3 = {c / 1e3:g} kPa")
        ax.set_xlabel(label)
        ax.set_title(SWEEP_QUANTITIES[name], fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    return fig


def _biaxial_figure(study: xr.Dataset) -> Figure:
    fig = _new_figure((10, 3.6))
    ax_q, ax_v = fig.subplots(1, 2)
    strain = study["strain"].values
    colors = {c: f"C{i}" for i, c in enumerate(study["confining"].values)}
    for r in study["run"].values:
        for c in study["confining"].values:
            q = study["curve_deviator_stress"].sel(run=r, confining=c).values
            ev = study["curve_volumetric_strain"].sel(run=r, confining=c).values
            if not np.isfinite(q).any():
                continue
            first = r == study["run"].values[0]
            ax_q.plot(strain * 100, q / 1e3, color=colors[c], lw=1,
                      label=f"s3 = {c / 1e3:g} kPa" if first else None)
            ax_v.plot(strain * 100, ev * 100, color=colors[c], lw=1)
    ax_q.set(xlabel="axial strain (%)", ylabel="deviator stress q (kPa)",
             title="stress-strain (every run)")
    ax_v.set(xlabel="axial strain (%)", ylabel="volumetric strain (%)", title="volumetric")
    for ax in (ax_q, ax_v):
        ax.grid(alpha=0.3)
    if ax_q.get_legend_handles_labels()[0]:
        ax_q.legend(fontsize=8)
    return fig


def _cbr_figure(study: xr.Dataset) -> Figure:
    fig = _new_figure((6, 3.8))
    ax = fig.subplots()
    pen = study["penetration"].values
    for r in study["run"].values:
        p = study["curve_piston_pressure"].sel(run=r).values
        if not np.isfinite(p).any():
            continue
        cbr = float(study["cbr"].sel(run=r))
        d = float(study["base_diameter"].sel(run=r)) * 1e3
        ax.plot(pen * 1e3, p / 1e6, lw=1, label=f"d = {d:g} mm: CBR {cbr:.3g} %")
    for x, p in ((2.54, 6.9), (5.08, 10.3)):
        ax.plot([x], [p], "k+", ms=10)
    ax.set(xlabel="penetration (mm)", ylabel="piston pressure (MPa)",
           title="CBR: pressure-penetration (+: standard crushed stone)")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    return fig


def _mohr_figure(study: xr.Dataset, run: int) -> Figure | None:
    s1 = study["peak_sigma1"].sel(run=run).values
    s3 = study["peak_sigma3"].sel(run=run).values
    ok = np.isfinite(s1) & np.isfinite(s3)
    if not ok.any():
        return None
    fig = _new_figure((6, 3.6))
    ax = fig.subplots()
    t = np.linspace(0, np.pi, 100)
    for a, b in zip(s1[ok], s3[ok], strict=True):
        centre, radius = (a + b) / 2, (a - b) / 2
        ax.plot((centre + radius * np.cos(t)) / 1e3, radius * np.sin(t) / 1e3, "C0")
    c = float(study["mc_cohesion"].sel(run=run))
    phi = float(study["mc_friction_angle"].sel(run=run))
    if np.isfinite(c) and np.isfinite(phi):
        s = np.linspace(0, float(np.max(s1[ok])), 10)
        ax.plot(s / 1e3, (c + s * np.tan(np.radians(phi))) / 1e3, "C3--",
                label=f"c = {c / 1e3:.3g} kPa, phi = {phi:.3g} deg")
        ax.legend(fontsize=8)
    ax.set(xlabel="normal stress (kPa)", ylabel="shear stress (kPa)", aspect="equal",
           title=f"Mohr circles at the peak, {study['run_id'].values[run]}")
    ax.grid(alpha=0.3)
    return fig


def _times_figure(times: list[dict]) -> Figure:
    fig = _new_figure((6, 3.0))
    ax = fig.subplots()
    ax.bar([t["stage"] for t in times], [t["mean_s"] for t in times], color="C2")
    ax.set(ylabel="wall time per run (s)", title="run time per stage (mean over runs)")
    ax.grid(alpha=0.3, axis="y")
    return fig


def _state_figures(paths: Sequence[str | os.PathLike]) -> dict[str, Figure]:
    """Rose diagram and force-chain map of each saved state (non-failed ones)."""
    from gcrflow.analysis.state import analysis_figures, analyze_dataset
    from gcrflow.io.failure import read_failure
    from gcrflow.io.scene import open_scene_dataset

    figures = {}
    for path in paths:
        if read_failure(path) is not None:
            continue
        ds = open_scene_dataset(path)
        figs = analysis_figures(ds, analyze_dataset(ds, source=path), source=path)
        stem = Path(path).stem
        for kind, fig in figs.items():
            figures[f"{stem}_{kind}"] = fig
    return figures


# --------------------------------------------------------------------------------------------
# the page
# --------------------------------------------------------------------------------------------


def _runs_table(study: xr.Dataset) -> list[dict]:
    rows = []
    for r in study["run"].values:
        s = study.sel(run=r)
        rows.append({
            "run": int(r), "base_diameter_mm": float(s["base_diameter"]) * 1e3,
            "bs_ratio": float(s["bs_ratio"]), "friction": float(s["friction"]),
            "replicate": int(s["replicate"]), "seed": int(s["seed"]),
            "status": "ok" if int(s["status"]) == 0 else "failed",
            "failed_stage": str(s["failed_stage"].values), "error": str(s["error"].values),
            "particles": float(s["sample_particles"]), "porosity": float(s["sample_porosity"]),
            "peak_phi": [float(v) for v in s["peak_friction_angle"].values],
            "mc_c_kpa": float(s["mc_cohesion"]) / 1e3, "mc_phi": float(s["mc_friction_angle"]),
            "cbr": float(s["cbr"]),
        })
    return rows


def report_environment():
    """The Jinja2 environment of the report templates (``gcrflow/report/templates``), with the
    ``num`` filter: a number formatted, ``-`` for None and NaN."""
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader("gcrflow.report", "templates"),
                             autoescape=jinja2.select_autoescape(["html", "j2"]),
                             undefined=jinja2.StrictUndefined)
    env.filters["num"] = lambda v, fmt="{:.3g}": "-" if v is None or (
        isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)
    return env


def study_report(study: xr.Dataset, *, states: Sequence[str | os.PathLike] = (),
                 lab: pd.DataFrame | None = None, lab_source: str | None = None,
                 benchmarks: str | os.PathLike | None = None, report_run: int = 0,
                 calibration: xr.Dataset | None = None,
                 calibration_source: str | None = None,
                 study_source: str = "results/study.nc") -> Report:
    """The report page of ``study`` (module notes). ``states`` are the saved state files whose
    rose diagrams and force-chain maps are drawn; ``lab`` the lab table
    (:func:`load_lab_table`); ``benchmarks`` the workflow's benchmark directory;
    ``report_run`` the run whose Mohr circles are drawn; ``calibration`` the dataset of
    ``gcrflow calibrate`` (:mod:`gcrflow.report.calibration`), read from
    ``calibration_source``; ``study_source`` is the path the page tells a reader to open."""
    from gcrflow.report.findings import findings_figures, study_findings

    report_run = int(report_run) % study.sizes["run"]
    figs: dict[str, Figure | None] = {}
    for param in SWEEPS:
        figs[f"sweep_{param}"] = _sweep_figure(study, param)
    figs["biaxial_curves"] = _biaxial_figure(study)
    figs["cbr_curves"] = _cbr_figure(study)
    figs["mohr_coulomb"] = _mohr_figure(study, report_run)
    times = stage_times(study, benchmarks)
    figs["stage_times"] = _times_figure(times)
    calibration_part = calibration_section(calibration, calibration_source)
    figs.update(calibration_part.figures)
    figs.update(_state_figures(states))
    findings = study_findings(study, lab)  # the Findings section (gcrflow.report.findings)
    figs.update(findings_figures(findings))
    pngs = {name: _png(fig) for name, fig in figs.items() if fig is not None}
    images = {name: "data:image/png;base64," + base64.b64encode(data).decode()
              for name, data in pngs.items()}
    html = report_environment().get_template("study.html.j2").render(
        attrs=study.attrs, runs=_runs_table(study),
        confining=[float(c) for c in study["confining"].values],
        images=images, sweeps={p: SWEEPS[p][0] for p in SWEEPS},
        states=[n for n in images if n.endswith(("_rose_diagram", "_force_chain_map"))],
        lab=lab_agreement(study, lab) if lab is not None else None, lab_source=lab_source,
        calibration=calibration_part.context,
        times=times, report_run=str(study["run_id"].values[report_run]), findings=findings,
        study_source=str(study_source),
    )
    return Report(html=html, figures=pngs)
