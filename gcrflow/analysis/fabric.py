"""Contact-normal and particle-orientation fabric (method.md, stage 5; eq. 3 of the paper).

Directions are axial: a contact is counted with its normal n and with -n, a long axis at
theta and theta + 180 deg are the same axis. Roses have ``nbins`` (36) bins of equal width over
0..360 deg, bin centres in degrees (5, 15, ..., 355), densities in 1/rad that integrate to 1
over 2 pi. The second-order Fourier model is

    E(theta) = (1 / 2 pi) [1 + a cos 2 (theta - theta_a)]     (Rothenburg and Bathurst 1989)

estimated in two ways that must agree:

* ``bins``: linear least squares of ``c0 + A cos 2 theta + B sin 2 theta`` on the bin values at
  the bin centres; ``a = sqrt(A^2 + B^2) / c0``. Point values at the centres stand for the bin
  averages, which shrink the cos 2 theta term by sinc(bin width) (0.995 for 10 deg bins), a
  0.5 % bias on ``a``, far below the sampling error of any real sample.
* ``tensor``: from phi_ij = <n_i n_j>, ``a = 2 (phi_1 - phi_2)`` (eigenvalues) and theta_a the
  direction of the major eigenvector. Exact for the model: phi = I/2 + (a/4) R(2 theta_a).

All angles returned are in degrees; principal directions in [0, 180).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "Anisotropy",
    "OrientationFabric",
    "axial_rose",
    "bin_centers",
    "contact_normal_rose",
    "fourier2_fit",
    "fourier_anisotropy_bins",
    "fabric_tensor",
    "tensor_anisotropy",
    "fabric_anisotropy_tensor",
    "fabric_anisotropy_bins",
    "deviator_tensor",
    "orientation_fabric",
    "fourier_density",
]


class Anisotropy(NamedTuple):
    """Second-order anisotropy: magnitude ``a`` and principal direction in degrees [0, 180)."""

    a: float
    theta: float


def _axial_deg(angle_rad: float | np.ndarray) -> float | np.ndarray:
    return np.mod(np.degrees(angle_rad), 180.0)


def _bin_index(theta: np.ndarray, nbins: int) -> np.ndarray:
    """Bin of the axis theta (rad) in [0, pi): its two ends are this bin and bin + nbins/2.

    A direction on a bin edge (to 1e-9 of a bin) goes to the bin above it whatever its
    round-off, so that lattice and wall directions (0, 60, 90 deg ...) bin consistently.
    """
    if nbins < 2 or nbins % 2:
        raise ValueError(f"nbins must be an even number >= 2, got {nbins}")
    half = nbins // 2
    width = np.pi / half
    k = np.floor(np.mod(theta, np.pi) / width + 1e-9).astype(np.int64)
    return np.mod(k, half)


def bin_centers(nbins: int = 36) -> np.ndarray:
    """Centres (degrees) of ``nbins`` equal bins over 0..360 deg."""
    width = 360.0 / nbins
    return (np.arange(nbins) + 0.5) * width


def axial_rose(
    theta: np.ndarray, nbins: int = 36, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Rose of axial directions ``theta`` (rad): ``(bin_center_deg, density_per_rad)``.

    Each direction counts at theta and theta + pi; with ``weights`` the density is the
    weighted one (normalised by the total weight). All-NaN when there is nothing to count.
    """
    theta = np.asarray(theta, dtype=np.float64).ravel()
    w = np.ones_like(theta) if weights is None else np.asarray(weights, np.float64).ravel()
    half = nbins // 2
    k = _bin_index(theta, nbins)
    counts = np.bincount(k, weights=w, minlength=half)
    counts = np.concatenate([counts, counts])
    total = 2.0 * w.sum()
    width = 2.0 * np.pi / nbins
    with np.errstate(invalid="ignore", divide="ignore"):
        pdf = counts / (total * width) if total > 0 else np.full(nbins, np.nan)
    return bin_centers(nbins), pdf


