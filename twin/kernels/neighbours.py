"""Verlet neighbour list with a skin, built on a 2D cell grid (the layer is one cube thick, cubes on top
of it share the cells below them).

A pair (i < j) is listed when the centres are closer than 2 R_c + skin, R_c = √3 h + r_s the radius of
the sphere around a cube. The list stays valid until some cube has moved more than skin/2 since it
was built (two cubes approaching each other by skin in total). Pairs come sorted by (i, j), so that the
per-contact history of the previous list can be found again by binary search.
"""

from __future__ import annotations

import numba
import numpy as np

from twin.kernels import bind_cache_to_sources


@numba.njit(cache=True)
def build_pairs(pos, cutoff, lx, ly):
    """(P, 2) int64 pairs i < j with |x_i - x_j| < cutoff (m), sorted by (i, j)."""
    n = pos.shape[0]
    nc_x = max(1, int(lx / cutoff))
    nc_y = max(1, int(ly / cutoff))
    cell_x = lx / nc_x
    cell_y = ly / nc_y
    cell = np.empty(n, dtype=np.int64)
    count = np.zeros(nc_x * nc_y + 1, dtype=np.int64)
    for i in range(n):
        cx = min(max(int(pos[i, 0] / cell_x), 0), nc_x - 1)
        cy = min(max(int(pos[i, 1] / cell_y), 0), nc_y - 1)
        cell[i] = cx * nc_y + cy
        count[cell[i] + 1] += 1
    for c in range(nc_x * nc_y):
        count[c + 1] += count[c]
    members = np.empty(n, dtype=np.int64)
    fill = count[:-1].copy()
    for i in range(n):
        members[fill[cell[i]]] = i
        fill[cell[i]] += 1
    cut2 = cutoff * cutoff
    out = np.empty((max(16, 16 * n), 2), dtype=np.int64)
    npairs = 0
    buf = np.empty(n, dtype=np.int64)
    for i in range(n):
        ci, cj = cell[i] // nc_y, cell[i] % nc_y
        nb = 0
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                x = ci + dx
                y = cj + dy
                if x < 0 or y < 0 or x >= nc_x or y >= nc_y:
                    continue
                c = x * nc_y + y
                for m in range(count[c], count[c + 1]):
                    j = members[m]
                    if j <= i:
                        continue
                    d0 = pos[j, 0] - pos[i, 0]
                    d1 = pos[j, 1] - pos[i, 1]
                    d2 = pos[j, 2] - pos[i, 2]
                    if d0 * d0 + d1 * d1 + d2 * d2 < cut2:
                        buf[nb] = j
                        nb += 1
        js = np.sort(buf[:nb])
        if npairs + nb > out.shape[0]:
            bigger = np.empty((2 * out.shape[0] + nb, 2), dtype=np.int64)
            bigger[:npairs] = out[:npairs]
            out = bigger
        for m in range(nb):
            out[npairs, 0] = i
            out[npairs, 1] = js[m]
            npairs += 1
    return out[:npairs].copy()


@numba.njit(cache=True)
def pairs_of_cubes(pairs, n):
    """CSR index of the pairs each cube belongs to: entries start[c]..start[c+1] of ``entry`` hold
    2 p + role, role 0 when the cube is pair p's i, 1 when it is j."""
    start = np.zeros(n + 1, dtype=np.int64)
    for p in range(pairs.shape[0]):
        start[pairs[p, 0] + 1] += 1
        start[pairs[p, 1] + 1] += 1
    for c in range(n):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    entry = np.empty(2 * pairs.shape[0], dtype=np.int64)
    for p in range(pairs.shape[0]):
        for role in range(2):
            c = pairs[p, role]
            entry[fill[c]] = 2 * p + role
            fill[c] += 1
    return start, entry


@numba.njit(cache=True)
def carry_history(old_pairs, new_pairs, n, old_vh, old_ek, old_eh, old_act,
                  new_vh, new_ek, new_eh, new_act):
    """Copy each surviving pair's contact history from the old list into the new one. Only touching
    pairs (old_act ≠ 0) have any: the others' histories are zero, as the new arrays start."""
    n_old = old_pairs.shape[0]
    keys = np.empty(n_old, dtype=np.int64)
    for p in range(n_old):
        keys[p] = old_pairs[p, 0] * n + old_pairs[p, 1]
    for q in range(new_pairs.shape[0]):
        key = new_pairs[q, 0] * n + new_pairs[q, 1]
        p = np.searchsorted(keys, key)
        if p < n_old and keys[p] == key and old_act[p] != 0:
            new_vh[q] = old_vh[p]
            new_ek[q] = old_ek[p]
            new_eh[q] = old_eh[p]
            new_act[q] = old_act[p]


bind_cache_to_sources(globals())
