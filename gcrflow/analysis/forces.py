"""Contact-force anisotropies and the stress-force-fabric relation (method.md, stage 5).

Force convention: a contact with unit normal n (from i to j), t = n rotated +90 deg, normal force
``fn`` (positive in compression) and signed tangential force ``ft`` carries the force
``F = fn n + ft t`` exerted by i on j (and -F on i). Reversing a contact's orientation
(i <-> j, n -> -n, t -> -t) leaves ``fn`` and ``ft`` unchanged, so both are axial functions of
the direction, as the Rothenburg-Bathurst (1989) model requires:

    f_n(theta) = f0 [1 + a_n cos 2 (theta - theta_n)]
    f_t(theta) = -f0 a_t sin 2 (theta - theta_t)

with this sign a_t > 0 when the tangential forces add to the deviator along theta_t, so that
``q / p ~ (a + a_n + a_t) / 2`` for coaxial anisotropies. If the engine's ``ft`` is the
tangential component of the force on i instead, pass ``-ft``.

Two estimators:

* ``bins``: mean forces per direction bin, then least squares of the model on the bins.
* ``tensor`` (the one reported by :func:`gcrflow.analysis.analyze_state`): the bin-free
  force tensors of Ouadfel and Rothenburg (2001) in the form of Guo and Zhao (2013), reduced to
  2D. With the fabric a_ij = 4 dev(phi) so that E(n) = (1 + a_ij n_i n_j) / 2 pi,

      F^n_ij = (1/M) sum_c fn n_i n_j / (1 + a_kl n_k n_l)
      F^t_ij = (1/M) sum_c ft t_i n_j / (1 + a_kl n_k n_l)

  estimate (1/2 pi) int f_n n n dtheta and (1/2 pi) int f_t t n dtheta, so f0 = tr F^n,
  a^n_ij = 4 dev(F^n) / f0, a^t_ij = 4 sym(F^t) / f0; a_n, a_t are their norms and theta_n,
  theta_t their major directions. The weighting removes the fabric from the force averages;
  it needs a < 1 (the model density must stay positive; denominators are floored at 1e-6).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .fabric import (
    _axial_deg,
    _bin_index,
    bin_centers,
    deviator_tensor,
    fabric_tensor,
    fourier2_fit,
    tensor_anisotropy,
)

__all__ = [
    "ForceAnisotropy",
    "mean_force_by_bin",
    "force_anisotropy_bins",
    "force_anisotropy_tensor",
    "force_anisotropy",
    "stress_force_fabric_ratio",
]


class ForceAnisotropy(NamedTuple):
    """Rothenburg-Bathurst force coefficients; angles in degrees [0, 180)."""

    f0: float
    a_n: float
    theta_n: float
    a_t: float
    theta_t: float


_NAN_FORCE = ForceAnisotropy(*([float("nan")] * 5))


def mean_force_by_bin(
    nx: np.ndarray, ny: np.ndarray, fn: np.ndarray, ft: np.ndarray, nbins: int = 36
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean normal and tangential force of the contacts in each direction bin.

    Each contact counts in the bin of n and of -n (same fn, ft). Returns
    ``(bin_center_deg, mean_fn, mean_ft)``; empty bins are NaN.
    """
    k = _bin_index(np.arctan2(ny, nx), nbins)
    half = nbins // 2
    count = np.bincount(k, minlength=half).astype(np.float64)
    sum_fn = np.bincount(k, weights=np.asarray(fn, np.float64).ravel(), minlength=half)
    sum_ft = np.bincount(k, weights=np.asarray(ft, np.float64).ravel(), minlength=half)
    with np.errstate(invalid="ignore", divide="ignore"):
        mfn = np.where(count > 0, sum_fn / count, np.nan)
        mft = np.where(count > 0, sum_ft / count, np.nan)
    return bin_centers(nbins), np.concatenate([mfn, mfn]), np.concatenate([mft, mft])