def contact_normal_rose(
    nx: np.ndarray, ny: np.ndarray, nbins: int = 36, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Contact-normal probability density E(theta) on ``nbins`` bins (see :func:`axial_rose`)."""
    return axial_rose(np.arctan2(ny, nx), nbins, weights)


def fourier2_fit(bin_center_deg: np.ndarray, values: np.ndarray) -> tuple[float, float, float]:
    """Least squares ``values ~ c0 + A cos 2 theta + B sin 2 theta``; NaN bins are skipped.

    Returns ``(c0, A, B)``; all NaN when fewer than 3 bins are finite.
    """
    th = np.radians(np.asarray(bin_center_deg, np.float64).ravel())
    v = np.asarray(values, np.float64).ravel()
    ok = np.isfinite(v)
    if np.count_nonzero(ok) < 3:
        return float("nan"), float("nan"), float("nan")
    design = np.stack([np.ones(ok.sum()), np.cos(2 * th[ok]), np.sin(2 * th[ok])], axis=1)
    coef, *_ = np.linalg.lstsq(design, v[ok], rcond=None)
    return float(coef[0]), float(coef[1]), float(coef[2])


def fourier_anisotropy_bins(bin_center_deg: np.ndarray, values: np.ndarray) -> Anisotropy:
    """``a`` and theta_a of ``values = c0 [1 + a cos 2 (theta - theta_a)]`` by bin least squares."""
    c0, a_cos, b_sin = fourier2_fit(bin_center_deg, values)
    if not np.isfinite(c0) or c0 == 0:
        return Anisotropy(float("nan"), float("nan"))
    theta = _axial_deg(0.5 * np.arctan2(b_sin, a_cos))
    return Anisotropy(float(np.hypot(a_cos, b_sin) / c0), float(theta))


def fourier_density(theta_deg: np.ndarray, a: float, theta_a_deg: float) -> np.ndarray:
    """The model density (1 / 2 pi) [1 + a cos 2 (theta - theta_a)], angles in degrees."""
    t = np.radians(np.asarray(theta_deg, np.float64) - theta_a_deg)
    return (1.0 + a * np.cos(2.0 * t)) / (2.0 * np.pi)


def fabric_tensor(nx: np.ndarray, ny: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """phi_ij = <n_i n_j> (2x2, optionally weighted); NaN when empty."""
    nx = np.asarray(nx, np.float64).ravel()
    ny = np.asarray(ny, np.float64).ravel()
    w = np.ones_like(nx) if weights is None else np.asarray(weights, np.float64).ravel()
    total = w.sum()
    if nx.shape[0] == 0 or total == 0:
        return np.full((2, 2), np.nan)
    xx = np.sum(w * nx * nx) / total
    yy = np.sum(w * ny * ny) / total
    xy = np.sum(w * nx * ny) / total
    return np.array([[xx, xy], [xy, yy]])


def deviator_tensor(t: np.ndarray) -> np.ndarray:
    """Symmetric deviatoric part of a 2x2 tensor."""
    s = 0.5 * (t + t.T)
    return s - 0.5 * np.trace(s) * np.eye(2)


def tensor_anisotropy(dev: np.ndarray, scale: float) -> Anisotropy:
    """``a`` and direction of a deviatoric tensor ``(a * scale / 4) R(2 theta)``.

    ``R(2 theta) = [[cos 2 theta, sin 2 theta], [sin 2 theta, -cos 2 theta]]``; for the fabric
    tensor ``scale = 1`` gives ``a = 2 (phi_1 - phi_2)``.
    """
    if not np.all(np.isfinite(dev)) or scale == 0:
        return Anisotropy(float("nan"), float("nan"))
    c = dev[0, 0] - dev[1, 1]  # (a scale / 2) cos 2 theta
    s = dev[0, 1] + dev[1, 0]  # (a scale / 2) sin 2 theta
    theta = _axial_deg(0.5 * np.arctan2(s, c))
    return Anisotropy(float(2.0 * np.hypot(c, s) / scale), float(theta))


def fabric_anisotropy_tensor(
    nx: np.ndarray, ny: np.ndarray, weights: np.ndarray | None = None
) -> Anisotropy:
    """``a = 2 (phi_1 - phi_2)`` and the major eigenvector's angle of phi_ij = <n_i n_j>."""
    return tensor_anisotropy(deviator_tensor(fabric_tensor(nx, ny, weights)), 1.0)


def fabric_anisotropy_bins(nx: np.ndarray, ny: np.ndarray, nbins: int = 36) -> Anisotropy:
    """``a`` and theta_a by least squares on the contact-normal rose."""
    centres, pdf = contact_normal_rose(nx, ny, nbins)
    return fourier_anisotropy_bins(centres, pdf)


class OrientationFabric(NamedTuple):
    """Rose and anisotropy of axial orientations (e.g. clump long axes)."""

    bin_center: np.ndarray  # degrees
    pdf: np.ndarray  # 1/rad, integrates to 1 over 2 pi
    a: float  # from the orientation tensor
    theta: float  # degrees [0, 180), from the tensor
    a_bins: float  # from the rose by least squares
    theta_bins: float


def orientation_fabric(
    angles: np.ndarray,
    *,
    degrees: bool = False,
    nbins: int = 36,
    weights: np.ndarray | None = None,
) -> OrientationFabric:
    """Orientation fabric of long axes given as angles from +x, counter-clockwise.

    ``angles`` are in radians unless ``degrees``; they are axial (taken mod 180 deg), so an axis
    and its reverse are the same. The tensor estimate uses <u_i u_j>, u = (cos, sin).
    """
    ang = np.asarray(angles, np.float64).ravel()
    if degrees:
        ang = np.radians(ang)
    centres, pdf = axial_rose(ang, nbins, weights)
    tens = fabric_anisotropy_tensor(np.cos(ang), np.sin(ang), weights)
    bins = fourier_anisotropy_bins(centres, pdf)
    return OrientationFabric(centres, pdf, tens.a, tens.theta, bins.a, bins.theta)
