"""Velocity Verlet with quaternion rotation for rigid cubes of isotropic inertia.

A cube's inertia tensor is I·1 (I = m d²/6), so Euler's equations reduce to dω/dt = τ/I in the lab
frame with no gyroscopic term. One step of length dt:

    v += ½ dt F/m,  ω += ½ dt τ/I                     (half kick, forces of the previous step)
    x += dt v,      q ← exp(½ dt ω) ⊗ q, renormalised  (drift: rotation by the angle |ω| dt about ω)
    F, τ = forces(x, q, v, ω, t + dt)                  (contacts use the half-step velocities)
    v += ½ dt F/m,  ω += ½ dt τ/I                     (half kick)

Forces are race-free in parallel: each cube pair writes its own force slot, then each cube sums the
slots of its pairs (and its own floor and wall contacts) — the result does not depend on the number of
threads. Time is t = t_origin + step·dt, not accumulated, so a resumed run sees the same times.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from drivers.protocol import plate_state
from twin.kernels import (
    P_GX,
    P_GY,
    P_GZ,
    P_H,
    P_INERTIA,
    P_MASS,
    P_OVLIM,
    P_REBUILD,
    P_RS,
    P_VLIM,
    bind_cache_to_sources,
)
from twin.kernels.contacts import pair_block, wall_block

STATUS_OK, STATUS_BAD, STATUS_REBUILD, STATUS_OVERLAP = 0, 1, 2, 3
SQRT3 = math.sqrt(3.0)


@numba.njit(cache=True)
def _pose(i, quat, R, ext, h):
    """R[i] from the unit quaternion quat[i] = (w, x, y, z), and the half-extents ext[i] (m) of the
    lab-frame bounding box of the skeleton (add r_s for the surface)."""
    w, x, y, z = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
    r00 = 1.0 - 2.0 * (y * y + z * z)
    r01 = 2.0 * (x * y - w * z)
    r02 = 2.0 * (x * z + w * y)
    r10 = 2.0 * (x * y + w * z)
    r11 = 1.0 - 2.0 * (x * x + z * z)
    r12 = 2.0 * (y * z - w * x)
    r20 = 2.0 * (x * z - w * y)
    r21 = 2.0 * (y * z + w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    R[i, 0, 0], R[i, 0, 1], R[i, 0, 2] = r00, r01, r02
    R[i, 1, 0], R[i, 1, 1], R[i, 1, 2] = r10, r11, r12
    R[i, 2, 0], R[i, 2, 1], R[i, 2, 2] = r20, r21, r22
    ext[i, 0] = h * (abs(r00) + abs(r01) + abs(r02))
    ext[i, 1] = h * (abs(r10) + abs(r11) + abs(r12))
    ext[i, 2] = h * (abs(r20) + abs(r21) + abs(r22))


@numba.njit(cache=True)
def _cube_block(c_lo, c_hi, t_kick, dt, drift, gather, summed, pos, vel, quat, omg, frc, trq, R, ext,
                ref, nb_start, nb_entry, pf, pti, ptj, pact, prm, flags, travel):
    """Cubes c_lo ≤ c < c_hi: with ``gather``, add gravity and the cube's pair slots to its wall forces
    (already in frc, trq; with ``summed`` they are in already, see _add_pairs) and close the step with a
    half kick by t_kick s; with ``drift`` also open the next step (half kick, drift by dt, new pose,
    travel), and flag the cube if it needs a new neighbour list (2) or went too fast / NaN (1).

    Each cube's state is read once into locals and written once at the end: with every intermediate
    stored and read back, one cube's chain of dependent operations through memory kept the next from
    starting, and the loop ran at its latency."""
    m = prm[P_MASS]
    inertia = prm[P_INERTIA]
    h = prm[P_H]
    r_far = SQRT3 * h + prm[P_RS]
    vlim2 = prm[P_VLIM] * prm[P_VLIM]
    reb2 = prm[P_REBUILD] * prm[P_REBUILD]
    half = 0.5 * dt
    # the kicks' factors, each one product per component: the 12 divisions per cube and step of
    # F/m and τ/I were about 40 % of the loop's time (the divider is not pipelined)
    kick_m, kick_i = t_kick / m, t_kick / inertia
    half_m, half_i = half / m, half / inertia
    for c in range(c_lo, c_hi):
        v0, v1, v2 = vel[c, 0], vel[c, 1], vel[c, 2]
        w0, w1, w2 = omg[c, 0], omg[c, 1], omg[c, 2]
        f0, f1, f2 = frc[c, 0], frc[c, 1], frc[c, 2]
        t0, t1, t2 = trq[c, 0], trq[c, 1], trq[c, 2]
        if gather:
            if not summed:
                f0 += m * prm[P_GX]
                f1 += m * prm[P_GY]
                f2 += m * prm[P_GZ]
                for e in range(nb_start[c], nb_start[c + 1]):
                    p = nb_entry[e] >> 1
                    # most listed pairs are not touching (their slots hold zeros): one load of pact
                    # skips them instead of six scattered loads and an unpredictable branch
                    if pact[p] == 0:
                        continue
                    if nb_entry[e] & 1:
                        f0 -= pf[p, 0]
                        f1 -= pf[p, 1]
                        f2 -= pf[p, 2]
                        t0 += ptj[p, 0]
                        t1 += ptj[p, 1]
                        t2 += ptj[p, 2]
                    else:
                        f0 += pf[p, 0]
                        f1 += pf[p, 1]
                        f2 += pf[p, 2]
                        t0 += pti[p, 0]
                        t1 += pti[p, 1]
                        t2 += pti[p, 2]
                frc[c, 0], frc[c, 1], frc[c, 2] = f0, f1, f2
                trq[c, 0], trq[c, 1], trq[c, 2] = t0, t1, t2
            v0, v1, v2, w0, w1, w2 = _kick(v0, v1, v2, w0, w1, w2, f0, f1, f2, t0, t1, t2, kick_m, kick_i)
            if not drift:
                vel[c, 0], vel[c, 1], vel[c, 2] = v0, v1, v2
                omg[c, 0], omg[c, 1], omg[c, 2] = w0, w1, w2
                continue
        # the next step's opening half kick as a separate addition, exactly as after a chunk boundary:
        # the trajectory must not depend on where the engine split the run into chunks
        v0, v1, v2, w0, w1, w2 = _kick(v0, v1, v2, w0, w1, w2, f0, f1, f2, t0, t1, t2, half_m, half_i)
        x0 = pos[c, 0] + dt * v0
        x1 = pos[c, 1] + dt * v1
        x2 = pos[c, 2] + dt * v2
        # pair_block's separation certificates: the farthest a point of the skeleton moved (a rotation by
        # θ moves a point at r by at most θ r, r ≤ √3 h), and with it the cube's share of the onset
        # window a pair with it can need now (contacts.onset_reach, its L1 bounds)
        tr = travel[c, 0] + dt * (math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
                                  + SQRT3 * h * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2))
        travel[c, 0] = tr
        travel[c, 1] = tr + half * (abs(v0) + abs(v1) + abs(v2) + r_far * (abs(w0) + abs(w1) + abs(w2)))
        vel[c, 0], vel[c, 1], vel[c, 2] = v0, v1, v2
        omg[c, 0], omg[c, 1], omg[c, 2] = w0, w1, w2
        pos[c, 0], pos[c, 1], pos[c, 2] = x0, x1, x2
        if not gather:
            flags[c] = 0
            continue
        d0, d1, d2 = x0 - ref[c, 0], x1 - ref[c, 1], x2 - ref[c, 2]
        vv = v0 ** 2 + v1 ** 2 + v2 ** 2
        flag = 0
        if not (vv < vlim2):  # also catches NaN
            flag = STATUS_BAD
        elif d0 * d0 + d1 * d1 + d2 * d2 > reb2:
            flag = STATUS_REBUILD
        flags[c] = flag
    if not drift:
        return
    # the rotations in a loop of their own, and the poses in another: each is a long chain of
    # dependent operations, and in one loop the processor could not start the next cube's before
    # finishing one; in short loops several cubes' chains run at once (900 cubes: 23.5 µs against
    # 29 µs in one loop; the melting layer's step 1.04 × on one thread, step_side_by_side.py)
    for c in range(c_lo, c_hi):
        qw, qx, qy, qz = _rotated(quat[c, 0], quat[c, 1], quat[c, 2], quat[c, 3],
                                  omg[c, 0] * dt, omg[c, 1] * dt, omg[c, 2] * dt)
        quat[c, 0], quat[c, 1], quat[c, 2], quat[c, 3] = qw, qx, qy, qz
    for c in range(c_lo, c_hi):
        _pose(c, quat, R, ext, h)


@numba.njit(cache=True)
def _add_pairs(pairs, pf, pti, ptj, pact, frc, trq, prm):
    """Serial loops: gravity and every touching pair's force and torques added to the cubes' wall
    forces and torques (frc, trq). The pairs in ascending order add to each cube in the order the
    gather of _cube_block adds them (its pair index is ascending too), so the sums are the same bit
    for bit. One pass over the pairs, skipping the ~96 % that do not touch, instead of every cube's
    pass over its listed pairs."""
    m = prm[P_MASS]
    g0, g1, g2 = m * prm[P_GX], m * prm[P_GY], m * prm[P_GZ]
    for c in range(frc.shape[0]):
        frc[c, 0] += g0
        frc[c, 1] += g1
        frc[c, 2] += g2
    for p in range(pairs.shape[0]):
        if pact[p] == 0:
            continue
        i, j = pairs[p, 0], pairs[p, 1]
        frc[i, 0] += pf[p, 0]
        frc[i, 1] += pf[p, 1]
        frc[i, 2] += pf[p, 2]
        trq[i, 0] += pti[p, 0]
        trq[i, 1] += pti[p, 1]
        trq[i, 2] += pti[p, 2]
        frc[j, 0] -= pf[p, 0]
        frc[j, 1] -= pf[p, 1]
        frc[j, 2] -= pf[p, 2]
        trq[j, 0] += ptj[p, 0]
        trq[j, 1] += ptj[p, 1]
        trq[j, 2] += ptj[p, 2]


@numba.njit(cache=True)
def step_status(flags, wov, pov, ovlim):
    """The step's status from the cubes' flags and the largest overlap (m) of the planes' (wov) and the
    pairs' (pov) contacts: STATUS_OVERLAP where it passed ovlim, unless a cube is STATUS_BAD; checked
    every step, so the stop does not depend on where the chunks end. Loops without an early exit,
    which the compiler vectorises: a running maximum of the ints and or-ed comparisons of the floats
    (a running maximum of floats was not vectorised, and the scan took 2.6 µs a step against 0.4 for
    the melting layer's 900 cubes and 3 431 pairs)."""
    status = 0
    for c in range(flags.shape[0]):
        status = max(status, flags[c])
    over = False
    for c in range(wov.shape[0]):
        over |= wov[c] > ovlim
    for p in range(pov.shape[0]):
        over |= pov[p] > ovlim
    if over and status != STATUS_BAD:
        status = STATUS_OVERLAP
    return status


@numba.njit(cache=True)
def _kick(v0, v1, v2, w0, w1, w2, f0, f1, f2, t0, t1, t2, per_m, per_i):
    """v + per_m F, ω + per_i τ (per_m = kick time / m, per_i = kick time / I)."""
    return (v0 + per_m * f0, v1 + per_m * f1, v2 + per_m * f2,
            w0 + per_i * t0, w1 + per_i * t1, w2 + per_i * t2)


@numba.njit(cache=True)
def _rotated(w, x, y, z, ox, oy, oz):
    """exp(½ θ) ⊗ q for the rotation vector θ = (ox, oy, oz) = ω dt (lab frame, rad), renormalised."""
    a2 = ox * ox + oy * oy + oz * oz
    if not a2 > 0.0:
        return w, x, y, z
    if a2 < 1e-4:
        # |ω| dt < 0.01 rad (always, short of a blow-up): the series of cos(θ/2) and sin(θ/2)/θ to
        # θ⁶ are exact to rounding there, and cost a fraction of the library's sin and cos
        q = 0.25 * a2
        cw = 1.0 - q * (0.5 - q * (1.0 / 24.0 - q * (1.0 / 720.0)))
        sa = 0.5 * (1.0 - q * (1.0 / 6.0 - q * (1.0 / 120.0 - q * (1.0 / 5040.0))))
    else:
        ang = math.sqrt(a2)
        cw = math.cos(0.5 * ang)
        sa = math.sin(0.5 * ang) / ang
    dw, dx, dy, dz = cw, sa * ox, sa * oy, sa * oz
    nw = dw * w - dx * x - dy * y - dz * z
    nx = dw * x + dx * w + dy * z - dz * y
    ny = dw * y - dx * z + dy * w + dz * x
    nz = dw * z + dx * y - dy * x + dz * w
    n2 = nw * nw + nx * nx + ny * ny + nz * nz
    if abs(n2 - 1.0) < 1e-6:
        # a unit quaternion times a unit quaternion is off unit length by rounding only: one Newton step
        # of 1/√n2 from 1 is as exact as the square root and division (error ~(n2 - 1)²), at a fraction
        # of their latency
        norm = 1.5 - 0.5 * n2
    else:
        norm = 1.0 / math.sqrt(n2)
    return nw * norm, nx * norm, ny * norm, nz * norm


PAIR_BLOCK = 64
CUBE_BLOCK = 32
"""The smallest blocks of pairs and of cubes one call of the contact kernels gets in the parallel loops.
Each thread gets BLOCKS_PER_THREAD blocks of at least these sizes: every call allocates its scratch
arrays, and 54 calls of 64 pairs a step cost more than the second thread gained (900 cubes on 2
threads: 98-108 µs a step against 126-130 µs with blocks of 64 pairs and 32 cubes, in one process)."""
BLOCKS_PER_THREAD = 2


@numba.njit(cache=True)
def _block_size(n, smallest, threads):
    return max(smallest, -(-n // (BLOCKS_PER_THREAD * max(threads, 1))))


# The two loops of a step exist twice: parallel (prange over blocks of pairs, then of cubes) and
# serial (for small scenes, where starting threads costs more than it saves). Same bodies, same
# results, whatever the number of threads.

@numba.njit(cache=True, parallel=True)
def _pairs_par(dt, pos, vel, omg, R, ext, pairs, vhist, ekey, ehist, pact, pf, pti, ptj, pov,
               pen, prm, travel, pgap, threads):
    n = pairs.shape[0]
    size = _block_size(n, PAIR_BLOCK, threads)
    for b in prange((n + size - 1) // size):
        pair_block(b * size, min(n, (b + 1) * size), pairs, pos, vel, omg, R, ext,
                   prm, dt, vhist, ekey, ehist, pact, pf, pti, ptj, pov, pen, travel, pgap)


@numba.njit(cache=True)
def _pairs_ser(dt, pos, vel, omg, R, ext, pairs, vhist, ekey, ehist, pact, pf, pti, ptj, pov,
               pen, prm, travel, pgap):
    pair_block(0, pairs.shape[0], pairs, pos, vel, omg, R, ext, prm, dt, vhist, ekey, ehist, pact, pf,
               pti, ptj, pov, pen, travel, pgap)


@numba.njit(cache=True, parallel=True)
def _cubes_par(t_kick, dt, drift, pos, vel, quat, omg, frc, trq, R, ext, ref, nb_start, nb_entry, pf,
               pti, ptj, pact, whist, wact, wov, wen, prm, zf, vf, flags, travel, threads):
    n = pos.shape[0]
    size = _block_size(n, CUBE_BLOCK, threads)
    for b in prange((n + size - 1) // size):
        lo, hi = b * size, min(n, (b + 1) * size)
        wall_block(lo, hi, pos, vel, omg, R, ext, prm, dt, zf, vf, whist, wact, wov, frc, trq, wen)
        _cube_block(lo, hi, t_kick, dt, drift, True, False, pos, vel, quat, omg, frc, trq, R, ext, ref,
                    nb_start, nb_entry, pf, pti, ptj, pact, prm, flags, travel)


@numba.njit(cache=True)
def _cubes_ser(t_kick, dt, drift, pos, vel, quat, omg, frc, trq, R, ext, ref, pairs, nb_start, nb_entry,
               pf, pti, ptj, pact, whist, wact, wov, wen, prm, zf, vf, flags, travel):
    n = pos.shape[0]
    wall_block(0, n, pos, vel, omg, R, ext, prm, dt, zf, vf, whist, wact, wov, frc, trq, wen)
    _add_pairs(pairs, pf, pti, ptj, pact, frc, trq, prm)
    _cube_block(0, n, t_kick, dt, drift, True, True, pos, vel, quat, omg, frc, trq, R, ext, ref, nb_start,
                nb_entry, pf, pti, ptj, pact, prm, flags, travel)


@numba.njit(cache=True)
def poses(quat, R, ext, prm):
    """Rotation matrices R (N,3,3) and the half-extents (N,3, m) of the lab-frame bounding box of each
    cube's skeleton (the vertex centres)."""
    for i in range(quat.shape[0]):
        _pose(i, quat, R, ext, prm[P_H])


@numba.njit(cache=True)
def forces(t, dt, pos, vel, omg, frc, trq, R, ext, pairs, nb_start, nb_entry, vhist, ekey, ehist, pact,
           pf, pti, ptj, pov, pen, whist, wact, wov, wen, prm, table, flags):
    """Forces (frc, N) and torques (trq, N m) at time t without moving anything (the run's start).
    Returns the floor height (m)."""
    zf, vf, _ = plate_state(table, t)
    travel = np.zeros((pos.shape[0], 2))
    pgap = np.full(pairs.shape[0], -1.0)  # no certificates: every pair is tested
    _pairs_ser(dt, pos, vel, omg, R, ext, pairs, vhist, ekey, ehist, pact, pf, pti, ptj, pov,
               pen, prm, travel, pgap)
    _cubes_ser(0.0, dt, False, pos, vel, pos, omg, frc, trq, R, ext, pos, pairs, nb_start, nb_entry, pf,
               pti, ptj, pact, whist, wact, wov, wen, prm, zf, vf, flags, travel)
    return zf


@numba.njit(cache=True)
def advance(n_steps, step0, t_origin, dt, pos, vel, quat, omg, frc, trq, R, ext, ref, pairs, nb_start,
            nb_entry, vhist, ekey, ehist, pact, pf, pti, ptj, pov, pen, whist, wact, wov, wen, prm,
            table, flags, out, parallel):
    """Up to ``n_steps`` velocity-Verlet steps from step number step0 (t = t_origin + step·dt), from
    full-step velocities and the forces of step0 to the same at the last step done.

    The closing half kick of one step and the opening half kick and drift of the next run in the same
    loop over cubes: two loops (pairs, cubes) per step. Stops early after a step in which a cube moved
    beyond the neighbour list's reach (status 2: the caller rebuilds the list and calls again), went
    faster than the speed limit / became NaN (status 1) or an overlap passed prm[P_OVLIM] (status 3).
    Writes (steps done, status, floor height) into ``out``. ``parallel``: the number of threads the
    parallel loops run on (it sets their blocks), 0 for the serial loops."""
    zf = 0.0
    n = pos.shape[0]
    ovlim = prm[P_OVLIM]
    # pair_block's separation certificates, from this call's first drift on: the neighbour list is the
    # same for the whole call (it returns to have it rebuilt), and nothing else moves a cube meanwhile
    travel = np.zeros((n, 2))
    pgap = np.full(pairs.shape[0], -1.0)
    # the first step's opening half kick and drift: a pass with no force to add and no closing kick
    _cube_block(0, n, 0.0, dt, True, False, False, pos, vel, quat, omg, frc, trq, R, ext, ref, nb_start,
                nb_entry, pf, pti, ptj, pact, prm, flags, travel)
    for s in range(n_steps):
        t = t_origin + (step0 + s + 1) * dt
        zf, vf, _ = plate_state(table, t)
        if parallel:
            _pairs_par(dt, pos, vel, omg, R, ext, pairs, vhist, ekey, ehist, pact, pf, pti, ptj,
                       pov, pen, prm, travel, pgap, parallel)
        else:
            _pairs_ser(dt, pos, vel, omg, R, ext, pairs, vhist, ekey, ehist, pact, pf, pti, ptj,
                       pov, pen, prm, travel, pgap)
        status = step_status(flags, wov, pov, ovlim)
        last = s == n_steps - 1 or status != 0
        # closing half kick; unless this is the chunk's last step also the next step's kick and drift
        if parallel:
            _cubes_par(0.5 * dt, dt, not last, pos, vel, quat, omg, frc, trq, R, ext, ref, nb_start,
                       nb_entry, pf, pti, ptj, pact, whist, wact, wov, wen, prm, zf, vf, flags, travel,
                       parallel)
        else:
            _cubes_ser(0.5 * dt, dt, not last, pos, vel, quat, omg, frc, trq, R, ext, ref, pairs,
                       nb_start, nb_entry, pf, pti, ptj, pact, whist, wact, wov, wen, prm, zf, vf, flags,
                       travel)
        if not math.isfinite(frc[0, 0] + frc[n - 1, 2]):
            status = STATUS_BAD
        if last:
            out[0], out[1], out[2] = s + 1, status, zf
            return
    out[0], out[1], out[2] = n_steps, 0, zf


bind_cache_to_sources(globals())