def force_anisotropy_bins(
    bin_center_deg: np.ndarray, mean_fn: np.ndarray, mean_ft: np.ndarray
) -> ForceAnisotropy:
    """Fit the model to binned mean forces by linear least squares (NaN bins skipped).

    ``mean_fn ~ f0 + A cos 2 theta + B sin 2 theta`` gives f0, a_n = |(A, B)| / f0;
    ``mean_ft ~ C cos 2 theta + D sin 2 theta`` (+ a constant, fitted and dropped) gives
    C = f0 a_t sin 2 theta_t, D = -f0 a_t cos 2 theta_t.
    """
    f0, a_cos, b_sin = fourier2_fit(bin_center_deg, mean_fn)
    _, c_cos, d_sin = fourier2_fit(bin_center_deg, mean_ft)
    if not np.isfinite(f0) or f0 == 0:
        return _NAN_FORCE
    theta_n = _axial_deg(0.5 * np.arctan2(b_sin, a_cos))
    theta_t = _axial_deg(0.5 * np.arctan2(c_cos, -d_sin))
    return ForceAnisotropy(
        float(f0),
        float(np.hypot(a_cos, b_sin) / f0),
        float(theta_n),
        float(np.hypot(c_cos, d_sin) / f0),
        float(theta_t),
    )


def force_anisotropy_tensor(
    nx: np.ndarray, ny: np.ndarray, fn: np.ndarray, ft: np.ndarray
) -> ForceAnisotropy:
    """Tensorial (bin-free) estimate of f0, a_n, theta_n, a_t, theta_t (module notes)."""
    nx = np.asarray(nx, np.float64).ravel()
    ny = np.asarray(ny, np.float64).ravel()
    fn = np.asarray(fn, np.float64).ravel()
    ft = np.asarray(ft, np.float64).ravel()
    m = nx.shape[0]
    if m == 0:
        return _NAN_FORCE
    a_ij = 4.0 * deviator_tensor(fabric_tensor(nx, ny))
    denom = 1.0 + a_ij[0, 0] * nx * nx + 2.0 * a_ij[0, 1] * nx * ny + a_ij[1, 1] * ny * ny
    w = 1.0 / np.maximum(denom, 1e-6)
    tx, ty = -ny, nx
    wn = w * fn
    fnt = np.array([[np.sum(wn * nx * nx), np.sum(wn * nx * ny)],
                    [np.sum(wn * ny * nx), np.sum(wn * ny * ny)]]) / m
    wt = w * ft
    ftt = np.array([[np.sum(wt * tx * nx), np.sum(wt * tx * ny)],
                    [np.sum(wt * ty * nx), np.sum(wt * ty * ny)]]) / m
    f0 = float(np.trace(fnt))
    an = tensor_anisotropy(deviator_tensor(fnt), f0)
    at = tensor_anisotropy(deviator_tensor(ftt), f0)
    return ForceAnisotropy(f0, an.a, an.theta, at.a, at.theta)


def force_anisotropy(
    nx: np.ndarray,
    ny: np.ndarray,
    fn: np.ndarray,
    ft: np.ndarray,
    *,
    method: str = "tensor",
    nbins: int = 36,
) -> ForceAnisotropy:
    """Force anisotropies by ``method`` ``"tensor"`` (default, bin-free) or ``"bins"``."""
    if method == "tensor":
        return force_anisotropy_tensor(nx, ny, fn, ft)
    if method == "bins":
        return force_anisotropy_bins(*mean_force_by_bin(nx, ny, fn, ft, nbins))
    raise ValueError(f"method must be 'tensor' or 'bins', got {method!r}")


