"""The benchmark report: run time against error from the benchmark dataset
(:func:`gcrflow.io.benchmark.merge_benchmark`): a table per variant (wall time relative to the
reference, each error's mean and seed spread), the Pareto plot (error against run time, the
non-dominated variants joined) and the verdict on the defaults (issue 8: at most 2 % error on
the peak strength and on the CBR reading at 10 x less run time or better). The page, the
figure and a Markdown table for ``BENCHMARKS.md`` come from one call, :func:`benchmark_report`.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
import xarray as xr

from gcrflow.analysis.figures import _new_figure
from gcrflow.io.benchmark import (
    ERROR_QUANTITIES,
    PEAK_WINDOW,
    QUANTITIES,
    REFERENCE,
    STRAIN_CELL,
)
from gcrflow.report.study import Report, _png, report_environment

__all__ = ["ACCURACY_GOAL", "SPEEDUP_GOAL", "INTERVAL_Z", "BenchmarkSummary",
           "benchmark_goals", "benchmark_summary", "benchmark_tests", "pareto_front",
           "benchmark_report"]

#: the issue's bar for the defaults: relative error at most this on the headline quantities
#: (benchmark.accuracy_goal's default; a dataset's own config says its goal)
ACCURACY_GOAL = 0.02
#: ... at this many times less run time than the reference, or better (benchmark.speedup_goal)
SPEEDUP_GOAL = 10.0
#: the verdict's interval: the mean error +- this many standard errors (std / sqrt(seeds));
#: "meets" needs all of it within the goal, "misses" all of it outside (or the speed missed),
#: else the benchmark does not resolve the goal
INTERVAL_Z = 2.0
#: each test as the page and the Markdown name it
TEST_NAMES = {"biaxial": "biaxial", "cbr": "CBR"}
#: what the page and the Markdown say of each outcome
VERDICT_WORDS = {"meets": "meets the goal", "misses": "misses the goal",
                 "not resolved": "does not resolve the goal"}
#: the headline quantity of each test (the Pareto plot's error axis) and its label
HEADLINE = {"biaxial": ("smoothed_peak_deviator_stress",
                        f"peak deviator stress (mean over {100 * PEAK_WINDOW:g} % strain)"),
            "cbr": ("pressure_2_54", "bearing pressure at 2.54 mm")}
#: the column labels of the tables
LABELS = {"peak_deviator_stress": "q_peak", "smoothed_peak_deviator_stress": "q_peak smoothed",
          "peak_friction_angle": "phi_peak", "fabric_a_peak": "a at peak",
          "pressure_2_54": "p(2.54 mm)"}
#: the error columns of each test
TEST_ERRORS = {test: [q for q in ERROR_QUANTITIES if (QUANTITIES[q][0] == "cbr") == (test == "cbr")]
               for test in HEADLINE}


@dataclass
class BenchmarkSummary:
    """Per variant: its knob and base, the seeds that finished, per test the mean wall time
    (s) and mean time relative to the reference, per error quantity the mean, the sample
    standard deviation over seeds (``_spread``) and the standard error of the mean
    (``_stderr``), and whether it lies on each test's Pareto front; ``tests``: the tests the
    benchmark ran."""

    table: pd.DataFrame
    verdict: dict
    tests: tuple[str, ...] = tuple(HEADLINE)
    accuracy_goal: float = ACCURACY_GOAL
    speedup_goal: float = SPEEDUP_GOAL


def _mean_std(values: np.ndarray) -> tuple[float, float]:
    ok = values[np.isfinite(values)]
    if ok.size == 0:
        return math.nan, math.nan
    return float(ok.mean()), float(ok.std(ddof=1)) if ok.size > 1 else math.nan


def _outcome(error: float, stderr: float, speedup: float, accuracy_goal: float = ACCURACY_GOAL,
             speedup_goal: float = SPEEDUP_GOAL) -> str:
    """``meets``, ``misses`` or ``not resolved``: the goals against the speedup and the
    interval error +- :data:`INTERVAL_Z` standard errors (module notes)."""
    if not (math.isfinite(error) and math.isfinite(speedup)):
        return "not resolved"
    if speedup < speedup_goal:
        return "misses"
    half = INTERVAL_Z * stderr if math.isfinite(stderr) else math.inf
    if abs(error) + half <= accuracy_goal:
        return "meets"
    if abs(error) - half > accuracy_goal:
        return "misses"
    return "not resolved"


def benchmark_goals(ds: xr.Dataset) -> tuple[float, float]:
    """The accuracy and speedup goals of the benchmark dataset ``ds`` (its config's
    ``benchmark.accuracy_goal`` and ``speedup_goal``; the issue's before they existed)."""
    config = json.loads(ds.attrs.get("config_json", "{}")).get("benchmark", {})
    return (float(config.get("accuracy_goal", ACCURACY_GOAL)),
            float(config.get("speedup_goal", SPEEDUP_GOAL)))


def benchmark_tests(ds: xr.Dataset) -> tuple[str, ...]:
    """The tests the benchmark dataset ``ds`` ran (its ``tests`` attribute; both before)."""
    named = str(ds.attrs.get("tests", " ".join(HEADLINE))).split()
    return tuple(t for t in HEADLINE if t in named)


def pareto_front(times: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Which points are non-dominated (no other point at most as slow and as wrong, and
    better in one); NaN points never are."""
    times, errors = np.asarray(times, float), np.asarray(errors, float)
    ok = np.isfinite(times) & np.isfinite(errors)
    front = np.zeros(times.shape, bool)
    for i in np.flatnonzero(ok):
        others = ok.copy()
        others[i] = False
        dominated = (others & (times <= times[i]) & (errors <= errors[i])
                     & ((times < times[i]) | (errors < errors[i])))
        front[i] = not dominated.any()
    return front


def benchmark_summary(ds: xr.Dataset) -> BenchmarkSummary:
    """The per-variant table and the verdict on the ``default`` variant (module notes)."""
    rows = []
    reference = list(ds["variant"].values).index(REFERENCE)
    work = {test: ds[f"{test}_steps"].values * ds[f"{test}_particles"].values
            for test in HEADLINE}
    work_ratio = {test: w / w[reference] for test, w in work.items()}
    for i, variant in enumerate(ds["variant"].values):
        row = {"variant": str(variant), "knob": str(ds["knob"].values[i]),
               "base": str(ds["base"].values[i]),
               "seeds": int(np.count_nonzero(ds["failure"].values[i] == ""))}
        for test in HEADLINE:
            wall = ds[f"{test}_wall_time"].values[i]
            row[f"{test}_wall_time"] = _mean_std(wall)[0]
            row[f"{test}_time_ratio"] = _mean_std(1.0 / ds[f"speedup_{test}"].values[i])[0]
            row[f"{test}_particles"] = _mean_std(ds[f"{test}_particles"].values[i])[0]
            row[f"{test}_work_ratio"] = _mean_std(work_ratio[test][i])[0]
        for name in ERROR_QUANTITIES:
            errors = ds[f"error_{name}"].values[i]
            mean, std = _mean_std(errors)
            row[f"{name}_error"], row[f"{name}_spread"] = mean, std
            finite = np.count_nonzero(np.isfinite(errors))
            row[f"{name}_stderr"] = std / math.sqrt(finite) if finite else math.nan
        rows.append(row)
    table = pd.DataFrame(rows)
    for test, (name, _) in HEADLINE.items():
        table[f"{test}_front"] = pareto_front(table[f"{test}_time_ratio"].values,
                                              np.abs(table[f"{name}_error"].values))
    verdict = {}
    tests = benchmark_tests(ds)
    accuracy_goal, speedup_goal = benchmark_goals(ds)
    if "default" in set(table["variant"]):
        d = table.set_index("variant").loc["default"]
        for test in tests:
            name, label = HEADLINE[test]
            speedup = 1.0 / d[f"{test}_time_ratio"]
            error, stderr = d[f"{name}_error"], d[f"{name}_stderr"]
            outcome = _outcome(error, stderr, speedup, accuracy_goal, speedup_goal)
            verdict[test] = {"quantity": label, "speedup": speedup, "error": error,
                             "spread": d[f"{name}_spread"], "stderr": stderr,
                             "seeds": int(d["seeds"]), "outcome": outcome,
                             "words": VERDICT_WORDS[outcome], "meets": outcome == "meets"}
    return BenchmarkSummary(table=table, verdict=verdict, tests=tests,
                            accuracy_goal=accuracy_goal, speedup_goal=speedup_goal)


def _pareto_figure(summary: BenchmarkSummary):
    table = summary.table
    fig = _new_figure((5.5 * len(summary.tests), 4.6))
    for k, test in enumerate(summary.tests):
        name, label = HEADLINE[test]
        ax = fig.add_subplot(1, len(summary.tests), k + 1)
        x = table[f"{test}_time_ratio"].values
        y = 100.0 * np.abs(table[f"{name}_error"].values)
        err = 100.0 * table[f"{name}_spread"].values
        interval = 100.0 * INTERVAL_Z * table[f"{name}_stderr"].values
        ok = np.isfinite(x) & np.isfinite(y)
        for knob in dict.fromkeys(table["knob"]):
            sel = ok & (table["knob"].values == knob)
            if sel.any():
                bars = ax.errorbar(x[sel], y[sel], yerr=np.nan_to_num(err[sel]), fmt="o",
                                   ms=5, capsize=3, lw=0.8, label=knob)
                ax.errorbar(x[sel], y[sel], yerr=np.nan_to_num(interval[sel]), fmt="none",
                            elinewidth=4, alpha=0.45, color=bars[0].get_color())
        front = table[f"{test}_front"].values & ok
        order = np.argsort(x[front])
        ax.plot(x[front][order], y[front][order], "k--", lw=0.8, label="Pareto front")
        for xi, yi, name_i in zip(x[ok], y[ok], table["variant"].values[ok], strict=True):
            ax.annotate(name_i, (xi, yi), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
        ax.axhline(100 * summary.accuracy_goal, color="tab:red", lw=0.8, ls=":")
        if summary.speedup_goal > 0:
            ax.axvline(1.0 / summary.speedup_goal, color="tab:red", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_xlabel(f"{test} wall time / reference's")
        ax.set_ylabel(f"|error| of the {label} (%)")
        ax.set_title(f"{test}: mean over seeds; bars: seed spread (thin), "
                     f"{INTERVAL_Z:g} standard errors (thick)", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        if k == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _strain_figure(ds: xr.Dataset):
    """Each variant's error of the deviator stress strain by strain (its mean over the seeds,
    the band :data:`INTERVAL_Z` standard errors), or None for a dataset without it (a CBR-only
    benchmark, one merged before it existed)."""
    name = "error_deviator_stress_by_strain"
    if name not in ds or ds.sizes.get("axial_strain", 0) == 0:
        return None
    fig = _new_figure((7.5, 4.6))
    ax = fig.add_subplot()
    strain = 100.0 * ds["axial_strain"].values
    for variant in ds["variant"].values:
        if variant == REFERENCE:
            continue
        errors = 100.0 * ds[name].sel(variant=variant).values  # (seed, axial_strain)
        count = np.isfinite(errors).sum(axis=0)
        if not count.any():
            continue
        mean, spread = np.array([_mean_std(cell) for cell in errors.T]).T
        half = INTERVAL_Z * spread / np.sqrt(np.maximum(count, 1))
        line, = ax.plot(strain, mean, lw=1.2, label=str(variant))
        ax.fill_between(strain, mean - half, mean + half, color=line.get_color(), alpha=0.2)
    ax.axhline(0.0, color="k", lw=0.6)
    goal = 100.0 * benchmark_goals(ds)[0]
    for sign in (-1.0, 1.0):
        ax.axhline(sign * goal, color="tab:red", lw=0.8, ls=":")
    ax.set_xlabel("axial strain (%)")
    ax.set_ylabel("error of the deviator stress (%)")
    ax.set_title(f"mean over seeds of each cell of {100 * STRAIN_CELL:g} % strain; bands: "
                 f"{INTERVAL_Z:g} standard errors", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _fmt(value: float, fmt: str) -> str:
    return "-" if value is None or not math.isfinite(value) else fmt.format(value)


def _markdown(summary: BenchmarkSummary, ds: xr.Dataset) -> str:
    """The summary table as Markdown (for BENCHMARKS.md), the columns of the tests run, errors
    in percent as mean +- seed spread; "work": engine steps x particles, the
    machine-independent cost."""
    names = TEST_NAMES
    head = ["variant", "knob", "seeds"]
    for test in summary.tests:
        head += [f"{names[test]} time (s)", "/ ref", "work / ref",
                 *[f"{LABELS[n]} error %" for n in TEST_ERRORS[test]]]
    head.append(f"front ({' / '.join(names[t] for t in summary.tests)})")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.table.iterrows():
        def err(name, r=r):
            return (f"{_fmt(100 * r[f'{name}_error'], '{:+.2f}')} +- "
                    f"{_fmt(100 * r[f'{name}_spread'], '{:.2f}')}")
        cells = [r["variant"], r["knob"], str(r["seeds"])]
        for test in summary.tests:
            cells += [_fmt(r[f"{test}_wall_time"], "{:.1f}"),
                      _fmt(r[f"{test}_time_ratio"], "{:.3f}"),
                      _fmt(r[f"{test}_work_ratio"], "{:.3f}"),
                      *[err(n) for n in TEST_ERRORS[test]]]
        cells.append(" / ".join("yes" if r[f"{t}_front"] else "no" for t in summary.tests))
        lines.append("| " + " | ".join(cells) + " |")
    for test, v in summary.verdict.items():
        lines.append("")
        lines.append(f"Defaults, {test}: {_fmt(v['speedup'], '{:.1f}')} x faster than the "
                     f"reference, {v['quantity']} error {_fmt(100 * v['error'], '{:+.2f}')} +- "
                     f"{_fmt(100 * v['spread'], '{:.2f}')} % (seed spread; standard error "
                     f"{_fmt(100 * v['stderr'], '{:.2f}')} % over {v['seeds']} seeds): "
                     f"{v['words']} (<= {100 * summary.accuracy_goal:g} % at "
                     f">= {summary.speedup_goal:g} x; the mean +- {INTERVAL_Z:g} standard "
                     f"errors).")
    return "\n".join(lines) + "\n"


def benchmark_report(ds: xr.Dataset, *, source: str = "results/benchmark.nc"
                     ) -> tuple[Report, str]:
    """The page (with the Pareto plot embedded) and the Markdown table of the benchmark
    dataset ``ds``, read from ``source``."""
    if REFERENCE not in list(ds["variant"].values):
        raise ValueError(f"{source}: no {REFERENCE!r} variant")
    summary = benchmark_summary(ds)
    png = _png(_pareto_figure(summary))
    figures = {"pareto": png}
    by_strain = _strain_figure(ds)
    if by_strain is not None:
        figures["by_strain"] = _png(by_strain)
    markdown = _markdown(summary, ds)
    failures = [(str(v), int(s), str(ds["failure"].sel(variant=v, seed=s).values))
                for v in ds["variant"].values for s in ds["seed"].values
                if str(ds["failure"].sel(variant=v, seed=s).values)]
    html = report_environment().get_template("benchmark.html.j2").render(
        attrs=ds.attrs, table=summary.table.to_dict("records"), verdict=summary.verdict,
        errors=TEST_ERRORS, labels=LABELS, image="data:image/png;base64,"
        + base64.b64encode(png).decode(), by_strain=None if by_strain is None else
        "data:image/png;base64," + base64.b64encode(figures["by_strain"]).decode(),
        failures=failures, source=source,
        seeds=[int(s) for s in ds["seed"].values], settings=dict(zip(
            map(str, ds["variant"].values), map(str, ds["settings"].values), strict=True)),
        goal=100 * summary.accuracy_goal, speedup_goal=summary.speedup_goal,
        interval_z=INTERVAL_Z,
        tests=summary.tests, test_names=[TEST_NAMES[t] for t in summary.tests])
    return Report(html=html, figures=figures), markdown
