"""Structure-of-arrays state of a 2D DEM scene.

A :class:`Scene` is plain numpy arrays plus scalar parameters; it is what the kernels advance,
what :mod:`gcrflow.io` reads and writes (``docs/scene.md``) and what the stages
pass around. Disks have unit thickness: mass = density * pi * r^2, inertia = m r^2 / 2.
"""

from __future__ import annotations

import copy
import hashlib
from dataclasses import dataclass, field, fields

import numpy as np


@dataclass
class Material:
    """Contact and body parameters (SI units, per metre of thickness)."""

    kn: float
    ks: float
    friction: float
    density: float = 2650.0
    wall_friction: float = 0.0
    rolling_friction: float = 0.0
    #: rolling spring stiffness factor: kr = rolling_stiffness * ks * r_eff^2 (Iwashita-Oda)
    rolling_stiffness: float = 1.0
    damping_ratio: float = 0.0
    local_damping: float = 0.0
    gravity_x: float = 0.0
    gravity_y: float = 0.0
    bond_kn: float = 0.0
    bond_ks: float = 0.0
    bond_tensile_strength: float = 0.0
    bond_shear_strength: float = 0.0

    def validate(self) -> None:
        for name in ("kn", "density"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite positive number, got {value!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value!r}")
        for name in (
            "ks", "friction", "wall_friction", "rolling_friction", "rolling_stiffness",
            "local_damping", "bond_kn", "bond_ks", "bond_tensile_strength",
            "bond_shear_strength",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 <= self.damping_ratio < 1:
            raise ValueError(f"damping_ratio must be in [0, 1), got {self.damping_ratio!r}")
        if not 0 <= self.local_damping < 1:
            raise ValueError(f"local_damping must be in [0, 1), got {self.local_damping!r}")


@dataclass
class Walls:
    """Rigid wall segments. Particles interact with the side the normal points to
    (the direction (x1 - x0, y1 - y0) rotated by +90 degrees).

    ``servo`` = 1 makes the engine drive the wall along its normal to hold
    ``servo_force`` (N per metre of thickness, compressive), with speed
    ``servo_gain * (servo_force - measured)`` capped at ``servo_vmax``.
    """

    p0: np.ndarray  # (W, 2)
    p1: np.ndarray  # (W, 2)
    vel: np.ndarray  # (W, 2)
    servo: np.ndarray  # (W,) int8
    servo_force: np.ndarray  # (W,)
    servo_gain: np.ndarray  # (W,) m/s per N
    servo_vmax: np.ndarray  # (W,) m/s

    @classmethod
    def from_segments(cls, segments, velocities=None) -> Walls:
        seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        n = seg.shape[0]
        if velocities is None:
            vel = np.zeros((n, 2))
        else:
            vel = np.asarray(velocities, float).reshape(n, 2)
        return cls(
            p0=np.ascontiguousarray(seg[:, 0:2]),
            p1=np.ascontiguousarray(seg[:, 2:4]),
            vel=vel.copy(),
            servo=np.zeros(n, np.int8),
            servo_force=np.zeros(n),
            servo_gain=np.zeros(n),
            servo_vmax=np.zeros(n),
        )

    @classmethod
    def empty(cls) -> Walls:
        return cls.from_segments(np.zeros((0, 4)))

    @property
    def count(self) -> int:
        return self.p0.shape[0]

    @property
    def normals(self) -> np.ndarray:
        d = self.p1 - self.p0
        length = np.hypot(d[:, 0], d[:, 1])
        return np.stack([-d[:, 1], d[:, 0]], axis=1) / length[:, None]


@dataclass
class Bonds:
    """Breakable contact bonds between disk pairs (PFC "contact bond" style).

    A bond carries tension and compression with ``bond_kn`` about its rest distance ``rest``
    and shear with ``bond_ks``; it breaks in tension (mode 1) when the tensile force exceeds
    ``bond_tensile_strength`` or in shear (mode 2) when the shear force exceeds
    ``bond_shear_strength``, recording where and when.
    """

    i: np.ndarray  # (B,) int32
    j: np.ndarray  # (B,) int32
    rest: np.ndarray  # (B,) rest distance of the centres (m)
    shear: np.ndarray  # (B, 2) shear displacement history (m)
    broken: np.ndarray  # (B,) int8: 0 intact, 1 tension, 2 shear
    break_step: np.ndarray  # (B,) int64, -1 while intact
    break_x: np.ndarray  # (B,)
    break_y: np.ndarray  # (B,)

    @classmethod
    def between(cls, i, j, rest) -> Bonds:
        i = np.asarray(i, np.int32)
        n = i.shape[0]
        return cls(
            i=i.copy(),
            j=np.asarray(j, np.int32).copy(),
            rest=np.asarray(rest, np.float64).copy(),
            shear=np.zeros((n, 2)),
            broken=np.zeros(n, np.int8),
            break_step=np.full(n, -1, np.int64),
            break_x=np.full(n, np.nan),
            break_y=np.full(n, np.nan),
        )

    @classmethod
    def empty(cls) -> Bonds:
        return cls.between(np.zeros(0), np.zeros(0), np.zeros(0))

    @property
    def count(self) -> int:
        return self.i.shape[0]


@dataclass
class ContactHistory:
    """History carried by touching pairs between runs: shear displacement and rolling moment.

    Pair contacts have ``j >= 0``; wall contacts store ``j = -1 - wall``.
    """

    i: np.ndarray  # (C,) int32
    j: np.ndarray  # (C,) int32
    shear: np.ndarray  # (C, 2)
    rolling: np.ndarray  # (C,)

    @classmethod
    def empty(cls) -> ContactHistory:
        return cls(np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros((0, 2)), np.zeros(0))


@dataclass
class RestartState:
    """What a run leaves besides the scene so that the next run continues it exactly.

    ``run(scene, a)`` then ``run(result.scene, b)`` is bit-identical to ``run(scene, a + b)``
    (same thread count) only if the second run starts from the first one's own loop state:
    velocity Verlet's first half-kick needs the *last step's* net force and torque (computed
    with the half-step velocities, after gravity and local damping; recomputing them at the
    full-step velocities changes every dashpot and damping term), and rigid clumps need their
    integrated centre, velocity, angle, mass properties and body-frame member offsets
    (recomputing them from the member disks rounds differently). ``fingerprint`` is
    :func:`state_fingerprint` of the scene this belongs to: if anything in the scene changed
    since (radii grown, friction lowered, velocities zeroed), the state is stale and ignored.
    """

    fingerprint: str
    #: net force (N, 2) and torque (N,) of the last velocity-Verlet step, None after leapfrog
    force: np.ndarray | None = None
    torque: np.ndarray | None = None
    #: clump state, all None without clumps: centre of mass (M, 2), velocity (M, 2), angular
    #: velocity, rotation angle since the offsets were taken, mass, inertia (M,), body-frame
    #: member offsets (N, 2; zero for free disks), net force (M, 2) and torque (M,)
    clump_com: np.ndarray | None = None
    clump_vel: np.ndarray | None = None
    clump_omega: np.ndarray | None = None
    clump_angle: np.ndarray | None = None
    clump_mass: np.ndarray | None = None
    clump_inertia: np.ndarray | None = None
    clump_offset: np.ndarray | None = None
    clump_force: np.ndarray | None = None
    clump_torque: np.ndarray | None = None
    #: the particle order the run worked in when it ended (``reorder``): its particle k was
    #: this scene's particle order[k]; the next run continues in it (None: it sorts afresh)
    order: np.ndarray | None = None
    #: the loop arrays the run ended with (``simulation``'s continuation), for the next run
    #: of this scene to go on in without preparing it again; never saved, used once
    continuation: object | None = field(default=None, repr=False, compare=False)

    def valid_for(self, scene: Scene) -> bool:
        """Whether this state belongs to ``scene`` as it is now (nothing changed since)."""
        n, m = scene.count, scene.clump_count
        shapes = {"force": (n, 2), "torque": (n,), "clump_com": (m, 2), "clump_vel": (m, 2),
                  "clump_omega": (m,), "clump_angle": (m,), "clump_mass": (m,),
                  "clump_inertia": (m,), "clump_offset": (n, 2), "clump_force": (m, 2),
                  "clump_torque": (m,)}
        for name, shape in shapes.items():
            value = getattr(self, name)
            if value is not None and np.shape(value) != shape:
                return False
        if (self.force is None) != (self.torque is None):
            return False
        if self.order is not None and not _is_permutation(self.order, n):
            return False
        clump_state = [getattr(self, k) for k in shapes if k.startswith("clump_")
                       and k not in ("clump_force", "clump_torque")]
        if m and any(v is None for v in clump_state):
            return False
        if m and self.force is not None and (self.clump_force is None
                                             or self.clump_torque is None):
            return False
        return self.fingerprint == state_fingerprint(scene)


def _is_permutation(order, n: int) -> bool:
    """Whether ``order`` holds each of 0 .. n - 1 exactly once."""
    order = np.asarray(order)
    if order.shape != (n,) or not np.issubdtype(order.dtype, np.integer):
        return False
    return n == 0 or (order.min() >= 0 and order.max() < n
                      and bool(np.all(np.bincount(order, minlength=n) == 1)))


def state_fingerprint(scene: Scene) -> str:
    """Hash of the state ``scene`` is in (every array's bits, the material, box,
    periodicity; not ``time``, ``step`` or ``restart``, and not the walls' controls).

    A wall's velocity and servo settings (target force, gain, speed cap) are what the next
    run is told to do, not the state it starts from: a test that re-targets its walls
    between two runs keeps the restart state, so the runs continue one trajectory with a
    control that changes at the step between them."""
    h = hashlib.blake2b(digest_size=16)

    def add(a, dtype) -> None:
        a = np.ascontiguousarray(a, dtype=dtype)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())

    f8, i4, i1, i8 = np.float64, np.int32, np.int8, np.int64
    for a, dt in ((scene.pos, f8), (scene.vel, f8), (scene.omega, f8), (scene.radius, f8),
                  (scene.clump, i4), (scene.fixed, i1)):
        add(a, dt)
    add([getattr(scene.material, f.name) for f in fields(scene.material)], f8)
    add(list(scene.box), f8)
    add(list(scene.periodic), i1)
    w, b, c = scene.walls, scene.bonds, scene.history
    for a, dt in ((w.p0, f8), (w.p1, f8), (b.i, i4), (b.j, i4), (b.rest, f8),
                  (b.shear, f8), (b.broken, i1), (b.break_step, i8), (b.break_x, f8),
                  (b.break_y, f8), (c.i, i4), (c.j, i4), (c.shear, f8), (c.rolling, f8)):
        add(a, dt)
    return h.hexdigest()


@dataclass
class Scene:
    """Everything the engine needs to advance a 2D DEM system."""

    pos: np.ndarray  # (N, 2)
    vel: np.ndarray  # (N, 2)
    omega: np.ndarray  # (N,)
    radius: np.ndarray  # (N,)
    clump: np.ndarray  # (N,) int32, -1 for a free disk
    fixed: np.ndarray  # (N,) int8
    material: Material
    box: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax
    periodic: tuple[bool, bool] = (False, False)
    walls: Walls = field(default_factory=Walls.empty)
    bonds: Bonds = field(default_factory=Bonds.empty)
    history: ContactHistory = field(default_factory=ContactHistory.empty)
    time: float = 0.0
    step: int = 0
    #: the loop state of the run that produced this scene (see :class:`RestartState`)
    restart: RestartState | None = None

    @classmethod
    def from_arrays(
        cls,
        x,
        y,
        radius,
        material: Material,
        box,
        *,
        vx=None,
        vy=None,
        omega=None,
        clump=None,
        fixed=None,
        periodic=(False, False),
        walls: Walls | None = None,
        bonds: Bonds | None = None,
    ) -> Scene:
        """Build a scene from plain arrays; missing velocities are zero, disks are free."""
        x = np.asarray(x, np.float64).ravel()
        n = x.shape[0]

        def col(a, dtype, default):
            return np.full(n, default, dtype) if a is None else np.asarray(a, dtype).ravel().copy()

        scene = cls(
            pos=np.ascontiguousarray(np.stack([x, np.asarray(y, np.float64).ravel()], 1)),
            vel=np.ascontiguousarray(
                np.stack([col(vx, np.float64, 0.0), col(vy, np.float64, 0.0)], 1)
            ),
            omega=col(omega, np.float64, 0.0),
            radius=col(radius, np.float64, 0.0),
            clump=col(clump, np.int32, -1),
            fixed=col(fixed, np.int8, 0),
            material=material,
            box=tuple(float(v) for v in box),
            periodic=(bool(periodic[0]), bool(periodic[1])),
            walls=walls if walls is not None else Walls.empty(),
            bonds=bonds if bonds is not None else Bonds.empty(),
        )
        scene.validate()
        return scene

    @property
    def count(self) -> int:
        return self.pos.shape[0]

    @property
    def clump_count(self) -> int:
        return int(self.clump.max()) + 1 if self.count and self.clump.max() >= 0 else 0

    @property
    def area(self) -> float:
        xmin, xmax, ymin, ymax = self.box
        return (xmax - xmin) * (ymax - ymin)

    def copy(self) -> Scene:
        return copy.deepcopy(self)

    def validate(self) -> None:
        """Raise ValueError naming the first inconsistent value."""
        n = self.count
        for name, shape in (
            ("pos", (n, 2)), ("vel", (n, 2)), ("omega", (n,)), ("radius", (n,)),
            ("clump", (n,)), ("fixed", (n,)),
        ):
            arr = getattr(self, name)
            if arr.shape != shape:
                raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
        if n == 0:
            raise ValueError("a scene needs at least one particle")
        for name in ("pos", "vel", "omega", "radius"):
            arr = getattr(self, name)
            bad = np.flatnonzero(~np.isfinite(arr.reshape(n, -1)).all(axis=1))
            if bad.size:
                raise ValueError(f"{name} of particle {bad[0]} is not finite: {arr[bad[0]]}")
        bad = np.flatnonzero(self.radius <= 0)
        if bad.size:
            raise ValueError(f"radius of particle {bad[0]} must be > 0, got {self.radius[bad[0]]}")
        xmin, xmax, ymin, ymax = self.box
        if not all(np.isfinite(self.box)) or not (xmax > xmin and ymax > ymin):
            raise ValueError(f"domain box must have xmax > xmin and ymax > ymin, got {self.box}")
        # periodic directions wrap, so only bounded directions must contain the centres
        out_x = (self.pos[:, 0] < xmin) | (self.pos[:, 0] > xmax)
        out_y = (self.pos[:, 1] < ymin) | (self.pos[:, 1] > ymax)
        outside = np.flatnonzero(
            (out_x & (not self.periodic[0])) | (out_y & (not self.periodic[1]))
        )
        if outside.size:
            k = outside[0]
            raise ValueError(
                f"particle {k} at {tuple(self.pos[k])} lies outside the box {self.box}"
            )
        if n and (self.clump.min() < -1):
            raise ValueError(f"clump index must be >= -1, got {self.clump.min()}")
        self.material.validate()
        w = self.walls
        if w.count:
            length = np.hypot(*(w.p1 - w.p0).T)
            bad = np.flatnonzero(~(length > 0))
            if bad.size:
                raise ValueError(f"wall {bad[0]} has zero length")
            for name in ("p0", "p1", "vel"):
                arr = getattr(w, name)
                if not np.isfinite(arr).all():
                    raise ValueError(f"wall {name} is not finite")
        b = self.bonds
        if b.count:
            if b.i.min() < 0 or b.j.max() >= n or b.j.min() < 0 or b.i.max() >= n:
                raise ValueError("bond particle index out of range")
            if np.any(b.i == b.j):
                raise ValueError("a bond joins a particle to itself")
