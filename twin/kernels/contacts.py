"""Contact forces between two cubes and between a cube and the floor or walls.

Contacts of a cube pair (A = cube i, B = cube j):

1. vertex–shape: each of the 16 vertex spheres against the other cube's shape. The distance from a
   vertex centre p (in the other cube's body frame) to the other shape's skeleton is
   - spherocube: |p - clamp(p, -h, h)| (distance to the solid core cube: face, edge or vertex region),
   - wireframe:  the distance to the nearest of the 12 edge segments (the core's surface has no faces).
   Overlap δ = 2 r_s - distance. Each term is a continuous function of the configuration and its force
   is minus the gradient of ½ k_n δ² (the closest point of a convex set moves continuously), so these
   terms conserve energy. A vertex touching a vertex is seen from both cubes (two terms, 2 k_n); a face
   on a face is carried by the corners of the overlap rectangle (8 contacts when aligned), which makes
   resting face contact stable and torque-correct.
2. edge–edge crossings: two non-parallel edges whose closest points lie inside both edges (where no
   vertex is near). Their potential ½ k_n δ² is faded in by w(s)·w(t)·w_c(cos² θ): over the first and
   last r_s of each edge (parameter s ∈ [0, 1] along the edge, the closest point of the edge lines),
   where the vertex terms take over, and between cos² θ = 0.85 and 0.95, beyond which (nearly parallel
   edges) the vertex terms alone represent a line contact by its two ends. The force includes the
   gradient of the weight (the closest-point parameters' derivatives), so the term is conservative:
   energy is kept where the weight changes during a contact.

The spring's onset (onset_spring): each kick stands for the force over the step around it, and a
linear spring switched on between two kicks makes the leapfrog gain or lose ~(dt/t_c)³ of the impact
energy at every contact's start and end (3e-3..8e-3 of the total over the energy test's ~600 contact
episodes at the recommended step). Within ½|u|dt of contact (u the closing rate) the kick carries
instead the spring's mean over its window along a straight path, so features up to that far apart
are examined too (at most ½ dt × the fastest the pair's surfaces can close, an L1 bound from the
cubes' velocities and spins, and ½ dt × the speed limit); everywhere else the force is the plain one,
and the change vanishes as dt → 0. The window needs the closing rate at the kick, half a step after
the velocities the forces see: each contact first advances it by its own force, then a second pass
over the contacts near their onset advances it by all the forces of the pair (or of the cube on the
planes, with gravity) from the first pass (window_change) — where several contacts act at once the
own force alone misses the others' push, and that lost energy systematically.

Separating-axis pre-test: the line of centres, the cores' 6 face axes and their 9 edge–edge axes, with
a 2 r_s + smax margin, reject pairs that cannot touch before any vertex is examined.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from twin.kernels import (
    EDGE_SLOTS,
    P_FADE0,
    P_FADE1,
    P_GN_CUBE,
    P_GN_WALL,
    P_GT_CUBE,
    P_GT_WALL,
    P_GX,
    P_GY,
    P_GZ,
    P_H,
    P_INERTIA,
    P_KN,
    P_KT,
    P_KT_WALL,
    P_LX,
    P_LY,
    P_MASS,
    P_MODEL,
    P_MU_CUBE,
    P_MU_WALL,
    P_RS,
    P_SHARE_CUBE,
    P_SHARE_WALL,
    P_VLIM,
    P_WALLS,
    VERTEX_SLOTS,
    WALL_SLOTS,
    bind_cache_to_sources,
)


@numba.njit(cache=True)
def onset_spring(delta, u, dt, smax):
    """Spring extension g (m) the step's kick should carry for an overlap δ (m) changing at the rate u
    (m/s, positive while closing), its potential per k_n, G (m², dG/dδ = g), and the fraction of the
    window in contact (the dashpot's share). g = δ, except within
    s = ½|u|dt (at most smax) of contact, where it is the mean of max(δ', 0) over the kick's window
    [t - dt/2, t + dt/2] along a straight path, (δ + s)²/(4 s). The plain δ⁺ puts the spring's kink
    between two kicks and makes the leapfrog gain or lose ~(dt/t_c)³ of the impact energy at each
    contact's start and end; the window's mean takes that error ~10× down and vanishes as dt → 0."""
    s = min(0.5 * abs(u) * dt, smax)
    if delta >= s:
        return delta, 0.5 * delta * delta + s * s / 6.0, 1.0
    if delta <= -s:
        return 0.0, 0.0, 0.0
    e = delta + s
    return e * e / (4.0 * s), e * e * e / (12.0 * s), e / (2.0 * s)


@numba.njit(cache=True)
def onset_limits(prm, dt):
    """What the onset windows of one step need: the widest window (m; a contact closing at the speed
    limit), the cube's inverse mass (1/kg) and inverse moment of inertia (1/(kg m²)), and the farthest
    a surface point lies from the cube's centre (m)."""
    return (0.5 * prm[P_VLIM] * dt, 1.0 / prm[P_MASS], 1.0 / prm[P_INERTIA],
            math.sqrt(3.0) * prm[P_H] + prm[P_RS])


@numba.njit(cache=True)
def onset_reach(speed_l1, spin_l1, r_far, dt, smax):
    """The onset window a contact can need, m: half a step at the fastest its surfaces can close — an L1
    bound from the relative velocity (speed_l1, m/s) and the spins (spin_l1, rad/s) — and at most smax.
    A resting lattice's 5 µm gaps stay outside it, so face neighbours' near vertices are not examined
    every step."""
    return min(smax, 0.5 * dt * (speed_l1 + r_far * spin_l1))


@numba.njit(cache=True)
def contact_force(nx, ny, nz, cx, cy, cz, delta, w,
                  xa0, xa1, xa2, va0, va1, va2, wa0, wa1, wa2,
                  xb0, xb1, xb2, vb0, vb1, vb2, wb0, wb1, wb2,
                  kn, gn, kt, gt, mu, dt, hist, p, s, ima, iia, imb, iib, smax):
    """Force on body b (N) at contact point c (m) with unit normal n pointing from a to b, overlap δ
    (m; down to -smax: the spring's onset, see onset_spring) and weight w; updates the tangential
    spring hist[p, s] (m). ima, imb are the inverse masses (1/kg), iia, iib the inverse moments of
    inertia (1/(kg m²)) of a and b (0 for a plane). Returns (F_x, F_y, F_z, elastic energy J, the
    normal spring's potential per k_n G, m², for the edge terms' weight gradient, the normal force's
    magnitude N and the normal relative velocity m/s, for window_change)."""
    rbx, rby, rbz = cx - xb0, cy - xb1, cz - xb2
    rax, ray, raz = cx - xa0, cy - xa1, cz - xa2
    gx = (vb0 + wb1 * rbz - wb2 * rby) - (va0 + wa1 * raz - wa2 * ray)
    gy = (vb1 + wb2 * rbx - wb0 * rbz) - (va1 + wa2 * rax - wa0 * raz)
    gz = (vb2 + wb0 * rby - wb1 * rbx) - (va2 + wa0 * ray - wa1 * rax)
    vn = gx * nx + gy * ny + gz * nz
    g, pot, phi = onset_spring(delta, -vn, dt, smax)
    if g != delta:
        # the window's mean depends on the closing rate at the kick, half a step after the velocities
        # used here: advance it by half a step of this contact's own force on the effective mass
        # along n (without this the correction loses ~1e-4 of the impact energy per impact)
        qa = (ray * nz - raz * ny) ** 2 + (raz * nx - rax * nz) ** 2 + (rax * ny - ray * nx) ** 2
        qb = (rby * nz - rbz * ny) ** 2 + (rbz * nx - rbx * nz) ** 2 + (rbx * ny - rby * nx) ** 2
        inv_meff = ima + imb + qa * iia + qb * iib
        g, pot, phi = onset_spring(delta, -vn - 0.5 * dt * w * kn * g * inv_meff, dt, smax)
    if delta <= 0.0:
        # not yet (or no longer) touching: the spring's share of the kick only; no dashpot, and the
        # tangential spring starts afresh
        hist[p, s, 0] = 0.0
        hist[p, s, 1] = 0.0
        hist[p, s, 2] = 0.0
        fn = max(w * (kn * g - gn * vn * phi), 0.0)
        return fn * nx, fn * ny, fn * nz, 0.0, pot, fn, vn
    fn = w * (kn * g - gn * vn * phi)
    if fn < 0.0:
        fn = 0.0
    tx, ty, tz = gx - vn * nx, gy - vn * ny, gz - vn * nz
    h0, h1, h2 = hist[p, s, 0], hist[p, s, 1], hist[p, s, 2]
    old = h0 * h0 + h1 * h1 + h2 * h2
    if old > 0.0:
        # the spring turns with the contact plane: drop its normal part, keep its length
        hn = h0 * nx + h1 * ny + h2 * nz
        h0 -= hn * nx
        h1 -= hn * ny
        h2 -= hn * nz
        new = h0 * h0 + h1 * h1 + h2 * h2
        if new > 0.0:
            sc = math.sqrt(old / new)
            h0 *= sc
            h1 *= sc
            h2 *= sc
    h0 += tx * dt
    h1 += ty * dt
    h2 += tz * dt
    fx = -w * (kt * h0 + gt * tx)
    fy = -w * (kt * h1 + gt * ty)
    fz = -w * (kt * h2 + gt * tz)
    ft2 = fx * fx + fy * fy + fz * fz
    lim = mu * fn
    if ft2 > lim * lim:
        # sliding: Coulomb limit, and the spring shortened to what the limit can hold
        sc = lim / math.sqrt(ft2)
        fx *= sc
        fy *= sc
        fz *= sc
        iw, ikt = 1.0 / w, 1.0 / kt  # two divisions, not six
        h0 = -(fx * iw + gt * tx) * ikt
        h1 = -(fy * iw + gt * ty) * ikt
        h2 = -(fz * iw + gt * tz) * ikt
    hist[p, s, 0] = h0
    hist[p, s, 1] = h1
    hist[p, s, 2] = h2
    energy = 0.5 * w * (kn * delta * delta + kt * (h0 * h0 + h1 * h1 + h2 * h2))
    return fn * nx + fx, fn * ny + fy, fn * nz + fz, energy, pot, fn, vn


WINDOW_FIELDS = 12
"""What window_record keeps of a contact: normal (3), point (3, m), δ (m), weight, normal force (N),
normal velocity (m/s), which body the force acts on (+1: the pair's second cube or the wall's
cube, -1: the pair's first) and its dashpot (N s/m; shared contacts make it depend on the partners)."""


@numba.njit(cache=True)
def window_record(win, k, nx, ny, nz, cx, cy, cz, delta, w, fn, vn, flip, gn):
    """Keep contact k (near enough to contact for its onset window to matter) for window_change;
    returns the next free row."""
    win[k, 0], win[k, 1], win[k, 2] = nx, ny, nz
    win[k, 3], win[k, 4], win[k, 5] = cx, cy, cz
    win[k, 6], win[k, 7], win[k, 8] = delta, w, fn
    win[k, 9], win[k, 10], win[k, 11] = vn, flip, gn
    return k + 1


@numba.njit(cache=True)
def moment(t0, t1, t2, r0, r1, r2, f0, f1, f2):
    """t + r × f: a torque (N m) with the moment of the force f (N) applied at r (m from the centre)."""
    return t0 + (r1 * f2 - r2 * f1), t1 + (r2 * f0 - r0 * f2), t2 + (r0 * f1 - r1 * f0)


@numba.njit(cache=True)
def point_accel_n(f0, f1, f2, t0, t1, t2, r0, r1, r2, nx, ny, nz, inv_m, inv_i):
    """Acceleration (m/s²) along n of a body's point at r (m from its centre) under the force f (N)
    and torque t (N m), isotropic inertia."""
    return (nx * (f0 * inv_m + inv_i * (t1 * r2 - t2 * r1))
            + ny * (f1 * inv_m + inv_i * (t2 * r0 - t0 * r2))
            + nz * (f2 * inv_m + inv_i * (t0 * r1 - t1 * r0)))


@numba.njit(cache=True)
def window_change(win, k, accel_n, kn, dt, smax):
    """Change (N, along the recorded normal) of recorded contact k's normal force when its onset window
    uses the closing rate advanced by half a step of accel_n (m/s², the bodies' relative acceleration
    along n under all the forces of their first pass) instead of by its own force alone. Where
    several contacts act together (a vertex and an edge crossing, two vertices, four corners on the
    floor) the own-force advance misses the others' push, and the leapfrog lost energy systematically
    (−8e-4 over 1 s of the energy test's scene, 4 of 12 states above 1e-3); with the total, the error
    is ~3× smaller and random in sign, like the oracle that recomputes every force with the predicted
    velocities (benchmarks/energy_drift.py)."""
    delta, w, fn_old, vn, gn = win[k, 6], win[k, 7], win[k, 8], win[k, 9], win[k, 11]
    g, _, phi = onset_spring(delta, -vn - 0.5 * dt * accel_n, dt, smax)
    return max(w * (kn * g - gn * vn * phi), 0.0) - fn_old


@numba.njit(cache=True)
def closest_on_shape(px, py, pz, h, model):
    """Closest point of a cube's skeleton to the point p (body frame, m): the solid core cube for the
    spherocube (model 0), the 12 edge segments for the wireframe (model 1)."""
    qx = min(max(px, -h), h)
    qy = min(max(py, -h), h)
    qz = min(max(pz, -h), h)
    if model == 0:
        return qx, qy, qz
    sx = h if px >= 0.0 else -h
    sy = h if py >= 0.0 else -h
    sz = h if pz >= 0.0 else -h
    # nearest edge along x, along y, along z: keep the free coordinate, put the others on the edge
    d_x = (py - sy) ** 2 + (pz - sz) ** 2 + (px - qx) ** 2
    d_y = (px - sx) ** 2 + (pz - sz) ** 2 + (py - qy) ** 2
    d_z = (px - sx) ** 2 + (py - sy) ** 2 + (pz - qz) ** 2
    if d_x <= d_y and d_x <= d_z:
        return qx, sy, sz
    if d_y <= d_z:
        return sx, qy, sz
    return sx, sy, qz


@numba.njit(cache=True)
def fade(u, u0, u1):
    """Weight of an edge–edge contact at edge parameter u ∈ [0, 1]: 0 within u0 of an end, 1 beyond u1."""
    v = min(u, 1.0 - u)
    if v <= u0:
        return 0.0
    if v >= u1:
        return 1.0
    x = (v - u0) / (u1 - u0)
    return x * x * (3.0 - 2.0 * x)


@numba.njit(cache=True)
def fade_slope(u, u0, u1):
    """d fade / du."""
    v = min(u, 1.0 - u)
    if v <= u0 or v >= u1:
        return 0.0
    x = (v - u0) / (u1 - u0)
    slope = 6.0 * x * (1.0 - x) / (u1 - u0)
    return slope if u < 0.5 else -slope


C2_PARALLEL = 0.95
"""cos² of the angle between two edges beyond which the vertex terms alone carry their contact."""
C2_CROSSED = 0.85
"""cos² below which an edge–edge crossing counts fully."""


@numba.njit(cache=True)
def fade_parallel(c2):
    """Weight of an edge–edge contact by the edges' cos² θ: 1 below C2_CROSSED, 0 beyond C2_PARALLEL."""
    if c2 <= C2_CROSSED:
        return 1.0
    if c2 >= C2_PARALLEL:
        return 0.0
    x = (C2_PARALLEL - c2) / (C2_PARALLEL - C2_CROSSED)
    return x * x * (3.0 - 2.0 * x)


@numba.njit(cache=True)
def fade_parallel_slope(c2):
    """d fade_parallel / d cos²."""
    if c2 <= C2_CROSSED or c2 >= C2_PARALLEL:
        return 0.0
    x = (C2_PARALLEL - c2) / (C2_PARALLEL - C2_CROSSED)
    return -6.0 * x * (1.0 - x) / (C2_PARALLEL - C2_CROSSED)


@numba.njit(cache=True)
def _outcode(px, py, pz, lim):
    c = 0
    if px > lim:
        c |= 1
    elif px < -lim:
        c |= 2
    if py > lim:
        c |= 4
    elif py < -lim:
        c |= 8
    if pz > lim:
        c |= 16
    elif pz < -lim:
        c |= 32
    return c


def _edge_ends_of(e: int) -> tuple[int, int]:
    """The vertices (numbered as in vertex_lab) at the ends of edge e: e // 4 its direction, bits 0
    and 1 of e % 4 the signs of its next two coordinates."""
    a, m = e // 4, e % 4
    base = ((m & 1) << ((a + 1) % 3)) | (((m >> 1) & 1) << ((a + 2) % 3))
    return base, base | (1 << a)


EDGE_END = np.array([_edge_ends_of(e) for e in range(12)], dtype=np.int64)
"""EDGE_END[e] = the two vertices of edge e (a table: computing them was a sizeable part of the edge
culls)."""


@numba.njit(cache=True)
def _edge_ends(e):
    return EDGE_END[e, 0], EDGE_END[e, 1]


@numba.njit(cache=True)
def _corners(out, a, c, e0, e1, e2):
    """Coordinate a of the 8 points c ± e0 ± e1 ± e2 (the signs of e0, e1, e2 the bits 0, 1, 2 of the
    row), each summed left to right: ((c ± e0) ± e1) ± e2."""
    m0, p0 = c - e0, c + e0
    mm, pm_, mp, pp = m0 - e1, p0 - e1, m0 + e1, p0 + e1
    out[0, a], out[1, a], out[2, a], out[3, a] = mm - e2, pm_ - e2, mp - e2, pp - e2
    out[4, a], out[5, a], out[6, a], out[7, a] = mm + e2, pm_ + e2, mp + e2, pp + e2


@numba.njit(cache=True)
def vertex_lab(i, k, pos, R, h):
    """Lab-frame centre (m) of vertex k of cube i: bit k&1, k>>1&1, k>>2&1 set the sign of its x, y, z
    in the cube's frame. Computed where needed rather than stored for every cube each step: only
    the few cubes touching a plane and the vertices in contact use it."""
    vx = h * (2.0 * (k & 1) - 1.0)
    vy = h * (2.0 * ((k >> 1) & 1) - 1.0)
    vz = h * (2.0 * ((k >> 2) & 1) - 1.0)
    return (pos[i, 0] + R[i, 0, 0] * vx + R[i, 0, 1] * vy + R[i, 0, 2] * vz,
            pos[i, 1] + R[i, 1, 0] * vx + R[i, 1, 1] * vy + R[i, 1, 2] * vz,
            pos[i, 2] + R[i, 2, 0] * vx + R[i, 2, 1] * vy + R[i, 2, 2] * vz)


@numba.njit(cache=True)
def pair_block(p_lo, p_hi, pairs, pos, vel, omg, R, ext, prm, dt, vhist, ekey, ehist, pact,
               pf, pti, ptj, pov, pen, travel, pgap):
    """All contacts of the listed pairs p_lo ≤ p < p_hi (cubes i < j, pair slot p): writes the force
    on i (pf[p], N), the torques on i and j (pti[p], ptj[p], N m), the largest overlap seen (pov[p],
    running max, m) and the elastic energy (pen[p], J). Race-free: it writes only its pairs' slots.
    (One call per block of pairs: a call with this many array arguments costs about as much as a
    pair's contact tests.)

    Separation certificates: travel[c] = (T, T + w), T the farthest any point of cube c's skeleton can
    have moved since the certificates began (m, summed by the integrator), w the cube's share of the
    onset window a pair with it can need now. A pair found separated, not touching, gets pgap[p] =
    its skeletons' gap along the separating axis, less 2 r_s, plus both cubes' T. While
    (T_i + w_i) + (T_j + w_j) < pgap[p] the gap along that axis still exceeds 2 r_s plus the pair's
    onset window, so every test would find the pair separated again, and it is skipped: the same
    forces bit for bit, without the tests. pgap -1 means unknown."""
    # per-pair scratch, reused from pair to pair (small enough to stay in L1): pm[0:9] the rotation
    # from j's frame to i's, pm[9:12] j's centre in i's frame, pm[12:15] i's centre in j's frame;
    # bloc the vertices of j in i's frame
    pm = np.empty(15)
    hm = np.empty(9)
    bloc = np.empty((8, 3))
    aloc = np.empty((8, 3))
    ebox = np.empty(6)
    vcand = np.empty((VERTEX_SLOTS, 5))  # vertex terms in reach: slot, unit normal (body frame), distance
    win = np.empty((VERTEX_SLOTS + EDGE_SLOTS, WINDOW_FIELDS))
    h = prm[P_H]
    rs = prm[P_RS]
    two_rs = 2.0 * rs
    smax, inv_m, inv_i, r_far = onset_limits(prm, dt)
    model = int(prm[P_MODEL])
    kn, kt = prm[P_KN], prm[P_KT]
    gn, gt, mu = prm[P_GN_CUBE], prm[P_GT_CUBE], prm[P_MU_CUBE]
    n_flat = prm[P_SHARE_CUBE]  # 0: dashpots fixed for a face-to-face contact
    # the pairs their certificates do not skip, first, in a tight loop of their own: with the test in
    # the big loop below, each skipped pair cost that loop's overhead
    todo = np.empty(p_hi - p_lo, dtype=np.int64)
    n_todo = 0
    for p in range(p_lo, p_hi):
        todo[n_todo] = p
        n_todo += not (travel[pairs[p, 0], 1] + travel[pairs[p, 1], 1] < pgap[p])
    # then the separating-axis tests, in a loop of their own, for the pairs found separated again
    # (the todo list compacted in place to those that are not)
    sat = np.empty((n_todo, 17))
    n_next = 0
    for q in range(n_todo):
        p = todo[q]
        i = pairs[p, 0]
        j = pairs[p, 1]
        xi0, xi1, xi2 = pos[i, 0], pos[i, 1], pos[i, 2]
        xj0, xj1, xj2 = pos[j, 0], pos[j, 1], pos[j, 2]
        c0, c1, c2 = xj0 - xi0, xj1 - xi1, xj2 - xi2
        had = pact[p]
        # lab-frame bounding boxes first (3 comparisons), then the separating-axis test on i's face
        # axes, the line of centres, j's face axes and the edge–edge axes
        reach = two_rs + smax
        smax_p = smax
        gap = max(abs(c0) - ext[i, 0] - ext[j, 0], abs(c1) - ext[i, 1] - ext[j, 1],
                  abs(c2) - ext[i, 2] - ext[j, 2])  # of the skeletons along the separating axis, m
        separated = gap > reach
        if not separated:
            smax_p = onset_reach(abs(vel[j, 0] - vel[i, 0]) + abs(vel[j, 1] - vel[i, 1])
                                 + abs(vel[j, 2] - vel[i, 2]),
                                 abs(omg[i, 0]) + abs(omg[i, 1]) + abs(omg[i, 2])
                                 + abs(omg[j, 0]) + abs(omg[j, 1]) + abs(omg[j, 2]), r_far, dt, smax)
            reach = two_rs + smax_p
            # each test computes only what it needs beyond the ones before: i's face axis a the centre's
            # coordinate a in i's frame and row a of the relative rotation (most of the pairs that
            # reach here, lattice neighbours with a gap, are separated along i's first or second axis)
            for a in range(3):
                pm[9 + a] = R[i, 0, a] * c0 + R[i, 1, a] * c1 + R[i, 2, a] * c2
                for b in range(3):
                    pm[3 * a + b] = (R[i, 0, a] * R[j, 0, b] + R[i, 1, a] * R[j, 1, b]
                                     + R[i, 2, a] * R[j, 2, b])
                rb = h * (abs(pm[3 * a + 0]) + abs(pm[3 * a + 1]) + abs(pm[3 * a + 2]))
                gap = abs(pm[9 + a]) - h - rb
                if gap > reach:
                    separated = True
                    break
        if not separated:
            for a in range(3):
                pm[12 + a] = -(R[j, 0, a] * c0 + R[j, 1, a] * c1 + R[j, 2, a] * c2)
            # the line of centres: it separates diagonal lattice neighbours (√2 d apart), which pass all
            # 6 face axes. Each core projects h Σ|c·e_k|/|c| on it.
            cc = c0 * c0 + c1 * c1 + c2 * c2
            proj = h * (abs(pm[9]) + abs(pm[10]) + abs(pm[11])
                        + abs(pm[12]) + abs(pm[13]) + abs(pm[14]))
            rc = math.sqrt(cc)
            separated = cc > proj + reach * rc
            if separated:
                gap = rc - proj / rc
        if not separated:
            for a in range(3):
                ra = h * (abs(pm[a]) + abs(pm[3 + a]) + abs(pm[6 + a]))
                gap = abs(pm[12 + a]) - h - ra
                if gap > reach:
                    separated = True
                    break
        if not separated and had == 0:
            # the 9 axes e_a × f_b (an edge direction of each core): most of the pairs left that touch
            # nowhere (cubes tilted past each other, edges apart) are separated along one of them. A
            # margin of 1e-12 m over the rounding keeps every pair that any vertex or edge term could
            # reach; axes of nearly parallel edges (|e_a × f_b|² < 1e-6) are left to the face axes.
            # Pairs that touched in the last step mostly still do: for them the test would cost more
            # than it saves (skipping it changes nothing but the work done).
            for a in range(3):
                a1 = (a + 1) % 3
                a2 = (a + 2) % 3
                for b in range(3):
                    s2 = 1.0 - pm[3 * a + b] * pm[3 * a + b]
                    if s2 < 1e-6:
                        continue
                    b1 = (b + 1) % 3
                    b2 = (b + 2) % 3
                    tl = pm[9 + a2] * pm[3 * a1 + b] - pm[9 + a1] * pm[3 * a2 + b]
                    rr = h * (abs(pm[3 * a1 + b]) + abs(pm[3 * a2 + b])
                              + abs(pm[3 * a + b1]) + abs(pm[3 * a + b2]))
                    rl = math.sqrt(s2)
                    if abs(tl) > rr + reach * rl + 1e-12:
                        separated = True
                        gap = (abs(tl) - rr - 1e-12) / rl
                        break
                if separated:
                    break
        if separated:
            if had:
                for a in range(3):
                    pf[p, a] = 0.0
                    pti[p, a] = 0.0
                    ptj[p, a] = 0.0
                pen[p] = 0.0
                for s in range(vhist.shape[1]):
                    for a in range(3):
                        vhist[p, s, a] = 0.0
                for s in range(EDGE_SLOTS):
                    ekey[p, s] = -1
                    for a in range(3):
                        ehist[p, s, a] = 0.0
                pact[p] = 0
            # 1e-9 m covers the rounding of the gap and of the travel sums many times over
            pgap[p] = gap - two_rs - 1e-9 + travel[i, 0] + travel[j, 0]
            continue
        # kept for the contacts' loop: the tests' scratch, the pair's onset window and reach
        todo[n_next] = p
        for a in range(15):
            sat[n_next, a] = pm[a]
        sat[n_next, 15] = smax_p
        sat[n_next, 16] = reach
        n_next += 1
    # the contacts of the pairs the tests did not separate, in a loop of their own: in one loop with
    # the tests, each of the ~375 pairs a step found separated again paid this loop's overhead
    for q in range(n_next):
        p = todo[q]
        i = pairs[p, 0]
        j = pairs[p, 1]
        xi0, xi1, xi2 = pos[i, 0], pos[i, 1], pos[i, 2]
        xj0, xj1, xj2 = pos[j, 0], pos[j, 1], pos[j, 2]
        had = pact[p]
        for a in range(15):
            pm[a] = sat[q, a]
        smax_p = sat[q, 15]
        reach = sat[q, 16]
        vi0, vi1, vi2 = vel[i, 0], vel[i, 1], vel[i, 2]
        vj0, vj1, vj2 = vel[j, 0], vel[j, 1], vel[j, 2]
        wi0, wi1, wi2 = omg[i, 0], omg[i, 1], omg[i, 2]
        wj0, wj1, wj2 = omg[j, 0], omg[j, 1], omg[j, 2]
        fi0 = fi1 = fi2 = 0.0
        ti0 = ti1 = ti2 = 0.0
        tj0 = tj1 = tj2 = 0.0
        ovmax = pov[p]
        energy = 0.0
        active = 0
        nwin = 0
        code_lim = h + reach
        codes_a = 0  # 6-bit outcodes of i's vertices in j's frame, packed
        codes_b = 0  # of j's vertices in i's frame
        # vertex terms in two passes: the geometry of all 16 first (vcand), so that with shared
        # contacts the dashpots know how many vertices of the pair touch before any force is made
        nvc = 0
        touching_now = 0
        # h times the rotation's entries: a vertex (±h, ±h, ±h) of one cube in the other's frame is its
        # centre plus or minus these, the same numbers as the products with ±h (a sign flip is exact)
        for a in range(9):
            hm[a] = h * pm[a]
        for a in range(3):
            # vertex k = (±h, ±h, ±h), bits k&1, k>>1&1, k>>2&1 the signs, of j in i's frame (bloc) and
            # of i in j's frame (aloc): the centre plus or minus h times row a (column a) of the relative
            # rotation, the three terms added in that order, sharing the partial sums
            _corners(bloc, a, pm[9 + a], hm[3 * a], hm[3 * a + 1], hm[3 * a + 2])
            _corners(aloc, a, pm[12 + a], hm[a], hm[3 + a], hm[6 + a])
        for side in range(2):
            # side 0: vertices of j on i's shape (frame of i); side 1: vertices of i on j's shape
            for k in range(8):
                if side == 0:
                    px, py, pz = bloc[k, 0], bloc[k, 1], bloc[k, 2]
                    code = _outcode(px, py, pz, code_lim)
                    codes_b |= code << (6 * k)
                else:
                    px, py, pz = aloc[k, 0], aloc[k, 1], aloc[k, 2]
                    code = _outcode(px, py, pz, code_lim)
                    codes_a |= code << (6 * k)
                slot = side * 8 + k
                touching = code == 0  # within code_lim of the core on all three axes
                if touching:
                    qx, qy, qz = closest_on_shape(px, py, pz, h, model)
                    dx, dy, dz = px - qx, py - qy, pz - qz
                    d2 = dx * dx + dy * dy + dz * dz
                    touching = d2 < reach * reach
                if not touching:
                    if (had >> slot) & 1:
                        vhist[p, slot, 0] = 0.0
                        vhist[p, slot, 1] = 0.0
                        vhist[p, slot, 2] = 0.0
                    continue
                if d2 < 1e-30:
                    # vertex centre on the other's skeleton: far beyond any sane overlap, reported upstream
                    active |= 1 << slot
                    ovmax = max(ovmax, two_rs)
                    continue
                dist = math.sqrt(d2)
                inv = 1.0 / dist  # one division, not three: the divider is the slowest unit here
                vcand[nvc, 0] = slot
                vcand[nvc, 1] = dx * inv
                vcand[nvc, 2] = dy * inv
                vcand[nvc, 3] = dz * inv
                vcand[nvc, 4] = dist
                nvc += 1
                if dist < two_rs + smax_p:  # in contact or within its onset window
                    touching_now += 1
        gn_p, gt_p = gn, gt
        if n_flat > 0.0:
            # shared contacts: the pair's dashpots in parallel keep the damping ratio of one contact,
            # whatever the number touching (the vertices now, the edge crossings of the last step)
            for sl in range(EDGE_SLOTS):
                if ekey[p, sl] >= 0:
                    touching_now += 1
            share = math.sqrt(n_flat / max(touching_now, 1))
            gn_p, gt_p = gn * share, gt * share
        for c in range(nvc):
            slot = int(vcand[c, 0])
            side = slot // 8
            k = slot % 8
            lx, ly, lz, dist = vcand[c, 1], vcand[c, 2], vcand[c, 3], vcand[c, 4]
            delta = two_rs - dist
            ovmax = max(ovmax, delta)
            if side == 0:
                # normal from i's shape to j's vertex, in the lab frame; force on j
                nx = R[i, 0, 0] * lx + R[i, 0, 1] * ly + R[i, 0, 2] * lz
                ny = R[i, 1, 0] * lx + R[i, 1, 1] * ly + R[i, 1, 2] * lz
                nz = R[i, 2, 0] * lx + R[i, 2, 1] * ly + R[i, 2, 2] * lz
                wx, wy, wz = vertex_lab(j, k, pos, R, h)
                cx = wx - 0.5 * dist * nx
                cy = wy - 0.5 * dist * ny
                cz = wz - 0.5 * dist * nz
                fx, fy, fz, en, pot, fn, vn = contact_force(nx, ny, nz, cx, cy, cz, delta, 1.0,
                                               xi0, xi1, xi2, vi0, vi1, vi2, wi0, wi1, wi2,
                                               xj0, xj1, xj2, vj0, vj1, vj2, wj0, wj1, wj2,
                                               kn, gn_p, kt, gt_p, mu, dt, vhist, p, slot,
                                               inv_m, inv_i, inv_m, inv_i, smax_p)
                fx, fy, fz = -fx, -fy, -fz  # on i
            else:
                nx = R[j, 0, 0] * lx + R[j, 0, 1] * ly + R[j, 0, 2] * lz
                ny = R[j, 1, 0] * lx + R[j, 1, 1] * ly + R[j, 1, 2] * lz
                nz = R[j, 2, 0] * lx + R[j, 2, 1] * ly + R[j, 2, 2] * lz
                wx, wy, wz = vertex_lab(i, k, pos, R, h)
                cx = wx - 0.5 * dist * nx
                cy = wy - 0.5 * dist * ny
                cz = wz - 0.5 * dist * nz
                fx, fy, fz, en, pot, fn, vn = contact_force(nx, ny, nz, cx, cy, cz, delta, 1.0,
                                               xj0, xj1, xj2, vj0, vj1, vj2, wj0, wj1, wj2,
                                               xi0, xi1, xi2, vi0, vi1, vi2, wi0, wi1, wi2,
                                               kn, gn_p, kt, gt_p, mu, dt, vhist, p, slot,
                                               inv_m, inv_i, inv_m, inv_i, smax_p)
            if pot == 0.0:
                continue  # within reach but not closing fast enough to feel the spring
            if delta < smax_p:
                nwin = window_record(win, nwin, nx, ny, nz, cx, cy, cz, delta, 1.0, fn, vn,
                                     1.0 if side == 0 else -1.0, gn_p)
            active |= 1 << slot
            energy += en
            fi0 += fx
            fi1 += fy
            fi2 += fz
            ri0, ri1, ri2 = cx - xi0, cy - xi1, cz - xi2
            rj0, rj1, rj2 = cx - xj0, cy - xj1, cz - xj2
            ti0, ti1, ti2 = moment(ti0, ti1, ti2, ri0, ri1, ri2, fx, fy, fz)
            tj0, tj1, tj2 = moment(tj0, tj1, tj2, rj0, rj1, rj2, -fx, -fy, -fz)

        # edge–edge crossings, in i's frame (its edges are axis-aligned there)
        u0, u1 = prm[P_FADE0], prm[P_FADE1]
        touched = 0
        interior = h - 2.0 * h * u0
        interior_t = interior + 1e-12
        aa = 4.0 * h * h  # |i's edge|²
        inv_aa = 1.0 / aa
        cand_a = 0  # i's edges that may reach j's core (not both ends beyond one face of it)
        cand_b = 0
        for e in range(12):
            k0, k1 = _edge_ends(e)
            if not ((codes_a >> (6 * k0)) & (codes_a >> (6 * k1)) & 63):
                cand_a |= 1 << e
            if not ((codes_b >> (6 * k0)) & (codes_b >> (6 * k1)) & 63):
                cand_b |= 1 << e
        if cand_a == 0:
            cand_b = 0
        for eb in range(12):
            if not (cand_b >> eb) & 1:
                continue
            kb0, kb1 = _edge_ends(eb)
            bax = eb // 4
            q00, q01, q02 = bloc[kb0, 0], bloc[kb0, 1], bloc[kb0, 2]
            d20, d21, d22 = bloc[kb1, 0] - q00, bloc[kb1, 1] - q01, bloc[kb1, 2] - q02
            for a in range(3):  # the edge's bounding box in i's frame, for every edge of i
                ebox[a] = min(bloc[kb0, a], bloc[kb1, a])
                ebox[3 + a] = max(bloc[kb0, a], bloc[kb1, a])
            ee = inv_ee = inv_aaee = -1.0  # made when the first of i's edges gets past the culls
            # i's edges that pass the culls, as a mask: per direction aax, not nearly parallel to j's
            # edge, j's edge box not beyond i's ends along aax, and for each of the 4 edges (bit 0 of
            # m: the sign of its first other coordinate f1, bit 1: of f2) the box within reach of it.
            # Bits, not a branch per edge: the branches were mispredicted more often than not.
            emask = 0
            for aax in range(3):
                if pm[3 * aax + bax] ** 2 >= C2_PARALLEL:
                    continue
                if ebox[aax] > interior or ebox[3 + aax] < -interior:
                    continue
                lo1, hi1 = ebox[(aax + 1) % 3], ebox[3 + (aax + 1) % 3]
                lo2, hi2 = ebox[(aax + 2) % 3], ebox[3 + (aax + 2) % 3]
                m1 = int(not (lo1 > -h + reach or hi1 < -h - reach))  # f1 = -h
                p1 = int(not (lo1 > h + reach or hi1 < h - reach))  # f1 = +h
                m2 = int(not (lo2 > -h + reach or hi2 < -h - reach))
                p2 = int(not (lo2 > h + reach or hi2 < h - reach))
                emask |= ((m1 & m2) | ((p1 & m2) << 1) | ((m1 & p2) << 2) | ((p1 & p2) << 3)) << (4 * aax)
            emask &= cand_a
            if emask == 0:
                continue
            for ea in range(12):
                if not (emask >> ea) & 1:
                    continue
                # i's edge with both ends beyond one of j's planes ±(interior + 1e-12 m) along j's edge:
                # the closest points' t (that coordinate, rescaled) lies within u0 of the edge's end,
                # and the crossing's weight is 0, well clear of the rounding of t
                ka0, ka1 = _edge_ends(ea)
                ta, tb = aloc[ka0, bax], aloc[ka1, bax]
                if min(ta, tb) > interior_t or max(ta, tb) < -interior_t:
                    continue
                aax = ea // 4
                m = ea % 4
                f1 = h * (2.0 * (m & 1) - 1.0)
                f2 = h * (2.0 * ((m >> 1) & 1) - 1.0)
                # closest points of P(s) = P0 + s d1 (i's edge) and Q(t) = Q0 + t d2 (j's edge)
                if aax == 0:
                    pa0, pa1, pa2 = -h, f1, f2
                elif aax == 1:
                    pa0, pa1, pa2 = f2, -h, f1
                else:
                    pa0, pa1, pa2 = f1, f2, -h
                r0, r1, r2 = pa0 - q00, pa1 - q01, pa2 - q02
                if inv_ee < 0.0:
                    ee = d20 * d20 + d21 * d21 + d22 * d22
                    inv_ee = 1.0 / ee
                    inv_aaee = inv_aa * inv_ee
                if aax == 0:
                    bb = 2.0 * h * d20
                    cc = 2.0 * h * r0
                elif aax == 1:
                    bb = 2.0 * h * d21
                    cc = 2.0 * h * r1
                else:
                    bb = 2.0 * h * d22
                    cc = 2.0 * h * r2
                ff = d20 * r0 + d21 * r1 + d22 * r2
                den = aa * ee - bb * bb
                iden = 1.0 / den
                s = min(max((bb * ff - cc * ee) * iden, 0.0), 1.0)
                t = (bb * s + ff) * inv_ee
                if t < 0.0:
                    t = 0.0
                    s = min(max(-cc * inv_aa, 0.0), 1.0)
                elif t > 1.0:
                    t = 1.0
                    s = min(max((bb - cc) * inv_aa, 0.0), 1.0)
                ws = fade(s, u0, u1)
                wt = fade(t, u0, u1)
                cos2 = bb * bb * inv_aaee
                wc = fade_parallel(cos2)
                w = ws * wt * wc
                if w == 0.0:
                    continue
                p00, p01, p02 = pa0, pa1, pa2
                if aax == 0:
                    pa0 += 2.0 * h * s
                elif aax == 1:
                    pa1 += 2.0 * h * s
                else:
                    pa2 += 2.0 * h * s
                dx = q00 + t * d20 - pa0
                dy = q01 + t * d21 - pa1
                dz = q02 + t * d22 - pa2
                d2 = dx * dx + dy * dy + dz * dz
                if d2 >= reach * reach:
                    continue
                active |= 1 << 16
                if d2 < 1e-30:
                    ovmax = max(ovmax, two_rs)
                    continue
                dist = math.sqrt(d2)
                delta = two_rs - dist
                ovmax = max(ovmax, delta)
                key = ea * 12 + eb
                slot = -1
                free = -1
                for sl in range(EDGE_SLOTS):
                    if ekey[p, sl] == key:
                        slot = sl
                        break
                    if free < 0 and ekey[p, sl] < 0:
                        free = sl
                if slot < 0:
                    if free < 0:
                        continue  # more crossings than slots: cannot happen for two convex cubes
                    slot = free
                    ekey[p, slot] = key
                    ehist[p, slot, 0] = 0.0
                    ehist[p, slot, 1] = 0.0
                    ehist[p, slot, 2] = 0.0
                touched |= 1 << slot
                inv = 1.0 / dist
                lx, ly, lz = dx * inv, dy * inv, dz * inv
                nx = R[i, 0, 0] * lx + R[i, 0, 1] * ly + R[i, 0, 2] * lz
                ny = R[i, 1, 0] * lx + R[i, 1, 1] * ly + R[i, 1, 2] * lz
                nz = R[i, 2, 0] * lx + R[i, 2, 1] * ly + R[i, 2, 2] * lz
                mx, my, mz = pa0 + 0.5 * dx, pa1 + 0.5 * dy, pa2 + 0.5 * dz
                cx = xi0 + R[i, 0, 0] * mx + R[i, 0, 1] * my + R[i, 0, 2] * mz
                cy = xi1 + R[i, 1, 0] * mx + R[i, 1, 1] * my + R[i, 1, 2] * mz
                cz = xi2 + R[i, 2, 0] * mx + R[i, 2, 1] * my + R[i, 2, 2] * mz
                fx, fy, fz, en, pot, fn, vn = contact_force(nx, ny, nz, cx, cy, cz, delta, w,
                                                    xi0, xi1, xi2, vi0, vi1, vi2, wi0, wi1, wi2,
                                                    xj0, xj1, xj2, vj0, vj1, vj2, wj0, wj1, wj2,
                                                    kn, gn_p, kt, gt_p, mu, dt, ehist, p, slot,
                                                    inv_m, inv_i, inv_m, inv_i, smax_p)
                if pot == 0.0:
                    continue
                if delta < smax_p:
                    nwin = window_record(win, nwin, nx, ny, nz, cx, cy, cz, delta, w, fn, vn, 1.0, gn_p)
                fx, fy, fz = -fx, -fy, -fz
                energy += en
                fi0 += fx
                fi1 += fy
                fi2 += fz
                ri0, ri1, ri2 = cx - xi0, cy - xi1, cz - xi2
                rj0, rj1, rj2 = cx - xj0, cy - xj1, cz - xj2
                ti0, ti1, ti2 = moment(ti0, ti1, ti2, ri0, ri1, ri2, fx, fy, fz)
                tj0, tj1, tj2 = moment(tj0, tj1, tj2, rj0, rj1, rj2, -fx, -fy, -fz)
                # The weight's own gradient: U = w(s) w(t) w_c(cos²) ½ k δ² with s, t the closest-point
                # parameters of the two edge lines. -∇U adds forces and torques on both cubes so that
                # the edge term conserves energy (and momentum) like the vertex terms. Frame of i.
                qe = kn * pot
                dws = fade_slope(s, u0, u1) * wt * wc * qe
                dwt = ws * fade_slope(t, u0, u1) * wc * qe
                dwc = ws * wt * fade_parallel_slope(cos2) * qe
                u0x, u0y, u0z = 0.0, 0.0, 0.0
                if aax == 0:
                    u0x = 2.0 * h
                elif aax == 1:
                    u0y = 2.0 * h
                else:
                    u0z = 2.0 * h
                a_, b_, c_, d1, e1 = aa, bb, ee, cc, ff
                # ∇ s and ∇ t with respect to P0 (start of i's edge), u (its vector), v (j's edge vector)
                gps0 = (b_ * d20 - c_ * u0x) * iden
                gps1 = (b_ * d21 - c_ * u0y) * iden
                gps2 = (b_ * d22 - c_ * u0z) * iden
                gpt0 = (a_ * d20 - b_ * u0x) * iden
                gpt1 = (a_ * d21 - b_ * u0y) * iden
                gpt2 = (a_ * d22 - b_ * u0z) * iden
                gus0 = ((e1 * d20 - c_ * r0) - s * (2 * c_ * u0x - 2 * b_ * d20)) * iden
                gus1 = ((e1 * d21 - c_ * r1) - s * (2 * c_ * u0y - 2 * b_ * d21)) * iden
                gus2 = ((e1 * d22 - c_ * r2) - s * (2 * c_ * u0z - 2 * b_ * d22)) * iden
                gut0 = ((2 * e1 * u0x - d1 * d20 - b_ * r0) - t * (2 * c_ * u0x - 2 * b_ * d20)) * iden
                gut1 = ((2 * e1 * u0y - d1 * d21 - b_ * r1) - t * (2 * c_ * u0y - 2 * b_ * d21)) * iden
                gut2 = ((2 * e1 * u0z - d1 * d22 - b_ * r2) - t * (2 * c_ * u0z - 2 * b_ * d22)) * iden
                gvs0 = ((e1 * u0x + b_ * r0 - 2 * d1 * d20) - s * (2 * a_ * d20 - 2 * b_ * u0x)) * iden
                gvs1 = ((e1 * u0y + b_ * r1 - 2 * d1 * d21) - s * (2 * a_ * d21 - 2 * b_ * u0y)) * iden
                gvs2 = ((e1 * u0z + b_ * r2 - 2 * d1 * d22) - s * (2 * a_ * d22 - 2 * b_ * u0z)) * iden
                gvt0 = ((a_ * r0 - d1 * u0x) - t * (2 * a_ * d20 - 2 * b_ * u0x)) * iden
                gvt1 = ((a_ * r1 - d1 * u0y) - t * (2 * a_ * d21 - 2 * b_ * u0y)) * iden
                gvt2 = ((a_ * r2 - d1 * u0z) - t * (2 * a_ * d22 - 2 * b_ * u0z)) * iden
                ic = 2.0 * b_ * inv_aaee  # ∇_u cos² = ic v, ∇_v cos² = ic u
                gP0 = dws * gps0 + dwt * gpt0
                gP1 = dws * gps1 + dwt * gpt1
                gP2 = dws * gps2 + dwt * gpt2
                gU0 = dws * gus0 + dwt * gut0 + dwc * ic * d20
                gU1 = dws * gus1 + dwt * gut1 + dwc * ic * d21
                gU2 = dws * gus2 + dwt * gut2 + dwc * ic * d22
                gV0 = dws * gvs0 + dwt * gvt0 + dwc * ic * u0x
                gV1 = dws * gvs1 + dwt * gvt1 + dwc * ic * u0y
                gV2 = dws * gvs2 + dwt * gvt2 + dwc * ic * u0z
                # force on i: -∇_P0 U (moving i moves P0); on j: +∇_P0 U (moving j moves Q0 = -P0)
                # torque on i about its centre: -(P0 × ∇_P0 U + u × ∇_u U); on j about its centre
                # (at cA in i's frame): -((Q0 - cA) × ∇_Q0 U + v × ∇_v U), ∇_Q0 U = -∇_P0 U
                ta0 = -((p01 * gP2 - p02 * gP1) + (u0y * gU2 - u0z * gU1))
                ta1 = -((p02 * gP0 - p00 * gP2) + (u0z * gU0 - u0x * gU2))
                ta2 = -((p00 * gP1 - p01 * gP0) + (u0x * gU1 - u0y * gU0))
                s0, s1, s2 = q00 - pm[9], q01 - pm[10], q02 - pm[11]
                tb0 = -((-(s1 * gP2 - s2 * gP1)) + (d21 * gV2 - d22 * gV1))
                tb1 = -((-(s2 * gP0 - s0 * gP2)) + (d22 * gV0 - d20 * gV2))
                tb2 = -((-(s0 * gP1 - s1 * gP0)) + (d20 * gV1 - d21 * gV0))
                for a in range(3):
                    fi_a = -(R[i, a, 0] * gP0 + R[i, a, 1] * gP1 + R[i, a, 2] * gP2)
                    if a == 0:
                        fi0 += fi_a
                    elif a == 1:
                        fi1 += fi_a
                    else:
                        fi2 += fi_a
                ti0 += R[i, 0, 0] * ta0 + R[i, 0, 1] * ta1 + R[i, 0, 2] * ta2
                ti1 += R[i, 1, 0] * ta0 + R[i, 1, 1] * ta1 + R[i, 1, 2] * ta2
                ti2 += R[i, 2, 0] * ta0 + R[i, 2, 1] * ta1 + R[i, 2, 2] * ta2
                tj0 += R[i, 0, 0] * tb0 + R[i, 0, 1] * tb1 + R[i, 0, 2] * tb2
                tj1 += R[i, 1, 0] * tb0 + R[i, 1, 1] * tb1 + R[i, 1, 2] * tb2
                tj2 += R[i, 2, 0] * tb0 + R[i, 2, 1] * tb1 + R[i, 2, 2] * tb2
        for sl in range(EDGE_SLOTS):
            if (had >> 16) & 1 and ekey[p, sl] >= 0 and not (touched >> sl) & 1:
                ekey[p, sl] = -1
                ehist[p, sl, 0] = 0.0
                ehist[p, sl, 1] = 0.0
                ehist[p, sl, 2] = 0.0
        if nwin > 0:
            # second pass over the contacts near their onset: the closing rate advanced by the pair's
            # whole first-pass force (i gets fi, j gets -fi) instead of each contact's own
            fa0, fa1, fa2, ta0, ta1, ta2 = fi0, fi1, fi2, ti0, ti1, ti2
            tb0, tb1, tb2 = tj0, tj1, tj2
            for k in range(nwin):
                nx, ny, nz = win[k, 0], win[k, 1], win[k, 2]
                ri0, ri1, ri2 = win[k, 3] - xi0, win[k, 4] - xi1, win[k, 5] - xi2
                rj0, rj1, rj2 = win[k, 3] - xj0, win[k, 4] - xj1, win[k, 5] - xj2
                flip = win[k, 10]
                accel = flip * (point_accel_n(-fa0, -fa1, -fa2, tb0, tb1, tb2, rj0, rj1, rj2,
                                              nx, ny, nz, inv_m, inv_i)
                                - point_accel_n(fa0, fa1, fa2, ta0, ta1, ta2, ri0, ri1, ri2,
                                                nx, ny, nz, inv_m, inv_i))
                d = -flip * window_change(win, k, accel, kn, dt, smax_p)
                fx, fy, fz = d * nx, d * ny, d * nz  # on i
                fi0 += fx
                fi1 += fy
                fi2 += fz
                ti0, ti1, ti2 = moment(ti0, ti1, ti2, ri0, ri1, ri2, fx, fy, fz)
                tj0, tj1, tj2 = moment(tj0, tj1, tj2, rj0, rj1, rj2, -fx, -fy, -fz)
        pf[p, 0], pf[p, 1], pf[p, 2] = fi0, fi1, fi2
        pti[p, 0], pti[p, 1], pti[p, 2] = ti0, ti1, ti2
        ptj[p, 0], ptj[p, 1], ptj[p, 2] = tj0, tj1, tj2
        pov[p] = ovmax
        pen[p] = energy
        pact[p] = active


@numba.njit(cache=True)
def wall_block(c_lo, c_hi, pos, vel, omg, R, ext, prm, dt, zf, vf, whist, wact, wov, frc, trq, wen):
    """Vertex spheres of cubes c_lo ≤ i < c_hi against the floor (height zf m, velocity vf m/s) and the
    4 walls: writes the force (frc[i], N), torque (trq[i], N m) and elastic energy (wen[i], J) and
    updates wov[i] (running max overlap, m) and wact[i] (bit 5 k + plane: vertex k touches the plane;
    only those slots' histories can be non-zero, so only they need clearing when contact ends)."""
    rs = prm[P_RS]
    h = prm[P_H]
    kn, kt = prm[P_KN], prm[P_KT_WALL]
    gn, gt, mu = prm[P_GN_WALL], prm[P_GT_WALL], prm[P_MU_WALL]
    lx, ly = prm[P_LX], prm[P_LY]
    walls = prm[P_WALLS] > 0.5
    smax, inv_m, inv_i, r_far = onset_limits(prm, dt)
    mg0, mg1, mg2 = prm[P_MASS] * prm[P_GX], prm[P_MASS] * prm[P_GY], prm[P_MASS] * prm[P_GZ]
    win = np.empty((WALL_SLOTS, WINDOW_FIELDS))
    n_flat = prm[P_SHARE_WALL]  # 0: dashpots fixed for a cube flat on a plane
    share = np.ones(5)  # per plane: the dashpot scale of shared contacts
    touching = np.zeros(5)
    for i in range(c_lo, c_hi):
        x0, x1, x2 = pos[i, 0], pos[i, 1], pos[i, 2]
        v0, v1, v2 = vel[i, 0], vel[i, 1], vel[i, 2]
        w0, w1, w2 = omg[i, 0], omg[i, 1], omg[i, 2]
        # the floor moves at vf along z; walls stand still
        smax_c = onset_reach(abs(v0) + abs(v1) + abs(v2 - vf), abs(w0) + abs(w1) + abs(w2), r_far, dt, smax)
        f0 = f1 = f2 = 0.0
        t0 = t1 = t2 = 0.0
        energy = 0.0
        ovmax = wov[i]
        had = wact[i]
        active = 0
        nwin = 0
        ex, ey, ez = ext[i, 0] + rs + smax_c, ext[i, 1] + rs + smax_c, ext[i, 2] + rs + smax_c
        reach = 0  # planes the cube's bounding box touches
        if x2 - ez < zf:
            reach |= 1
        if walls:
            if x0 - ex < 0.0:
                reach |= 2
            if x0 + ex > lx:
                reach |= 4
            if x1 - ey < 0.0:
                reach |= 8
            if x1 + ey > ly:
                reach |= 16
        if reach == 0:
            # in flight, clear of every plane (most cubes of a hot layer): nothing but stale histories
            if had:
                for slot in range(WALL_SLOTS):
                    if (had >> slot) & 1:
                        whist[i, slot, 0] = 0.0
                        whist[i, slot, 1] = 0.0
                        whist[i, slot, 2] = 0.0
            wact[i] = 0
            frc[i, 0] = frc[i, 1] = frc[i, 2] = 0.0
            trq[i, 0] = trq[i, 1] = trq[i, 2] = 0.0
            wen[i] = 0.0
            continue
        if n_flat > 0.0:
            # shared contacts: count each plane's touching vertices first, so that their dashpots in
            # parallel keep the damping ratio of one contact, flat, on an edge or on a vertex
            touching[:] = 0.0
            for k in range(8):
                px, py, pz = vertex_lab(i, k, pos, R, h)
                if (reach & 1) and pz - zf < rs + smax_c:
                    touching[0] += 1.0
                if walls:
                    if (reach >> 1) & 1 and px < rs + smax_c:
                        touching[1] += 1.0
                    if (reach >> 2) & 1 and lx - px < rs + smax_c:
                        touching[2] += 1.0
                    if (reach >> 3) & 1 and py < rs + smax_c:
                        touching[3] += 1.0
                    if (reach >> 4) & 1 and ly - py < rs + smax_c:
                        touching[4] += 1.0
            for plane in range(5):
                share[plane] = math.sqrt(n_flat / max(touching[plane], 1.0))
        for k in range(8):
            px, py, pz = vertex_lab(i, k, pos, R, h)
            for plane in range(5):
                slot = 5 * k + plane
                if not (reach >> plane) & 1:
                    if (had >> slot) & 1:
                        whist[i, slot, 0] = 0.0
                        whist[i, slot, 1] = 0.0
                        whist[i, slot, 2] = 0.0
                    continue
                nx = ny = nz = 0.0
                pv = 0.0
                if plane == 0:
                    delta = rs - (pz - zf)
                    nz = 1.0
                    pv = vf
                    cx, cy, cz = px, py, zf
                elif not walls:
                    delta = -1.0
                    cx = cy = cz = 0.0
                elif plane == 1:
                    delta = rs - px
                    nx = 1.0
                    cx, cy, cz = 0.0, py, pz
                elif plane == 2:
                    delta = rs - (lx - px)
                    nx = -1.0
                    cx, cy, cz = lx, py, pz
                elif plane == 3:
                    delta = rs - py
                    ny = 1.0
                    cx, cy, cz = px, 0.0, pz
                else:
                    delta = rs - (ly - py)
                    ny = -1.0
                    cx, cy, cz = px, ly, pz
                if delta <= -smax_c:
                    if (had >> slot) & 1:
                        whist[i, slot, 0] = 0.0
                        whist[i, slot, 1] = 0.0
                        whist[i, slot, 2] = 0.0
                    continue
                ovmax = max(ovmax, delta)
                fx, fy, fz, en, pot, fn, vn = contact_force(nx, ny, nz, cx, cy, cz, delta, 1.0,
                                                    cx, cy, cz, 0.0, 0.0, pv, 0.0, 0.0, 0.0,
                                                    x0, x1, x2, v0, v1, v2, w0, w1, w2,
                                                    kn, gn * share[plane], kt, gt * share[plane], mu,
                                                    dt, whist, i, slot, 0.0, 0.0, inv_m, inv_i, smax_c)
                if pot == 0.0:
                    continue
                if delta < smax_c:
                    nwin = window_record(win, nwin, nx, ny, nz, cx, cy, cz, delta, 1.0, fn, vn, 1.0,
                                         gn * share[plane])
                active |= 1 << slot
                energy += en
                f0 += fx
                f1 += fy
                f2 += fz
                r0, r1, r2 = cx - x0, cy - x1, cz - x2
                t0, t1, t2 = moment(t0, t1, t2, r0, r1, r2, fx, fy, fz)
        if nwin > 0:
            # as in pair_block: the closing rates advanced by the cube's whole first-pass plane force and
            # gravity (the planes' own motion is exact: their velocity is taken at the step's time)
            fa0, fa1, fa2, ta0, ta1, ta2 = f0 + mg0, f1 + mg1, f2 + mg2, t0, t1, t2
            for k in range(nwin):
                nx, ny, nz = win[k, 0], win[k, 1], win[k, 2]
                r0, r1, r2 = win[k, 3] - x0, win[k, 4] - x1, win[k, 5] - x2
                accel = point_accel_n(fa0, fa1, fa2, ta0, ta1, ta2, r0, r1, r2, nx, ny, nz,
                                      inv_m, inv_i)
                d = window_change(win, k, accel, kn, dt, smax_c)
                fx, fy, fz = d * nx, d * ny, d * nz
                f0 += fx
                f1 += fy
                f2 += fz
                t0, t1, t2 = moment(t0, t1, t2, r0, r1, r2, fx, fy, fz)
        wov[i] = ovmax
        wact[i] = active
        frc[i, 0], frc[i, 1], frc[i, 2] = f0, f1, f2
        trq[i, 0], trq[i, 1], trq[i, 2] = t0, t1, t2
        wen[i] = energy


bind_cache_to_sources(globals())
