"""numba kernels behind the layer observables: one pass over cube pairs, cube orientations, and the
local base of the layer under each cube.

The pair pass does two jobs at once because both need the same distances: the histogram of
centre-to-centre distances projected on the floor (for g(r)) and, for cubes in the layer, the sum
of the 4-fold bond phases e^{4iφ_ij} over neighbours closer than ``r_bond`` (for ψ₄). O(N²) on
purpose: for 900 cubes that is 4·10⁵ pairs, well under a millisecond, and it needs no cell list.

Units: lengths in m, angles in rad.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def pair_pass(x, y, in_layer, r_max, n_bins, r_bond, wall_reach, box_x, box_y):
    """Distance histogram of all pairs and square bond-order sums of the in-layer cubes.

    x, y         (N,) floor-plane centre coordinates, m
    in_layer     (N,) bool, cubes that may carry bonds
    r_max        histogram range, m; ``n_bins`` equal bins on [0, r_max)
    r_bond       two in-layer cubes closer than this are neighbours, m
    wall_reach   a wall closer than this to an in-layer centre counts as one neighbour along the
                 wall normal (a wall orders the cubes next to it the way a row of cubes would), m
    box_x, box_y inner box size, walls at 0 and box, m

    Returns (counts, psi_re, psi_im, n_bond): counts[b] is the number of *ordered* pairs in bin b
    (each unordered pair twice), psi_re/psi_im the sums of cos/sin 4φ over the bonds of each cube,
    n_bond the number of bonds (walls included).
    """
    n = x.shape[0]
    counts = np.zeros(n_bins, dtype=np.int64)
    psi_re = np.zeros(n)
    psi_im = np.zeros(n)
    n_bond = np.zeros(n, dtype=np.int64)
    r_max2 = r_max * r_max
    r_bond2 = r_bond * r_bond
    inv_dr = n_bins / r_max
    for i in range(n):
        xi = x[i]
        yi = y[i]
        li = in_layer[i]
        for j in range(i + 1, n):
            dx = x[j] - xi
            dy = y[j] - yi
            r2 = dx * dx + dy * dy
            if r2 < r_max2:
                r = math.sqrt(r2)
                b = int(r * inv_dr)
                if b < n_bins:
                    counts[b] += 2
                if li and in_layer[j] and r2 < r_bond2 and r2 > 0.0:
                    # cos 4φ and sin 4φ from the bond vector without atan2; φ and φ+π agree, so
                    # the same phase serves both ends of the bond
                    c = dx / r
                    s = dy / r
                    c2 = c * c - s * s
                    s2 = 2.0 * c * s
                    c4 = c2 * c2 - s2 * s2
                    s4 = 2.0 * c2 * s2
                    psi_re[i] += c4
                    psi_im[i] += s4
                    psi_re[j] += c4
                    psi_im[j] += s4
                    n_bond[i] += 1
                    n_bond[j] += 1
        if li:
            # walls are along x and y: their normals have 4φ = 0 (mod 2π)
            if xi < wall_reach:
                psi_re[i] += 1.0
                n_bond[i] += 1
            if box_x - xi < wall_reach:
                psi_re[i] += 1.0
                n_bond[i] += 1
            if yi < wall_reach:
                psi_re[i] += 1.0
                n_bond[i] += 1
            if box_y - yi < wall_reach:
                psi_re[i] += 1.0
                n_bond[i] += 1
    return counts, psi_re, psi_im, n_bond


@numba.njit(cache=True)
def cube_orientation_order(q):
    """Uprightness and in-plane orientation phase of each cube from its quaternion.

    q  (N, 4) quaternions (w, x, y, z), body to lab; normalised here, so slight drift is harmless

    Returns (cos_tilt, c4, s4): cos_tilt is the largest |z-component| of the three body axes (1 for
    a cube standing on a face, 1/√3 for one balanced on a vertex); c4 + i s4 = e^{4iθ}, θ the angle
    of a body axis other than the most vertical one, projected on the floor. The factor 4 makes the
    phase blind to which of the cube's horizontal axes is chosen and to its sign.
    """
    n = q.shape[0]
    cos_tilt = np.zeros(n)
    c4 = np.zeros(n)
    s4 = np.zeros(n)
    for i in range(n):
        w = q[i, 0]
        a = q[i, 1]
        b = q[i, 2]
        c = q[i, 3]
        nn = w * w + a * a + b * b + c * c
        s = 2.0 / nn
        # columns of the rotation matrix are the body axes in the lab frame
        r00 = 1.0 - s * (b * b + c * c)
        r10 = s * (a * b + w * c)
        r20 = s * (a * c - w * b)
        r01 = s * (a * b - w * c)
        r11 = 1.0 - s * (a * a + c * c)
        r21 = s * (b * c + w * a)
        r02 = s * (a * c + w * b)
        r12 = s * (b * c - w * a)
        r22 = 1.0 - s * (a * a + b * b)
        z0 = abs(r20)
        z1 = abs(r21)
        z2 = abs(r22)
        # the in-plane axis: the body axis following the most vertical one
        if z0 >= z1 and z0 >= z2:
            cos_tilt[i] = z0
            hx = r01
            hy = r11
        elif z1 >= z2:
            cos_tilt[i] = z1
            hx = r02
            hy = r12
        else:
            cos_tilt[i] = z2
            hx = r00
            hy = r10
        h = math.sqrt(hx * hx + hy * hy)
        if h > 0.0:
            cc = hx / h
            ss = hy / h
            cc2 = cc * cc - ss * ss
            ss2 = 2.0 * cc * ss
            c4[i] = cc2 * cc2 - ss2 * ss2
            s4[i] = 2.0 * cc2 * ss2
    return cos_tilt, c4, s4


@numba.njit(cache=True)
def layer_geometry(x, y, z, floor_z, half_side, radius, over_radius):
    """Where each cube sits relative to the layer around it.

    x, y, z      (N,) centre coordinates, m; floor_z the floor height, m; half_side d/2, m
    radius       neighbourhood of the local base, m
    over_radius  a cube closer than this in the floor plane is under or over it, m

    Returns (base, over): base[i] = max(floor, median z of the other cubes within ``radius`` in the
    floor plane − d/2), the floor where fewer than 3 cubes are that close; over[i] is True when some
    cube within ``over_radius`` in the floor plane has its centre more than d/2 lower (cube i lies
    or flies above it, not above its own empty site).
    """
    n = x.shape[0]
    base = np.empty(n)
    over = np.zeros(n, dtype=np.bool_)
    buf = np.empty(n)
    r2 = radius * radius
    o2 = over_radius * over_radius
    for i in range(n):
        m = 0
        for j in range(n):
            if j == i:
                continue
            dx = x[j] - x[i]
            if dx * dx >= r2:
                continue
            dy = y[j] - y[i]
            rr = dx * dx + dy * dy
            if rr < r2:
                buf[m] = z[j]
                m += 1
                if rr < o2 and z[j] < z[i] - half_side:
                    over[i] = True
        if m < 3:
            base[i] = floor_z
        else:
            base[i] = max(floor_z, np.median(buf[:m]) - half_side)
    return base, over
