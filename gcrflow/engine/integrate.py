"""Time integration of free disks and rigid clumps.

Bodies are free disks (integrated per disk) and clumps (member forces and torques reduced to
the clump, the clump integrated, the members placed rigidly). The net force of a body is its
contact force plus gravity, minus PFC local damping ``alpha |F| sign(v)`` per degree of
freedom; with a background flow (velocity gradient L about an origin o) the damping acts on the
fluctuation ``v - L (x - o)`` and ``omega - spin(L)`` instead, so that it does not resist a
homogeneous deformation of the specimen (as Yade's damping in a deforming periodic cell).
``kick`` and ``drift`` compose into velocity Verlet (half kick, drift, force, half kick) or
leapfrog (force, kick, drift), see ``loop.py``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .neighbors import minimum_image


@njit(cache=True, error_model="numpy")
def _damped(f, v, alpha):
    if alpha is None or v == 0.0:
        return f
    return f - alpha * abs(f) * np.sign(v)


@njit(cache=True, error_model="numpy")
def flow_velocity(x, y, flow):
    """Background velocity (vx, vy, spin) at (x, y) of ``flow`` = (Lxx, Lxy, Lyx, Lyy, ox,
    oy); zero without a flow."""
    if flow is None:
        return 0.0, 0.0, 0.0
    dx = x - flow[4]
    dy = y - flow[5]
    return (flow[0] * dx + flow[1] * dy, flow[2] * dx + flow[3] * dy,
            0.5 * (flow[2] - flow[1]))


@njit(cache=True, parallel=True, error_model="numpy")
def finalize_free(vel, omega, force, torque, mass, clump, fixed, gravity, alpha, pos, flow):
    """Net force and torque of free disks: contact + gravity, then local damping (of the
    velocity relative to the background ``flow``, None for none)."""
    n = force.shape[0]
    for i in prange(n):
        if fixed[i] != 0:
            continue
        if clump is not None and clump[i] >= 0:
            continue
        fx = force[i, 0]
        fy = force[i, 1]
        if gravity is not None:
            fx += mass[i] * gravity[0]
            fy += mass[i] * gravity[1]
        ux, uy, spin = flow_velocity(pos[i, 0], pos[i, 1], flow)
        force[i, 0] = _damped(fx, vel[i, 0] - ux, alpha)
        force[i, 1] = _damped(fy, vel[i, 1] - uy, alpha)
        if torque is not None:
            torque[i] = _damped(torque[i], omega[i] - spin, alpha)


@njit(cache=True, parallel=True, error_model="numpy")
def kick_free(vel, omega, force, torque, inv_mass, inv_inertia, clump, h):
    """v += h F/m and w += h T/I for free disks (fixed disks have inv_mass 0)."""
    n = vel.shape[0]
    for i in prange(n):
        if clump is not None and clump[i] >= 0:
            continue
        vel[i, 0] += h * force[i, 0] * inv_mass[i]
        vel[i, 1] += h * force[i, 1] * inv_mass[i]
        if omega is not None:
            omega[i] += h * torque[i] * inv_inertia[i]


@njit(cache=True, parallel=True, error_model="numpy")
def drift_free(pos, vel, inv_mass, clump, dt):
    n = pos.shape[0]
    for i in prange(n):
        if inv_mass[i] == 0.0 or (clump is not None and clump[i] >= 0):
            continue
        pos[i, 0] += dt * vel[i, 0]
        pos[i, 1] += dt * vel[i, 1]


@njit(cache=True, parallel=True, error_model="numpy")
def max_displacement(pos, ref_pos, period):
    """Largest squared travel of any particle since the last neighbour rebuild (minimum
    image: a particle wrapped across a periodic side has not travelled a period)."""
    n = pos.shape[0]
    largest = 0.0
    for i in prange(n):
        dx, dy = minimum_image(pos[i, 0] - ref_pos[i, 0], pos[i, 1] - ref_pos[i, 1], period)
        largest = max(largest, dx * dx + dy * dy)
    return largest


@njit(cache=True, error_model="numpy")
def gravity_power(vel, mass, inv_mass, gravity):
    """Rate of work of gravity on all moving bodies (W per m)."""
    if gravity is None:
        return 0.0
    p = 0.0
    for i in range(vel.shape[0]):
        if inv_mass[i] != 0.0:
            p += mass[i] * (gravity[0] * vel[i, 0] + gravity[1] * vel[i, 1])
    return p


# --- clumps -------------------------------------------------------------------------------


@njit(cache=True, parallel=True, error_model="numpy")
def reduce_clumps(pos, force, torque, cstart, cmembers, com, cforce, ctorque, period):
    """Sum member forces on each clump and their torques about its centre of mass."""
    m = com.shape[0]
    for c in prange(m):
        fx = 0.0
        fy = 0.0
        t = 0.0
        for q in range(cstart[c], cstart[c + 1]):
            i = cmembers[q]
            rx = pos[i, 0] - com[c, 0]
            ry = pos[i, 1] - com[c, 1]
            fx += force[i, 0]
            fy += force[i, 1]
            t += rx * force[i, 1] - ry * force[i, 0]
            if torque is not None:
                t += torque[i]
        cforce[c, 0] = fx
        cforce[c, 1] = fy
        ctorque[c] = t


@njit(cache=True, parallel=True, error_model="numpy")
def finalize_clumps(cvel, comega, cforce, ctorque, cmass, gravity, alpha, com, flow):
    for c in prange(cvel.shape[0]):
        fx = cforce[c, 0]
        fy = cforce[c, 1]
        if gravity is not None:
            fx += cmass[c] * gravity[0]
            fy += cmass[c] * gravity[1]
        ux, uy, spin = flow_velocity(com[c, 0], com[c, 1], flow)
        cforce[c, 0] = _damped(fx, cvel[c, 0] - ux, alpha)
        cforce[c, 1] = _damped(fy, cvel[c, 1] - uy, alpha)
        ctorque[c] = _damped(ctorque[c], comega[c] - spin, alpha)


@njit(cache=True, parallel=True, error_model="numpy")
def kick_clumps(cvel, comega, cforce, ctorque, cinv_mass, cinv_inertia, h):
    for c in prange(cvel.shape[0]):
        cvel[c, 0] += h * cforce[c, 0] * cinv_mass[c]
        cvel[c, 1] += h * cforce[c, 1] * cinv_mass[c]
        comega[c] += h * ctorque[c] * cinv_inertia[c]


@njit(cache=True, parallel=True, error_model="numpy")
def drift_clumps(com, cvel, cangle, comega, dt):
    for c in prange(com.shape[0]):
        com[c, 0] += dt * cvel[c, 0]
        com[c, 1] += dt * cvel[c, 1]
        cangle[c] += dt * comega[c]


@njit(cache=True, parallel=True, error_model="numpy")
def place_members(pos, vel, omega, com, cvel, cangle, comega, cstart, cmembers, offsets):
    """Members follow their clump rigidly: position, then velocity and spin."""
    for c in prange(com.shape[0]):
        cs = np.cos(cangle[c])
        sn = np.sin(cangle[c])
        for q in range(cstart[c], cstart[c + 1]):
            i = cmembers[q]
            pos[i, 0] = com[c, 0] + cs * offsets[i, 0] - sn * offsets[i, 1]
            pos[i, 1] = com[c, 1] + sn * offsets[i, 0] + cs * offsets[i, 1]
    member_velocities(vel, omega, cangle, cvel, comega, cstart, cmembers, offsets)


@njit(cache=True, parallel=True, error_model="numpy")
def member_velocities(vel, omega, cangle, cvel, comega, cstart, cmembers, offsets):
    """Members take their clump's velocity field (positions unchanged)."""
    for c in prange(cvel.shape[0]):
        cs = np.cos(cangle[c])
        sn = np.sin(cangle[c])
        for q in range(cstart[c], cstart[c + 1]):
            i = cmembers[q]
            rx = cs * offsets[i, 0] - sn * offsets[i, 1]
            ry = sn * offsets[i, 0] + cs * offsets[i, 1]
            vel[i, 0] = cvel[c, 0] - comega[c] * ry
            vel[i, 1] = cvel[c, 1] + comega[c] * rx
            if omega is not None:
                omega[i] = comega[c]
