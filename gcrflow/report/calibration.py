"""The report's "Calibration" section (template ``calibration.html.j2``): the dataset of
``gcrflow calibrate`` (:mod:`gcrflow.lab.calibrate`) as the calibration's outcome, predicted
against measured for every lab row, the calibration path, and the angle against the searched
parameters."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from gcrflow.analysis.figures import _new_figure

__all__ = ["CalibrationSection", "calibration_section"]

#: the attributes of the calibration shown in the section's summary
SUMMARY = ("calibration_status", "stop_reason", "searched", "target_quantity", "target_value",
           "target_lab_tolerance", "tolerance", "confining", "calibrated_friction",
           "calibrated_rolling_friction", "calibrated_peak_friction_angle",
           "calibrated_residual_friction_angle", "calibrated_error", "cbr", "max_evaluations",
           "search_evaluations", "evaluations_run", "evaluations_cached",
           "evaluations_seeded", "evaluations_wall_time_s", "friction_min", "friction_max",
           "rolling_friction_min", "rolling_friction_max", "lab_table", "cbr_error")


@dataclass
class CalibrationSection:
    """What the template shows (``context``; None: no calibration in the study) and the
    figures (name -> matplotlib figure)."""

    context: dict | None
    figures: dict[str, Figure] = field(default_factory=dict)


def _text(values) -> list[str]:
    return [str(v) for v in np.asarray(values).tolist()]


def _path_figure(ds: xr.Dataset) -> Figure:
    """Peak (and residual) friction angle against each searched parameter, the target with
    the calibration and lab tolerances as bands, the chosen point circled."""
    phase = ds["evaluation_phase"].values
    lines = [(1, "friction", "contact.friction (rolling friction "
              f"{ds.attrs['rolling_friction_min']:g})")]
    if (phase == 2).any():
        lines.append((2, "rolling_friction", "contact.rolling_friction (friction "
                      f"{ds.attrs['friction_max']:g})"))
    fig = _new_figure((4.6 * len(lines), 3.4))
    axes = np.atleast_1d(fig.subplots(1, len(lines)))
    target = ds.attrs["target_quantity"]
    value, tol = float(ds.attrs["target_value"]), float(ds.attrs["tolerance"])
    lab_tol = float(ds.attrs["target_lab_tolerance"])
    order = ds["evaluation_order"].values
    for ax, (k, name, label) in zip(axes, lines, strict=True):
        on = phase == k
        if k == 2:  # the friction line's end point starts the rolling line
            on |= (phase == 1) & (ds["friction"].values == ds.attrs["friction_max"])
        x = ds[name].values
        ax.axhspan(value - lab_tol, value + lab_tol, color="C2", alpha=0.12,
                   label=f"lab {value:g} +- {lab_tol:g}")
        ax.axhspan(value - tol, value + tol, color="C2", alpha=0.3,
                   label=f"calibration tolerance +- {tol:g}")
        for var, style, what in ((target, "o", target.replace("_", " ")),
                                 ("residual_friction_angle" if target != "residual_friction_angle"
                                  else "peak_friction_angle", "s", None)):
            y = ds[var].values
            sel = on & np.isfinite(y)
            idx = np.argsort(x[sel])
            ax.plot(x[sel][idx], y[sel][idx], style + ("-" if what else ":"),
                    color="C0" if what else "C7", ms=5,
                    label=(what or var.replace("_", " ")) + " (deg)")
        for xi, yi, o in zip(x[on], ds[target].values[on], order[on], strict=True):
            ax.annotate("seed" if o == 0 else str(int(o)), (xi, yi), textcoords="offset points",
                        xytext=(4, 4), fontsize=7)
        chosen = (ds.attrs["calibrated_friction"], ds.attrs["calibrated_rolling_friction"])
        at = on & (ds["friction"].values == chosen[0]) & (
            ds["rolling_friction"].values == chosen[1])
        if at.any():
            ax.plot(x[at], ds[target].values[at], "o", mfc="none", mec="C3", ms=12,
                    label="chosen")
        ax.set(xlabel=label, ylabel="friction angle (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Calibration path: {ds.attrs['calibration_status']} "
                 f"({ds.attrs['stop_reason']})", fontsize=10)
    return fig


def calibration_section(ds: xr.Dataset | None, source: str | None = None) -> CalibrationSection:
    """The section of the calibration dataset ``ds`` (None: the study has none; a failure
    dataset of ``gcrflow guard``: the failure)."""
    if ds is None:
        return CalibrationSection(None)
    if ds.attrs.get("status") == "failed":
        return CalibrationSection({"failed": True, "source": source,
                                   "error": str(ds.attrs.get("error", "")),
                                   "failed_stage": str(ds.attrs.get("failed_stage", ""))})
    summary = {k: ds.attrs[k].item() if hasattr(ds.attrs[k], "item") else ds.attrs[k]
               for k in SUMMARY if k in ds.attrs}
    path = []
    for i in range(ds.sizes["evaluation"]):
        path.append({
            "order": int(ds["evaluation_order"].values[i]),
            "phase": int(ds["evaluation_phase"].values[i]),
            "friction": float(ds["friction"].values[i]),
            "rolling_friction": float(ds["rolling_friction"].values[i]),
            "peak": float(ds["peak_friction_angle"].values[i]),
            "residual": float(ds["residual_friction_angle"].values[i]),
            "wall_time_s": float(ds["evaluation_wall_time"].values[i]),
            "origin": str(ds["evaluation_origin"].values[i]),
            "same_sample": bool(ds["same_sample"].values[i]),
            "error": str(ds["evaluation_error"].values[i]) if "evaluation_error" in ds else "",
        })
    path.sort(key=lambda r: (r["order"] == 0, r["order"], r["friction"]))
    lab = []
    quantities = _text(ds["lab_quantity"].values)
    for i, quantity in enumerate(quantities):
        lab.append({
            "quantity": quantity, "predicted": float(ds["predicted"].values[i]),
            "value": float(ds["lab_value"].values[i]),
            "tolerance": float(ds["lab_tolerance"].values[i]),
            "kind": str(ds["lab_kind"].values[i]), "units": str(ds["lab_units"].values[i]),
            "material": str(ds["lab_material"].values[i]),
            "source": str(ds["lab_source"].values[i]),
            "status": str(ds["lab_status"].values[i]), "note": str(ds["lab_note"].values[i]),
            "fitted": bool(ds["fitted"].values[i]),
        })
    skipped = json.loads(ds.attrs.get("skipped_seeds", "{}") or "{}")
    context = {"failed": False, "source": source, "summary": summary, "path": path,
               "lab": lab, "skipped": skipped,
               "reached": summary.get("calibration_status") == "reached",
               "cbr_ok": math.isfinite(float(summary.get("cbr", math.nan)))}
    return CalibrationSection(context, {"calibration_path": _path_figure(ds)})