def stress_force_fabric_ratio(
    a: float,
    a_n: float,
    a_t: float,
    theta_a: float | None = None,
    theta_n: float | None = None,
    theta_t: float | None = None,
    *,
    second_order: bool = False,
) -> float:
    """Stress ratio predicted by the 2D stress-force-fabric relation.

    Returns ``(s1 - s2) / (s1 + s2)``, i.e. q / p with q = (s1 - s2) / 2, p = (s1 + s2) / 2
    (= sin of the mobilised friction angle): ``(a + a_n + a_t) / 2`` for coaxial
    anisotropies. With the three directions (degrees) the anisotropies are added as tensors
    (vectors in the 2 theta plane), which covers non-coaxial states. ``second_order`` divides
    by ``1 + (a a_n / 2) cos 2 (theta_a - theta_n)``, the trace term that the first-order
    relation drops; for the continuous model distributions with one branch length the
    relation is then exact. Compare with :func:`gcrflow.analysis.stress.stress_ratio`.
    """
    angles = (theta_a, theta_n, theta_t)
    if any(t is None for t in angles):
        if any(t is not None for t in angles):
            raise ValueError("give all three directions or none")
        total = abs(a + a_n + a_t)
        cross = a * a_n
    else:
        z = sum(m * np.exp(2j * np.radians(t)) for m, t in zip((a, a_n, a_t), angles, strict=True))
        total = float(abs(z))
        cross = a * a_n * float(np.cos(2.0 * np.radians(theta_a - theta_n)))
    ratio = 0.5 * total
    if second_order:
        ratio /= 1.0 + 0.5 * cross
    return float(ratio)


def net_contact_forces(
    body_i: np.ndarray, body_j: np.ndarray, fx: np.ndarray, fy: np.ndarray, n_bodies: int
) -> tuple[np.ndarray, np.ndarray]:
    """Net contact force (N per unit thickness) on each of ``n_bodies`` bodies, ``(net_x, net_y)``.

    Each contact's force ``(fx, fy)`` (of i on j, :func:`gcrflow.analysis.contact_forces`) acts
    as -F on ``body_i`` and +F on ``body_j``; a wall end (``body_j < 0``) takes its own share.
    Pass disk indices as bodies for per-disk sums; drop the contacts inside a clump beforehand
    for per-body sums (:func:`gcrflow.analysis.contact_bodies`). The one summation shared by the
    equilibrium measure and the VTK export.
    """
    pair = body_j >= 0
    net_x = np.bincount(body_i, weights=-fx, minlength=n_bodies)
    net_y = np.bincount(body_i, weights=-fy, minlength=n_bodies)
    net_x += np.bincount(body_j[pair], weights=fx[pair], minlength=n_bodies)
    net_y += np.bincount(body_j[pair], weights=fy[pair], minlength=n_bodies)
    return net_x, net_y


def unbalanced_force_ratio(
    contact_i: np.ndarray,
    contact_j: np.ndarray,
    fn: np.ndarray,
    ft: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    n_particles: int,
    clump: np.ndarray | None = None,
) -> float:
    """Mean magnitude of the net contact force on the bodies that carry contacts, over the mean
    contact force magnitude: the usual quasi-static equilibrium measure of DEM practice (PFC's
    mean unbalanced force ratio; below about 1e-2 a state counts as equilibrated).

    A clump is one body (forces between its members cancel); wall contacts act on their
    particle only. No body forces are included (a gravity-free stage). Returns 0 without contacts.
    """
    from .coordination import _free_if_none, body_ids, contact_bodies
    from .stress import contact_forces

    if np.asarray(contact_i).size == 0:
        return 0.0
    fx, fy = contact_forces(fn, ft, nx, ny)
    clump = _free_if_none(clump, n_particles)
    bi, bj, _, internal = contact_bodies(contact_i, contact_j, clump)
    _, n_bodies = body_ids(clump)
    keep = ~internal  # wall contacts and contacts between two bodies
    bi, bj, fx, fy = bi[keep], bj[keep], fx[keep], fy[keep]
    net_x, net_y = net_contact_forces(bi, bj, fx, fy, n_bodies)
    touched = np.zeros(n_bodies, bool)
    touched[bi] = True
    touched[bj[bj >= 0]] = True
    mean_contact = float(np.mean(np.hypot(fx, fy))) if keep.any() else 0.0
    if mean_contact == 0.0:
        return 0.0
    return float(np.mean(np.hypot(net_x[touched], net_y[touched])) / mean_contact)
