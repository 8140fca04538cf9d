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
from numba import prange

from drivers.protocol import plate_state
from twin.kernels import P_GX, P_GY, P_GZ, P_H, P_INERTIA, P_MASS, P_REBUILD, P_VLIM
from twin.kernels.contacts import pair_forces, wall_forces

STATUS_OK, STATUS_BAD, STATUS_REBUILD = 0, 1, 2


@numba.njit(cache=True)
def _pose(i, pos, quat, R, W, h):
    w, x, y, z = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
    R[i, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[i, 0, 1] = 2.0 * (x * y - w * z)
    R[i, 0, 2] = 2.0 * (x * z + w * y)
    R[i, 1, 0] = 2.0 * (x * y + w * z)
    R[i, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[i, 1, 2] = 2.0 * (y * z - w * x)
    R[i, 2, 0] = 2.0 * (x * z - w * y)
    R[i, 2, 1] = 2.0 * (y * z + w * x)
    R[i, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    for k in range(8):
        vx = h * (2.0 * (k & 1) - 1.0)
        vy = h * (2.0 * ((k >> 1) & 1) - 1.0)
        vz = h * (2.0 * ((k >> 2) & 1) - 1.0)
        for a in range(3):
            W[i, k, a] = pos[i, a] + R[i, a, 0] * vx + R[i, a, 1] * vy + R[i, a, 2] * vz


@numba.njit(cache=True, parallel=True)
def poses(pos, quat, R, W, prm):
    """Rotation matrices R (N,3,3) and lab-frame vertex centres W (N,8,3) of every cube."""
    for i in prange(pos.shape[0]):
        _pose(i, pos, quat, R, W, prm[P_H])


@numba.njit(cache=True, parallel=True)
def forces(t, dt, pos, vel, omg, frc, trq, R, W, pairs, nb_start, nb_entry, vhist, ekey, ehist, pact,
           pf, pti, ptj, pov, pen, bloc, pm, whist, wov, wen, prm, table, kick):
    """Contact and gravity forces (frc, N) and torques (trq, N m) at time t; with kick > 0 also the
    closing half kick v += kick·F/m, ω += kick·τ/I. Returns the floor height (m)."""
    zf, vf, _ = plate_state(table, t)
    for p in prange(pairs.shape[0]):
        pair_forces(p, pairs[p, 0], pairs[p, 1], pos, vel, omg, R, W, prm, dt, vhist, ekey, ehist,
                    pact, pf, pti, ptj, pov, pen, bloc, pm)
    m = prm[P_MASS]
    inertia = prm[P_INERTIA]
    for c in prange(pos.shape[0]):
        f0, f1, f2, t0, t1, t2, en = wall_forces(c, pos, vel, omg, W, prm, dt, zf, vf, whist, wov)
        wen[c] = en
        f0 += m * prm[P_GX]
        f1 += m * prm[P_GY]
        f2 += m * prm[P_GZ]
        for e in range(nb_start[c], nb_start[c + 1]):
            p = nb_entry[e] >> 1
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
        if kick > 0.0:
            for a in range(3):
                vel[c, a] += kick * frc[c, a] / m
                omg[c, a] += kick * trq[c, a] / inertia
    return zf


@numba.njit(cache=True, parallel=True)
def _drift(dt, pos, vel, quat, omg, frc, trq, R, W, ref, prm, flags):
    m = prm[P_MASS]
    inertia = prm[P_INERTIA]
    half = 0.5 * dt
    rebuild2 = prm[P_REBUILD] * prm[P_REBUILD]
    vlim2 = prm[P_VLIM] * prm[P_VLIM]
    for c in prange(pos.shape[0]):
        for a in range(3):
            vel[c, a] += half * frc[c, a] / m
            omg[c, a] += half * trq[c, a] / inertia
            pos[c, a] += dt * vel[c, a]
        ox, oy, oz = omg[c, 0] * dt, omg[c, 1] * dt, omg[c, 2] * dt
        ang = math.sqrt(ox * ox + oy * oy + oz * oz)
        if ang > 0.0:
            sa = math.sin(0.5 * ang) / ang
            dw, dx, dy, dz = math.cos(0.5 * ang), sa * ox, sa * oy, sa * oz
            w, x, y, z = quat[c, 0], quat[c, 1], quat[c, 2], quat[c, 3]
            nw = dw * w - dx * x - dy * y - dz * z
            nx = dw * x + dx * w + dy * z - dz * y
            ny = dw * y - dx * z + dy * w + dz * x
            nz = dw * z + dx * y - dy * x + dz * w
            norm = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            quat[c, 0], quat[c, 1], quat[c, 2], quat[c, 3] = nw * norm, nx * norm, ny * norm, nz * norm
        _pose(c, pos, quat, R, W, prm[P_H])
        d0, d1, d2 = pos[c, 0] - ref[c, 0], pos[c, 1] - ref[c, 1], pos[c, 2] - ref[c, 2]
        v2 = vel[c, 0] ** 2 + vel[c, 1] ** 2 + vel[c, 2] ** 2
        flag = 0
        if not (v2 < vlim2):  # also catches NaN
            flag = STATUS_BAD
        elif d0 * d0 + d1 * d1 + d2 * d2 > rebuild2:
            flag = STATUS_REBUILD
        flags[c] = flag


@numba.njit(cache=True)
def advance(n_steps, step0, t_origin, dt, pos, vel, quat, omg, frc, trq, R, W, ref, pairs, nb_start,
            nb_entry, vhist, ekey, ehist, pact, pf, pti, ptj, pov, pen, bloc, pm, whist, wov, wen, prm,
            table, flags, out):
    """Up to ``n_steps`` velocity-Verlet steps from step number step0 (t = t_origin + step·dt).

    Stops early after a step in which a cube moved beyond the neighbour list's reach (status 2: the
    caller rebuilds the list and calls again) or went faster than the speed limit / became NaN
    (status 1). Writes (steps done, status, floor height) into ``out``."""
    zf = 0.0
    for s in range(n_steps):
        _drift(dt, pos, vel, quat, omg, frc, trq, R, W, ref, prm, flags)
        t = t_origin + (step0 + s + 1) * dt
        zf = forces(t, dt, pos, vel, omg, frc, trq, R, W, pairs, nb_start, nb_entry, vhist, ekey,
                    ehist, pact, pf, pti, ptj, pov, pen, bloc, pm, whist, wov, wen, prm, table,
                    0.5 * dt)
        status = 0
        for c in range(pos.shape[0]):
            if flags[c] > status:
                status = flags[c]
                if status == STATUS_BAD:
                    break
        if not math.isfinite(frc[0, 0] + frc[pos.shape[0] - 1, 2]):
            status = STATUS_BAD
        if status != 0:
            out[0], out[1], out[2] = s + 1, status, zf
            return
    out[0], out[1], out[2] = n_steps, 0, zf


