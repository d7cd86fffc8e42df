"""Neighbour search: cell lists and a Verlet half list with a skin, in O(N).

The pair list is compressed-row (CSR): the pairs of particle ``i`` are
``pair_j[row_start[i]:row_start[i + 1]]``, each with ``j > i``. A transposed index
(``tr_start``, ``tr_pair``) lists, for each particle, the pairs in which it is the second
member, so forces can be gathered per particle without write races and with the same
summation order whatever the thread count. Wall candidates form a second CSR per particle.
History (shear displacement, rolling moment) moves from an old list to a new one by pair.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, error_model="numpy")
def minimum_image(dx, dy, period):
    """Shortest periodic image of a separation; ``period`` is None or (Lx, Ly), 0 = not periodic."""
    if period is not None:
        lx, ly = period
        dx = _nearest_image(dx, lx)
        dy = _nearest_image(dy, ly)
    return dx, dy


@njit(cache=True, error_model="numpy")
def _nearest_image(d, length):
    """``d - L round(d / L)``: two comparisons for a separation already within half a period
    (every listed pair: the cutoff is below half the period), a division only across a side."""
    if length > 0.0 and (d > 0.5 * length or d < -0.5 * length):
        d -= length * np.floor(d / length + 0.5)
    return d


@njit(cache=True, error_model="numpy")
def _cell_coordinate(v, vmin, size, count, periodic):
    c = int(np.floor((v - vmin) / size))
    if periodic:
        c %= count
    elif c < 0:
        c = 0
    elif c >= count:
        c = count - 1
    return c


@njit(cache=True, error_model="numpy")
def bin_particles(pos, box, cell_size, period):
    """Counting sort of particles into square cells; returns (ncx, ncy, cell_start, cell_items)."""
    xmin, xmax, ymin, ymax = box
    ncx = max(1, int((xmax - xmin) / cell_size))
    ncy = max(1, int((ymax - ymin) / cell_size))
    px = period is not None and period[0] > 0.0
    py = period is not None and period[1] > 0.0
    sx = (xmax - xmin) / ncx
    sy = (ymax - ymin) / ncy
    n = pos.shape[0]
    cell_of = np.empty(n, np.int64)
    counts = np.zeros(ncx * ncy + 1, np.int64)
    for i in range(n):
        cx = _cell_coordinate(pos[i, 0], xmin, sx, ncx, px)
        cy = _cell_coordinate(pos[i, 1], ymin, sy, ncy, py)
        c = cy * ncx + cx
        cell_of[i] = c
        counts[c + 1] += 1
    cell_start = np.cumsum(counts)
    fill = cell_start[:-1].copy()
    items = np.empty(n, np.int64)
    for i in range(n):
        c = cell_of[i]
        items[fill[c]] = i
        fill[c] += 1
    return ncx, ncy, cell_start, items, cell_of


@njit(cache=True, error_model="numpy")
def _neighbour_cells(c, ncx, ncy, px, py, out):
    """Distinct cells around cell ``c`` (itself included); returns how many were written."""
    cx = c % ncx
    cy = c // ncx
    m = 0
    for oy in range(-1, 2):
        ny = cy + oy
        if py:
            ny %= ncy
        elif ny < 0 or ny >= ncy:
            continue
        for ox in range(-1, 2):
            nx = cx + ox
            if px:
                nx %= ncx
            elif nx < 0 or nx >= ncx:
                continue
            cell = ny * ncx + nx
            seen = False
            for q in range(m):
                if out[q] == cell:
                    seen = True
            if not seen:
                out[m] = cell
                m += 1
    return m


@njit(cache=True, error_model="numpy")
def _pair_allowed(i, j, clump, fixed):
    if fixed[i] != 0 and fixed[j] != 0:
        return False
    if clump is not None and clump[i] >= 0 and clump[i] == clump[j]:
        return False
    return True


@njit(cache=True, error_model="numpy")
def _scan_row(i, pos, radius, clump, fixed, period, skin, grid, bond_start, bond_partner,
              out, base):
    """Partners j > i of particle ``i``: cell neighbours within the cutoff, then bonds.

    Writes them to ``out[base:]`` unless ``out`` is empty (a counting pass); returns how many.
    """
    write = out.shape[0] > 0
    ncx, ncy, cell_start, items, cell_of, px, py = grid
    cells = np.empty(9, np.int64)
    m = _neighbour_cells(cell_of[i], ncx, ncy, px, py, cells)
    k = 0
    for q in range(m):
        c = cells[q]
        for t in range(cell_start[c], cell_start[c + 1]):
            j = items[t]
            if j <= i or not _pair_allowed(i, j, clump, fixed):
                continue
            dx, dy = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], period)
            cut = radius[i] + radius[j] + skin
            if dx * dx + dy * dy < cut * cut:
                if write:
                    out[base + k] = j
                k += 1
    if bond_start is not None:
        for b in range(bond_start[i], bond_start[i + 1]):
            j = bond_partner[b]
            if not _found_by_cells(i, j, pos, radius, clump, fixed, period, skin, cell_of,
                                   cells, m):
                if write:
                    out[base + k] = j
                k += 1
    return k


@njit(cache=True, parallel=True, error_model="numpy")
def build_pairs(pos, radius, clump, fixed, box, period, skin, cell_size, bond_start, bond_partner):
    """Half Verlet list of pairs closer than r_i + r_j + skin, plus every intact bond.

    ``bond_start``/``bond_partner`` is a CSR of intact bonds by their lower index, or None.
    Returns (row_start, pair_j).
    """
    n = pos.shape[0]
    ncx, ncy, cell_start, items, cell_of = bin_particles(pos, box, cell_size, period)
    px = period is not None and period[0] > 0.0
    py = period is not None and period[1] > 0.0
    grid = (ncx, ncy, cell_start, items, cell_of, px, py)
    counts = np.zeros(n + 1, np.int64)
    dummy = np.empty(0, np.int64)
    for i in prange(n):
        counts[i + 1] = _scan_row(i, pos, radius, clump, fixed, period, skin, grid, bond_start,
                                  bond_partner, dummy, 0)
    row_start = np.cumsum(counts)
    pair_j = np.empty(row_start[n], np.int64)
    for i in prange(n):
        _scan_row(i, pos, radius, clump, fixed, period, skin, grid, bond_start, bond_partner,
                  pair_j, row_start[i])
    return row_start, pair_j


@njit(cache=True, error_model="numpy")
def _found_by_cells(i, j, pos, radius, clump, fixed, period, skin, cell_of, cells, m):
    """Whether the cell scan of particle ``i`` already lists ``j`` (so a bond is not repeated)."""
    if j <= i or not _pair_allowed(i, j, clump, fixed):
        return False
    in_zone = False
    for q in range(m):
        if cells[q] == cell_of[j]:
            in_zone = True
    if not in_zone:
        return False
    dx, dy = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], period)
    cut = radius[i] + radius[j] + skin
    return dx * dx + dy * dy < cut * cut


@njit(cache=True, error_model="numpy")
def transpose_pairs(n, row_start, pair_j):
    """For each particle, the pair indices in which it is the second member (CSR)."""
    counts = np.zeros(n + 1, np.int64)
    for k in range(pair_j.shape[0]):
        counts[pair_j[k] + 1] += 1
    tr_start = np.cumsum(counts)
    fill = tr_start[:-1].copy()
    tr_pair = np.empty(pair_j.shape[0], np.int64)
    for i in range(n):
        for k in range(row_start[i], row_start[i + 1]):
            j = pair_j[k]
            tr_pair[fill[j]] = k
            fill[j] += 1
    return tr_start, tr_pair


@njit(cache=True, error_model="numpy")
def segment_parameter(px, py, x0, y0, x1, y1):
    """Position t of the projection of (px, py) on the line (x0, y0) + t (x1 - x0, y1 - y0)."""
    ex = x1 - x0
    ey = y1 - y0
    return ((px - x0) * ex + (py - y0) * ey) / (ex * ex + ey * ey)


@njit(cache=True, error_model="numpy")
def segment_closest(px, py, x0, y0, x1, y1):
    """Closest point of segment (x0, y0)-(x1, y1) to (px, py); an end point exactly."""
    t = segment_parameter(px, py, x0, y0, x1, y1)
    if t <= 0.0:
        return x0, y0
    if t >= 1.0:
        return x1, y1
    return x0 + t * (x1 - x0), y0 + t * (y1 - y0)


@njit(cache=True, error_model="numpy")
def wall_touch_point(px, py, x0, y0, x1, y1, reach):
    """Closest point of a one-sided segment to (px, py) (:func:`segment_closest`) and whether
    it can push there.

    The face pushes only a centre on its normal side, rot90(p1 - p0), or at most ``reach``
    behind it (a neighbour candidate that may cross back within the skin); an end point is
    a corner of the wall's body and pushes from every side, so a disk beside the end of a
    segment, even behind its line, is held off instead of tunnelling across the line."""
    t = segment_parameter(px, py, x0, y0, x1, y1)
    qx, qy = segment_closest(px, py, x0, y0, x1, y1)
    if t <= 0.0 or t >= 1.0:
        return qx, qy, True
    ex = x1 - x0
    ey = y1 - y0
    # signed distance along the normal, scaled by the length
    side = (px - x0) * (-ey) + (py - y0) * ex
    return qx, qy, side > -reach * np.sqrt(ex * ex + ey * ey)


@njit(cache=True, error_model="numpy")
def _scan_walls(i, pos, radius, wall_p0, wall_p1, skin, out, base):
    """Walls within r + skin of particle ``i`` that can push it (``wall_touch_point``),
    faces within the skin behind included; returns the count.

    Writes them to ``out[base:]`` unless ``out`` is empty (a counting pass)."""
    write = out.shape[0] > 0
    k = 0
    for w in range(wall_p0.shape[0]):
        x0 = wall_p0[w, 0]
        y0 = wall_p0[w, 1]
        x1 = wall_p1[w, 0]
        y1 = wall_p1[w, 1]
        qx, qy, faces = wall_touch_point(pos[i, 0], pos[i, 1], x0, y0, x1, y1, skin)
        if not faces:
            # behind the face: a candidate only if it may slip past an end within the skin
            if (pos[i, 0] - x0) ** 2 + (pos[i, 1] - y0) ** 2 < (pos[i, 0] - x1) ** 2 + (
                pos[i, 1] - y1
            ) ** 2:
                qx, qy = x0, y0
            else:
                qx, qy = x1, y1
        dx = pos[i, 0] - qx
        dy = pos[i, 1] - qy
        cut = radius[i] + skin
        if dx * dx + dy * dy < cut * cut:
            if write:
                out[base + k] = w
            k += 1
    return k


@njit(cache=True, parallel=True, error_model="numpy")
def build_wall_pairs(pos, radius, fixed, wall_p0, wall_p1, skin):
    """Particle-wall candidates as a CSR per particle: (wrow_start, wall_of)."""
    n = pos.shape[0]
    counts = np.zeros(n + 1, np.int64)
    dummy = np.empty(0, np.int64)
    for i in prange(n):
        if fixed[i] == 0:
            counts[i + 1] = _scan_walls(i, pos, radius, wall_p0, wall_p1, skin, dummy, 0)
    wrow_start = np.cumsum(counts)
    wall_of = np.empty(wrow_start[n], np.int64)
    for i in prange(n):
        if fixed[i] == 0:
            _scan_walls(i, pos, radius, wall_p0, wall_p1, skin, wall_of, wrow_start[i])
    return wrow_start, wall_of


@njit(cache=True, parallel=True, error_model="numpy")
def carry_history(old_start, old_partner, old_values, new_start, new_partner, new_values):
    """Copy per-pair history rows from an old CSR list to a new one, matching partners.

    ``old_values``/``new_values`` are 2-D (pairs, components); unmatched new rows are zero.
    """
    n = new_start.shape[0] - 1
    ncomp = new_values.shape[1]
    for i in prange(n):
        for k in range(new_start[i], new_start[i + 1]):
            j = new_partner[k]
            for c in range(ncomp):
                new_values[k, c] = 0.0
            for q in range(old_start[i], old_start[i + 1]):
                if old_partner[q] == j:
                    for c in range(ncomp):
                        new_values[k, c] = old_values[q, c]
                    break
    return new_values


def csr_from_lists(n: int, i: np.ndarray, j: np.ndarray, values: np.ndarray):
    """CSR (start, partner, values) from flat (i, j, values) lists, rows in stable i order."""
    order = np.argsort(i, kind="stable")
    counts = np.bincount(i, minlength=n)
    start = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=start[1:])
    return start, np.ascontiguousarray(j[order], dtype=np.int64), np.ascontiguousarray(
        values[order], dtype=np.float64
    )


@njit(cache=True, parallel=True, error_model="numpy")
def carry_values(old_start, old_partner, old_values, new_start, new_partner, new_values):
    """:func:`carry_history` for one value per pair."""
    n = new_start.shape[0] - 1
    for i in prange(n):
        for k in range(new_start[i], new_start[i + 1]):
            j = new_partner[k]
            new_values[k] = 0.0
            for q in range(old_start[i], old_start[i + 1]):
                if old_partner[q] == j:
                    new_values[k] = old_values[q]
                    break
    return new_values
