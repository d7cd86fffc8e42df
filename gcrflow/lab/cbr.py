"""Stage 4: the California bearing ratio test (``docs/method.md``; ASTM D1883;
``docs/cli.md``, ``gcrflow cbr``).

:func:`cbr` (config + sample prepared with ``sample.geometry=cbr`` in, series + saved states
out):

1. The sample's box becomes the rigid mould (bottom and side walls, the sides extended
   ``cbr.wall_extension`` of the height above the surface), with friction
   ``cbr.wall_friction``. On the surface: a rigid piston ``cbr.piston_width`` wide at the
   centre (its face plus two vertical sides, so that no disk climbs over it) and, on both sides
   of it, a rigid surcharge plate servo-held at ``cbr.surcharge`` (a dead weight that follows
   the heave; PFC servo with gain alpha / (k_w dt)).
2. Seating: the piston face is servo-held at the surcharge pressure too, until the piston and
   both plates are within ``cbr.seating_tolerance`` of it.
3. Penetration: the piston moves down at the constant speed ``cbr.speed`` (or, when null, the
   speed whose shear rate speed / piston_width gives the target inertial number
   ``cbr.inertial_number`` at ``cbr.reference_pressure``) to ``cbr.max_penetration``, with the
   damping ``cbr.local_damping`` and ``cbr.damping_ratio``: the local damping of absolute
   velocities drags on the soil the piston drives (no homogeneous flow to refer it to, as the
   biaxial test does), a resistance proportional to the speed that was read as bearing
   (measured in docs/cli.md), so the default damps the contacts instead.

:func:`cbr_values` turns the pressure-penetration curve into CBR at 2.54 mm and 5.08 mm (against
6.9 MPa and 10.3 MPa) with the ASTM origin correction of a curve that starts concave upward.
Forces are per metre of thickness, so the piston pressure is the piston force over its width.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, replace

import numpy as np
import xarray as xr

from gcrflow.engine import Walls
from gcrflow.io.checkpoint import Checkpoint
from gcrflow.io.stage import StageOutput
from gcrflow.lab.loading import (
    MESO_META,
    LabError,
    LoadingState,
    LoadingTest,
    chunk_skin,
    inertial_number,
    meso_row,
    next_dt,
    prepared_scene,
    quasi_static_rate,
    resume_loading,
    run_loading,
    series_dataset,
    servo_integrate,
    servo_wall,
    specimen_box,
    state_dataset,
    test_material,
    wall_normal_forces,
)

__all__ = ["CBR_ATTRS", "CBR_SERIES", "CBRTest", "CBRValues", "cbr", "cbr_values"]

#: the standard pressures of crushed stone at 2.54 mm and 5.08 mm (ASTM D1883), Pa
STANDARD_PRESSURE = {0.00254: 6.9e6, 0.00508: 10.3e6}

#: the seating's servo speed cap is cbr.servo_vmax_factor times the piston speed of this
#: inertial number at this pressure (the former default piston speed, 0.843 m/s on the default
#: mould), whatever the penetration speed: the seating's rate is not what the test measures,
#: and at the slow quasi-static speed a tiny mould did not seat in cbr.seating_max_chunks
SEATING_INERTIAL_NUMBER, SEATING_PRESSURE = 1e-3, 6.9e6

#: rows of piston pressure whose mean sets the next chunk's speed (``cbr.speed_rule``
#: ``pressure``): 10 chunks average out the pressure's chunk-to-chunk fluctuation
SPEED_PRESSURE_ROWS = 10

BOTTOM, RIGHT, PISTON, LEFT, PISTON_LEFT, PISTON_RIGHT, PLATE_LEFT, PLATE_RIGHT = range(8)
PISTON_SIDES = (PISTON_LEFT, PISTON_RIGHT)
PISTON_WALLS = (PISTON, *PISTON_SIDES)
PLATES = (PLATE_LEFT, PLATE_RIGHT)

CBR_SERIES: dict[str, tuple[str, str]] = {
    "penetration": ("m", "piston penetration since seating"),
    "piston_pressure": ("Pa", "piston force over the piston width"),
    "piston_force": ("N m-1", "vertical force of the particles on the piston (face and sides), "
                              "per metre of thickness"),
    "inertial_number": ("1", "achieved inertial number (speed / piston_width) d sqrt(rho / p), "
                             "p the piston pressure"),
    "surcharge_pressure": ("Pa", "mean pressure on the two surcharge plates"),
    "surcharge_heave": ("m", "mean upward displacement of the surcharge plates since seating"),
    "piston_speed": ("m s-1", "piston speed of the chunk that ended at this row (row 0: the "
                               "speed the penetration starts at)"),
    **MESO_META,
    "time": ("s", "simulated time since seating"),
    "engine_step": ("1", "engine step count of the state"),
}

CBR_ATTRS: dict[str, str] = {
    "cbr_2_54": "percent", "cbr_5_08": "percent", "cbr": "percent", "origin_correction": "m",
    "pressure_2_54": "Pa", "pressure_5_08": "Pa", "piston_speed": "m s-1",
    "max_piston_speed": "m s-1",
    "piston_width": "m", "surcharge": "Pa", "target_inertial_number": "1",
    "mean_inertial_number": "1", "max_inertial_number": "1", "max_penetration": "m",
    "mould_width": "m", "specimen_height": "m", "particles": "1", "seating_chunks": "1",
    "wall_friction": "1", "mean_diameter": "m",
}


# --------------------------------------------------------------------------------------------
# the CBR arithmetic
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CBRValues:
    """CBR (percent) at 2.54 and 5.08 mm after the origin correction, the reported one (the
    larger), the correction (m) and the corrected pressures (Pa); NaN where the curve stops
    short of the penetration."""

    cbr_2_54: float
    cbr_5_08: float
    cbr: float
    origin_correction: float
    pressure_2_54: float
    pressure_5_08: float


def origin_correction(penetration: np.ndarray, pressure: np.ndarray, window: float,
                      search: float = 0.00254) -> float:
    """ASTM D1883 origin correction (m): where the curve starts concave upward, the
    penetration at which the tangent at the inflection point (the steepest slope, averaged
    over ``window``, looked for in the first ``search`` of penetration) meets zero pressure;
    0 when the steepest slope is at the start (no concave-upward toe)."""
    x = np.asarray(penetration, np.float64)
    p = np.asarray(pressure, np.float64)
    if x.size < 3 or x[-1] <= window:
        return 0.0
    h = window / 20.0
    centres = np.arange(0.5 * window, min(search, x[-1] - 0.5 * window) + 0.5 * h, h)
    if centres.size < 2:
        return 0.0
    slope = (np.interp(centres + 0.5 * window, x, p)
             - np.interp(centres - 0.5 * window, x, p)) / window
    k = int(np.argmax(slope))
    if k == 0 or not slope[k] > 0:
        return 0.0
    xi = centres[k]
    return max(0.0, float(xi - np.interp(xi, x, p) / slope[k]))


def mean_pressure(penetration: np.ndarray, pressure: np.ndarray, at: float,
                  width: float) -> float:
    """Mean of the piecewise-linear curve over [at - width / 2, at + width / 2] (its value at
    ``at`` when ``width`` is 0); NaN where the window leaves the curve. A DEM curve is a
    sawtooth of force-chain build-ups and collapses: one point of it is one draw of that
    noise, the window mean is the bearing pressure at that penetration."""
    x, p = penetration, pressure
    a, b = at - 0.5 * width, at + 0.5 * width
    if a < x[0] or b > x[-1]:
        return math.nan
    if width == 0:
        return float(np.interp(at, x, p))
    inside = x[(x > a) & (x < b)]
    grid = np.concatenate(([a], inside, [b]))
    values = np.interp(grid, x, p)
    return float(np.sum(0.5 * (values[1:] + values[:-1]) * np.diff(grid)) / width)


def cbr_values(penetration, pressure, window: float = 0.0005,
               reading_window: float = 0.0) -> CBRValues:
    """CBR of a pressure-penetration curve (m, Pa; penetration increasing): the corrected
    pressure at 2.54 mm (5.08 mm) is the pressure at 2.54 mm (5.08 mm) plus the origin
    correction (its mean over ``reading_window`` centred there, :func:`mean_pressure`), over
    6.9 MPa (10.3 MPa), times 100; the reported CBR is the larger."""
    x = np.asarray(penetration, np.float64)
    p = np.asarray(pressure, np.float64)
    if x.shape != p.shape or x.ndim != 1 or x.size < 2:
        raise ValueError(f"penetration and pressure must be 1-D of one length >= 2, got "
                         f"{x.shape} and {p.shape}")
    if np.any(np.diff(x) <= 0):
        raise ValueError("penetration must be strictly increasing")
    if not reading_window >= 0:
        raise ValueError(f"reading_window must be >= 0, got {reading_window!r}")
    shift = origin_correction(x, p, window)
    out = {}
    for depth, standard in STANDARD_PRESSURE.items():
        out[depth] = mean_pressure(x, p, depth + shift, reading_window)
        out[depth, "cbr"] = 100.0 * out[depth] / standard
    values = [v for v in (out[0.00254, "cbr"], out[0.00508, "cbr"]) if not math.isnan(v)]
    return CBRValues(cbr_2_54=out[0.00254, "cbr"], cbr_5_08=out[0.00508, "cbr"],
                     cbr=max(values) if values else math.nan, origin_correction=shift,
                     pressure_2_54=out[0.00254], pressure_5_08=out[0.00508])


# --------------------------------------------------------------------------------------------
# the test
# --------------------------------------------------------------------------------------------


def _walls(xl: float, xr: float, yb: float, yt: float, half: float, up: float,
           ext: float) -> Walls:
    """Mould (bottom, sides), piston (face, sides) and surcharge plates, normals towards the
    sample; ``half`` the piston half-width, ``up`` the height of the sides above the surface."""
    xc = 0.5 * (xl + xr)
    return Walls.from_segments([
        (xl - ext, yb, xr + ext, yb),  # mould bottom, normal +y
        (xr, yb - ext, xr, yt + up),  # mould right, normal -x
        (xc + half, yt, xc - half, yt),  # piston face, normal -y
        (xl, yt + up, xl, yb - ext),  # mould left, normal +x
        (xc - half, yt, xc - half, yt + up),  # piston left side, normal -x
        (xc + half, yt + up, xc + half, yt),  # piston right side, normal +x
        (xc - half, yt, xl - ext, yt),  # left surcharge plate, normal -y
        (xr + ext, yt, xc + half, yt),  # right surcharge plate, normal -y
    ])


class CBRTest(LoadingTest):
    """Seating under the surcharge, then the piston at constant speed."""

    name = "cbr"

    def __init__(self, config: dict, scene, xl: float, xr: float, speed: float,
                 seating_speed: float):
        c = config["cbr"]
        #: the speed follows the pressure met (the quasi-static rate of cbr.inertial_number
        #: at the recent piston pressure, never below cbr.reference_pressure's)
        self.follow = c["speed"] is None and c["speed_rule"] == "pressure"
        self.target_inertial = float(c["inertial_number"])
        self.reference_pressure = float(c["reference_pressure"])
        self.vmax_factor = float(c["servo_vmax_factor"])
        self.surcharge = float(c["surcharge"])
        self.width = float(c["piston_width"])
        self.max_penetration = float(c["max_penetration"])
        self.tolerance = float(c["seating_tolerance"])
        self.max_seating = int(c["seating_max_chunks"])
        self.alpha = float(c["servo_alpha"])
        self.integral = float(c["servo_integral"])
        self.chunk_steps = int(c["chunk_steps"])
        self.dt_factor = float(c["dt_factor"])
        self.skin = chunk_skin(c, scene)
        self.max_chunks = int(c["max_chunks"])
        self.log_interval = float(c["log_interval"])
        self.save = list(c["save_states"])
        self.speed = speed
        self.seating_vmax = self.vmax_factor * seating_speed
        m = self.seating_material = scene.material
        local, viscous = c["local_damping"], c["damping_ratio"]
        self.penetration_material = replace(
            m, local_damping=m.local_damping if local is None else float(local),
            damping_ratio=m.damping_ratio if viscous is None else float(viscous))
        self.diameter = 2.0 * float(np.mean(scene.radius))
        self.density = scene.material.density
        self.plate_length = 0.5 * (xr - xl - self.width)

    def control(self, state: LoadingState) -> None:
        walls = state.scene.walls
        state.scene.material = (self.seating_material if state.phase == "seat"
                                else self.penetration_material)
        dt = next_dt(state, self.dt_factor)
        speed = self.piston_speed(state)
        state.marks["piston_speed"] = speed
        vmax = self.seating_vmax if state.phase == "seat" else self.vmax_factor * speed
        for w in PLATES:
            servo_wall(state, w, self.surcharge * self.plate_length, dt=dt, alpha=self.alpha,
                       vmax=vmax)
        if state.phase == "seat":
            # the servo drives the face; a disk at a corner of the piston also presses on the
            # lower end of a side, and the seating (like the curve) is on the whole piston's
            # force: the face takes what the sides do not (a 23-disk mould held the face at
            # the surcharge with 2 x the surcharge on the piston for 2,000 chunks)
            sides = 0.0 if state.result is None else float(
                sum(state.result.wall_force[w, 1] for w in PISTON_SIDES))
            servo_wall(state, PISTON, max(self.surcharge * self.width - sides, 0.0), dt=dt,
                       alpha=self.alpha, vmax=vmax)
        else:
            for w in PISTON_WALLS:
                walls.servo[w] = 0
                walls.vel[w] = (0.0, -speed)

    def piston_speed(self, state: LoadingState) -> float:
        """The penetration speed of the next chunk: ``self.speed``, or with the pressure
        rule the quasi-static speed at the mean piston pressure of the last
        :data:`SPEED_PRESSURE_ROWS` rows (at least the reference pressure)."""
        if not self.follow:
            return self.speed
        recent = state.series.get("piston_pressure", [])[-SPEED_PRESSURE_ROWS:]
        pressure = max(self.reference_pressure, float(np.mean(recent)) if recent else 0.0)
        return self.width * quasi_static_rate(self.target_inertial, self.diameter,
                                              self.density, pressure)

    def _piston_force(self, result) -> float:
        return float(sum(result.wall_force[w, 1] for w in PISTON_WALLS))

    def update(self, state: LoadingState, result) -> dict[str, float] | None:
        servo_integrate(state, result, self.integral)
        walls = result.scene.walls
        force = wall_normal_forces(result)
        key = f"servo_bias_{PISTON}"
        if state.phase == "seat" and force[PISTON] <= 0 and state.marks.get(key, 0.0) < 0:
            # a face out of contact must come down again: an integral term wound down to
            # -target (the face pressed harder than its target while it rose) left it a
            # commanded force of 0, hanging still above the sample at 0 pressure, and the
            # errors of a face out of contact are not integrated, so nothing undid it
            state.marks[key] = 0.0
        plates = [force[w] / self.plate_length for w in PLATES]
        piston = self._piston_force(result) / self.width
        if state.phase == "seat":
            face_y = walls.p0[PISTON, 1]
            for w in PISTON_SIDES:  # the sides follow the servo-held face
                shift = face_y - min(walls.p0[w, 1], walls.p1[w, 1])
                walls.p0[w, 1] += shift
                walls.p1[w, 1] += shift
                walls.vel[w] = walls.vel[PISTON]
            pressures = [*plates, piston]
            seated = self.surcharge == 0 or all(
                abs(p / self.surcharge - 1.0) <= self.tolerance for p in pressures)
            if not seated:
                if state.chunks >= self.max_seating:
                    raise LabError(
                        f"cbr.seating_max_chunks = {self.max_seating} reached: pressures on "
                        f"the plates and the piston {', '.join(f'{p:.4g}' for p in pressures)} "
                        f"Pa, target cbr.surcharge = {self.surcharge:g} Pa")
                return None
            state.marks.update(face0=float(face_y), t0=result.scene.time,
                               plate0=float(np.mean([walls.p0[w, 1] for w in PLATES])),
                               seating_chunks=state.chunks)
            state.phase, state.phase_chunk = "penetrate", state.chunks
            state.saved["start"] = (0, result)
        m = state.marks
        speed = m["piston_speed"]  # of the chunk just run (row 0: the one penetration starts at)
        penetration = m["face0"] - float(walls.p0[PISTON, 1])
        row = {
            "penetration": penetration, "piston_pressure": piston,
            "piston_force": piston * self.width,
            "inertial_number": inertial_number(speed / self.width, self.diameter,
                                               self.density, piston),
            "surcharge_pressure": float(np.mean(plates)),
            "surcharge_heave": float(np.mean([walls.p0[w, 1] for w in PLATES])) - m["plate0"],
            "piston_speed": speed,
            **meso_row(result),
            "time": result.scene.time - m["t0"], "engine_step": float(result.scene.step),
        }
        index = state.rows
        for s in self.save:
            if isinstance(s, str):
                continue
            name = f"{1000 * float(s):g}mm"
            if name not in state.saved and penetration >= float(s) - 1e-12:
                state.saved[name] = (index, result)
        if penetration >= self.max_penetration:
            state.done = True
            state.saved["end"] = (index, result)
        return row

    def progress(self, state: LoadingState) -> str:
        if state.phase == "seat" or not state.rows:
            return f"seating under {self.surcharge:.4g} Pa, chunk {state.chunks}"
        s = state.series
        return (f"penetration {1000 * s['penetration'][-1]:.3f} mm / "
                f"{1000 * self.max_penetration:g} mm, piston pressure "
                f"{s['piston_pressure'][-1]:.4g} Pa")


def cbr(config: dict, sample: xr.Dataset, *, command: str | None = None,
        sources=(), checkpoint=None) -> StageOutput:
    """The CBR test of the prepared ``sample`` (``sample.geometry=cbr``) under ``config``:
    the pressure-penetration series (dimension ``step``) with the CBR attributes, and the saved
    states (``state_start``, ``state_2.54mm``, ``state_5.08mm``, ``state_end``)."""
    from gcrflow.io.provenance import provenance_attrs

    started = time.perf_counter()
    source = str(sources[0]) if sources else "sample"
    scene = prepared_scene(sample, source, "cbr")
    c = config["cbr"]
    xl, xr, yb, yt = specimen_box(scene)
    width, height = xr - xl, yt - yb
    piston = float(c["piston_width"])
    if piston >= width:
        raise LabError(f"cbr.piston_width = {piston:g} m: not narrower than the mould of "
                       f"{source} ({width:.4g} m wide)")
    d_max = 2.0 * float(scene.radius.max())
    limit = height - 2.0 * d_max
    if float(c["max_penetration"]) >= limit:
        raise LabError(f"cbr.max_penetration = {c['max_penetration']:g} m: beyond the sample of "
                       f"{source} ({height:.4g} m high: the piston must stay 2 largest "
                       f"diameters, {2 * d_max:.3g} m, above the mould bottom, so at most "
                       f"{limit:.4g} m)")
    up = float(c["wall_extension"]) * height
    scene.walls = _walls(xl, xr, yb, yt, 0.5 * piston, up, 0.05 * width)
    margin = up + 0.1 * width
    scene.box = (xl - margin, xr + margin, yb - margin, yt + 2.0 * margin)
    wall_friction = c["wall_friction"]
    scene.material = test_material(config, wall_friction, sample=scene.material)
    scene.vel[:] = 0.0
    scene.omega[:] = 0.0
    target = float(c["inertial_number"])
    diameter = 2.0 * float(np.mean(scene.radius))
    if c["speed"] is None:
        speed = piston * quasi_static_rate(target, diameter, scene.material.density,
                                           float(c["reference_pressure"]))
    else:
        speed = float(c["speed"])
    seating = piston * quasi_static_rate(SEATING_INERTIAL_NUMBER, diameter,
                                         scene.material.density, SEATING_PRESSURE)
    test = CBRTest(config, scene, xl, xr, speed, seating)
    state = LoadingState(scene=scene, phase="seat")
    ckpt = Checkpoint.for_stage("cbr", config, sources, path=checkpoint)
    resumed = resume_loading(state, ckpt)
    run_loading(state, test, ckpt)

    s = {k: np.asarray(v) for k, v in state.series.items()}
    values = cbr_values(s["penetration"], s["piston_pressure"], float(c["slope_window"]),
                        float(c["reading_window"]))
    inertial = s["inertial_number"][1:]
    mean_speed = float(np.mean(s["piston_speed"][1:])) if test.follow else speed
    attrs = {
        "cbr_2_54": values.cbr_2_54, "cbr_5_08": values.cbr_5_08, "cbr": values.cbr,
        "origin_correction": values.origin_correction, "pressure_2_54": values.pressure_2_54,
        "pressure_5_08": values.pressure_5_08, "piston_speed": speed, "piston_width": piston,
        "surcharge": test.surcharge, "target_inertial_number": target,
        # at the mean pressure: a row where the piston just lost its contacts has I -> inf
        "mean_inertial_number": inertial_number(mean_speed / piston,
                                                diameter, scene.material.density,
                                                float(np.mean(s["piston_pressure"][1:])))
        if inertial.size else math.nan,
        "max_piston_speed": float(np.max(s["piston_speed"])),
        "max_inertial_number": float(np.nanmax(inertial)) if inertial.size else math.nan,
        "max_penetration": test.max_penetration, "mould_width": width,
        "specimen_height": height, "particles": np.int64(scene.count),
        "seating_chunks": np.int64(state.marks["seating_chunks"]),
        "wall_friction": scene.material.wall_friction, "mean_diameter": diameter,
        "attribute_units": json.dumps(CBR_ATTRS, sort_keys=True),
    }
    ds = series_dataset(state.series, CBR_SERIES, attrs)
    prov = provenance_attrs(
        command or "gcrflow.lab.cbr.cbr(config, sample)", config,
        int(sample.attrs.get("seed", config["seed"])), list(sources),
        # a resumed test counts the wall time of the runs before the checkpoint too
        ckpt.wall_time_s if resumed else time.perf_counter() - started, state.steps,
        title=f"gcrflow cbr: CBR = {values.cbr:.3g} %",
        summary=f"CBR test of {scene.count} disks in a {width:g} m x {height:g} m mould: piston "
                f"{piston:g} m wide at {speed:.4g} m/s to {test.max_penetration:g} m under a "
                f"{test.surcharge:g} Pa surcharge (method.md stage 4, ASTM D1883).")
    ds.attrs.update(prov)
    extras = {}
    wanted = {f"{1000 * float(s):g}mm" if not isinstance(s, str) else s for s in test.save}
    for name, (index, result) in state.saved.items():
        if name not in wanted:
            continue
        row = {k: state.series[k][index] for k in state.series}
        sds = state_dataset(result, {**row, "state": name, "series_index": np.int64(index),
                                     "piston_width": piston})
        sds.attrs.update({**prov, "title": f"gcrflow cbr: {name} (penetration "
                          f"{1000 * row['penetration']:.3f} mm)"})
        extras[f"state_{name}"] = sds
    return StageOutput(ds, extras)
