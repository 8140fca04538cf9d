"""Observables of the cube layer: solid fraction Φ_s, escapes N_c, g(r), and the melting time τ_m.

Everything here reads :class:`twin.frame.Frame` objects only (cube centres, orientations, floor
height, time), so twin runs and tracked bench video are analysed by the same code.

Usage::

    obs = LayerObservables(side=d, box=(Lx, Ly))
    tracker, det = EscapeTracker(side=d), MeltingDetector()
    for frame in frames:
        res = obs.compute(frame)                   # res.phi_s, res.rdf_r, res.rdf_g, ...
        events = tracker.update(frame, res)        # escapes in this frame, each counted once
        det.update(frame.t, res.phi_s)
    tau = det.result(t_end_s)                      # MeltingTime(value_s | None, censored, lower bound)

Definitions (all thresholds are constructor parameters, in units of the cube side d):

* **height** h = z − z_base of a cube centre, where z_base is the floor — or, where the layer around the
  cube is in flight above it, the local base of the layer: the median centre height of the other cubes
  within ``BASE_RADIUS`` = 2 d in the floor plane, minus d/2 (see :func:`layer_heights`). At Γ > 1 the
  plate throws the layer up once per period, and in a large lattice not all of it at once: regions of
  an intact crystal fly ~0.8 d above the floor while others rest. A cube resting in the layer has
  h = d/2; one lying on top of the layer has h ≈ 1.5 d (the cubes around it are the layer). Measuring
  from the floor, or from one base for the whole layer, counts every cube of a flying region as out
  of the layer and escaped at every frame taken during its flight.
* **in the layer**: h ≤ ``layer_height`` (default 0.75 d).
* **escaped** (:class:`EscapeTracker`): a cube escapes when h rises above ``escape_height`` (1.2 d:
  its centre is above the tops of the layer) while it is *over* another cube — some cube closer than
  ``OVER_RADIUS`` = 0.75 d in the floor plane has its centre more than d/2 lower (on a square lattice
  no point is farther than 0.71 d from a site, so a cube lying or bouncing on the layer is always over
  one). A cube thrown straight up above its own site, its neighbours resting, is over nothing: it is
  out of the layer (not solid) but has not escaped, and at Γ_f ≈ 4 in a 30 × 30 lattice many cubes
  jump ~0.8 d in place and fall back. Once escaped, a cube only counts as back in the layer when h
  falls below ``return_height`` (0.8 d). The gap between the two is the hysteresis
  that keeps a cube bouncing on top of the layer from being counted at every bounce. N_c counts
  *distinct cubes* that have escaped at least once, so N_c(t) never decreases and τ_{N_c} is the time
  of the N_c-th distinct escape.
* **solid** (Φ_s): a cube belongs to the crystal when all of these hold —
  in the layer; upright (its most vertical body axis within ``max_tilt`` = 20° of the vertical);
  at least ``min_bonds`` = 3 bonds, a bond being an in-layer cube closer than ``bond_length`` = 1.2 d
  (midway between the lattice's first neighbour at d and its diagonal at √2 d, so rattling moves
  neither across) or a wall closer than ``wall_reach`` = 0.8 d (a cube flush with the wall, d/2, plus
  the box's slack λ = 0.3 d); square bond order |ψ₄| = |⟨e^{4iφ_ij}⟩_bonds| ≥ ``psi4_min`` = 0.7; its faces
  aligned with its bonds, cos(arg ψ₄ − 4θ) ≥ cos(4 ``max_misalign``) with ``max_misalign`` = 15°;
  and aligned with the lattice axes (the box walls), cos(4(θ − ``lattice_angle``)) ≥ cos(4·15°).
  θ is the cube's in-plane orientation. Random points already give |ψ₄| ≈ 0.45 with four neighbours,
  and |ψ₄| = 1 with a single one: hence the minimum bond count and the two orientation tests, which
  a liquid passes only by chance (1 in 3 each for random θ). Φ_s is the solid count over all cubes.
* **slipped**: in the layer, upright and aligned with the lattice, yet not solid — its bonds are not
  square (ψ₄ or the face-to-bond test fails, or too few bonds). With low cube–cube friction whole rows
  slide along their neighbours by part of a site: each cube of such a row keeps its orientation but
  sees its neighbours at ±25–30°. Φ_s counts them out of the crystal; ``slipped_mask`` tells them from
  a liquid.
* **g(r)**: see :func:`radial_distribution`.
* **τ_m**: see :class:`MeltingDetector`.

Units: SI (m, s, rad) everywhere; thresholds given in units of d are documented as such.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from twin.frame import Frame
from twin.observables_kernels import cube_orientation_order, layer_geometry, pair_pass

ESCAPE_HEIGHT_D = 1.2
"""The height over another cube, in d, above which a cube has left the layer (a resting one is at 0.5)."""

__all__ = [
    "ESCAPE_HEIGHT_D",
    "EscapeEvent",
    "EscapeTracker",
    "LayerObservables",
    "LayerResult",
    "MeltingDetector",
    "MeltingTime",
    "ObservableError",
    "radial_distribution",
]


class ObservableError(ValueError):
    """Input an observable cannot use; the message names the value and what is allowed."""


def _positive(name: str, value: float) -> float:
    if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value) or value <= 0:
        raise ObservableError(f"{name}={value!r}: must be a positive, finite number")
    return float(value)


def _box(box) -> tuple[float, float]:
    try:
        lx, ly = (float(v) for v in box)
    except (TypeError, ValueError) as exc:
        raise ObservableError(f"box={box!r}: must be (L_x, L_y) in m") from exc
    return _positive("box L_x", lx), _positive("box L_y", ly)


# ---------------------------------------------------------------- g(r) --------------------------------


def _ideal_pair_integral(r: np.ndarray, w: float, h: float) -> np.ndarray:
    """∫₀^r 2πs γ̄(s) ds for a W×H rectangle, m⁴.

    γ̄(s) = WH − 2s(W+H)/π + s²/π is the rectangle's set covariance (the area common to the
    rectangle and its copy shifted by s) averaged over the direction of the shift; valid for
    s ≤ min(W, H). Multiplied by N(N−1)/(WH)² it is the number of ordered pairs closer than r that
    uniformly scattered points would have in that rectangle: the exact edge correction for a box
    with walls, no periodic images.
    """
    return math.pi * w * h * r**2 - (4.0 / 3.0) * (w + h) * r**3 + 0.5 * r**4


def _check_rdf_range(r_max: float, n_bins: int, w: float, h: float) -> None:
    if r_max > min(w, h):
        raise ObservableError(
            f"r_max={r_max:g} m: must not exceed the smaller side of the region the centres can reach "
            f"({min(w, h):g} m); the edge correction is exact only up to there"
        )
    if not isinstance(n_bins, (int, np.integer)) or n_bins < 1:
        raise ObservableError(f"n_bins={n_bins!r}: must be a positive integer")


def _normalise_rdf(counts: np.ndarray, n: int, r_max: float, w: float, h: float) -> tuple[np.ndarray, ...]:
    edges = np.linspace(0.0, r_max, counts.shape[0] + 1)
    ideal = n * (n - 1) / (w * h) ** 2 * np.diff(_ideal_pair_integral(edges, w, h))
    g = counts / ideal if n > 1 else np.zeros(counts.shape[0])
    return 0.5 * (edges[1:] + edges[:-1]), g


def radial_distribution(
    xy: np.ndarray, box: tuple[float, float], r_max: float, n_bins: int = 200, margin: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """2D radial distribution function of points in a box with walls.

    xy      (N, 2) floor-plane positions, m
    box     (L_x, L_y) inner box size, m, walls at 0 and L
    r_max   largest distance, m (at most the smaller side of the reachable region)
    n_bins  number of equal bins on [0, r_max)
    margin  closest approach of a centre to a wall, m (d/2 for cubes of side d): the reference
            ideal gas fills the rectangle [margin, L − margin]², the region the centres can reach

    Returns (r, g): bin centres (m) and g(r), normalised by the exact pair count of uniformly
    scattered points in that rectangle, so an ideal gas gives g = 1 at every r despite the walls.
    """
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ObservableError(f"xy has shape {xy.shape}: must be (N, 2) floor-plane positions in m")
    if not np.all(np.isfinite(xy)):
        raise ObservableError("xy contains NaN or infinite positions")
    lx, ly = _box(box)
    w, h = lx - 2 * margin, ly - 2 * margin
    r_max = _positive("r_max", r_max)
    _check_rdf_range(r_max, n_bins, w, h)
    n = xy.shape[0]
    counts, _, _, _ = pair_pass(
        np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]), np.zeros(n, dtype=np.bool_),
        r_max, int(n_bins), 0.0, 0.0, lx, ly,
    )
    return _normalise_rdf(counts, n, r_max, w, h)


# ---------------------------------------------------------------- Φ_s ---------------------------------


@dataclass
class LayerResult:
    """The observables of one frame.

    t_s            frame time, s from the quench
    phi_s          solid fraction Φ_s (solid cubes / all cubes)
    n_above        cubes above ``escape_height`` and over another cube in this frame (no hysteresis)
    solid_mask     (N,) bool, cubes counted as crystalline
    slipped_mask   (N,) bool, in-layer cubes upright and aligned with the lattice but not solid
    escaped_mask   (N,) bool, the same cubes as ``n_above``
    in_layer_mask  (N,) bool, centre at most ``layer_height`` above its local base (module docstring)
    height         (N,) centre height above the local base of the layer, m
    over_mask      (N,) bool, the cube is over another cube (module docstring)
    psi4           (N,) complex local square bond order ψ₄ (0 for cubes without bonds)
    n_bonds        (N,) int, bonds of each in-layer cube (walls included)
    theta          (N,) in-plane orientation of each cube, rad in (−π/4, π/4]
    rdf_r, rdf_g   g(r): bin centres, m, and values
    """

    t_s: float
    phi_s: float
    n_above: int
    solid_mask: np.ndarray
    slipped_mask: np.ndarray
    escaped_mask: np.ndarray
    in_layer_mask: np.ndarray
    height: np.ndarray
    over_mask: np.ndarray
    psi4: np.ndarray
    n_bonds: np.ndarray
    theta: np.ndarray
    rdf_r: np.ndarray
    rdf_g: np.ndarray

    def states(self) -> list[str]:
        """Per-cube label "solid", "liquid" or "escaped" (the frame API's ``state``)."""
        out = np.where(self.solid_mask, "solid", "liquid").astype(object)
        out[self.escaped_mask] = "escaped"
        return out.tolist()


class LayerObservables:
    """Φ_s, g(r) and the cubes above the layer, frame by frame (see the module docstring).

    side           cube side d, m
    box            (L_x, L_y) inner box size, m
    r_max          range of g(r), m (default 10 d)
    dr             g(r) bin width, m (default d/20, fine enough to separate d from √2 d)
    layer_height, escape_height, bond_length, wall_reach   in units of d
    max_tilt, max_misalign                                  degrees
    psi4_min       lower bound on |ψ₄| of a solid cube
    min_bonds      fewest bonds (walls included) of a solid cube
    lattice_angle  direction of the lattice axes, degrees from the x wall; ``None`` drops the test
                   (for a crystal not held by walls)
    """

    def __init__(
        self,
        side: float,
        box: tuple[float, float],
        r_max: float | None = None,
        dr: float | None = None,
        *,
        layer_height: float = 0.75,
        escape_height: float = ESCAPE_HEIGHT_D,
        bond_length: float = 1.2,
        wall_reach: float = 0.8,
        max_tilt: float = 20.0,
        max_misalign: float = 15.0,
        psi4_min: float = 0.7,
        min_bonds: int = 3,
        lattice_angle: float | None = 0.0,
    ) -> None:
        self.side = _positive("side", side)
        self.box = _box(box)
        self.r_max = _positive("r_max", 10 * self.side if r_max is None else r_max)
        dr = _positive("dr", self.side / 20 if dr is None else dr)
        self.n_bins = max(1, int(round(self.r_max / dr)))
        self._w = self.box[0] - self.side
        self._h = self.box[1] - self.side
        _check_rdf_range(self.r_max, self.n_bins, self._w, self._h)
        for name, v in (("layer_height", layer_height), ("escape_height", escape_height),
                        ("bond_length", bond_length), ("wall_reach", wall_reach)):
            _positive(name, v)
        if not 0 < max_tilt < 90:
            raise ObservableError(f"max_tilt={max_tilt!r}: must be an angle in degrees in (0, 90)")
        if not 0 < max_misalign < 45:
            raise ObservableError(f"max_misalign={max_misalign!r}: must be an angle in degrees in (0, 45)")
        if not 0 <= psi4_min <= 1:
            raise ObservableError(f"psi4_min={psi4_min!r}: must lie in [0, 1]")
        if not isinstance(min_bonds, int) or min_bonds < 1:
            raise ObservableError(f"min_bonds={min_bonds!r}: must be an integer >= 1")
        self.layer_height = layer_height * self.side
        self.escape_height = escape_height * self.side
        self.bond_length = bond_length * self.side
        self.wall_reach = wall_reach * self.side
        self.cos_tilt_min = math.cos(math.radians(max_tilt))
        self.cos_align_min = math.cos(4 * math.radians(max_misalign))
        self.psi4_min = float(psi4_min)
        self.min_bonds = min_bonds
        self.lattice_phase = None if lattice_angle is None else complex(
            math.cos(4 * math.radians(lattice_angle)), -math.sin(4 * math.radians(lattice_angle)))

    def compute(self, frame: Frame) -> LayerResult:
        """The observables of ``frame`` (its side and box must match this object's)."""
        pos, q = _frame_arrays(frame)
        if not math.isclose(frame.side, self.side, rel_tol=1e-9):
            raise ObservableError(f"frame.side={frame.side} m differs from this object's side={self.side} m")
        if not np.allclose(_box(frame.box), self.box, rtol=1e-9, atol=0.0):
            raise ObservableError(f"frame.box={tuple(frame.box)} m differs from this object's box={self.box}")
        height, over = layer_heights(pos, frame.floor_z, self.side)
        in_layer = height <= self.layer_height
        escaped = (height > self.escape_height) & over
        x = np.ascontiguousarray(pos[:, 0])
        y = np.ascontiguousarray(pos[:, 1])
        counts, pr, pi, nb = pair_pass(x, y, in_layer, self.r_max, self.n_bins, self.bond_length,
                                       self.wall_reach, self.box[0], self.box[1])
        cos_tilt, c4, s4 = cube_orientation_order(q)
        with np.errstate(invalid="ignore", divide="ignore"):
            psi4 = np.where(nb > 0, (pr + 1j * pi) / np.maximum(nb, 1), 0.0)
        own = c4 + 1j * s4
        mag = np.abs(psi4)
        # cos(arg ψ₄ − 4θ) = Re(ψ₄ e^{−4iθ}) / |ψ₄|
        faces_on_bonds = (psi4 * np.conj(own)).real >= self.cos_align_min * mag
        upright_aligned = in_layer & (cos_tilt >= self.cos_tilt_min)
        if self.lattice_phase is not None:
            upright_aligned &= (own * self.lattice_phase).real >= self.cos_align_min
        solid = upright_aligned & (nb >= self.min_bonds) & (mag >= self.psi4_min) & faces_on_bonds
        r, g = _normalise_rdf(counts, pos.shape[0], self.r_max, self._w, self._h)
        return LayerResult(
            t_s=float(frame.t),
            phi_s=float(solid.sum()) / pos.shape[0],
            n_above=int(escaped.sum()),
            solid_mask=solid,
            slipped_mask=upright_aligned & ~solid,
            escaped_mask=escaped,
            in_layer_mask=in_layer,
            height=height,
            over_mask=over,
            psi4=psi4,
            n_bonds=nb,
            theta=np.angle(own) / 4,
            rdf_r=r,
            rdf_g=g,
        )


BASE_RADIUS = 2.0
"""Radius, in d, of the neighbourhood whose median height is the local base of the layer: 12 lattice
neighbours, so a cube on top of the layer is measured from the layer under it, and at the edge of a
flying region the majority decides."""


OVER_RADIUS = 0.75
"""A cube closer than this (in d, floor plane) to another whose centre is d/2 lower lies over it."""


def layer_heights(pos: np.ndarray, floor_z: float, side: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,) height of each cube centre above its local base of the layer, m, and (N,) bool: the cube
    is over another cube (see the module docstring).

    A cube with fewer than 3 others within 2 d (a small scene, a gas) is measured from the floor.
    """
    base, over = layer_geometry(np.ascontiguousarray(pos[:, 0]), np.ascontiguousarray(pos[:, 1]),
                                np.ascontiguousarray(pos[:, 2]), float(floor_z), 0.5 * side,
                                BASE_RADIUS * side, OVER_RADIUS * side)
    return pos[:, 2] - base, over


def peak_height(frames, side: float, t_from: float = 0.0) -> tuple[float, float] | None:
    """The highest any cube got above its local base of the layer (:func:`layer_heights`) over the
    ``frames`` at or after ``t_from`` (s): (height, m; its time, s), or None when there are none.

    How near a layer that loses no cube came to losing one: a resting cube is at d/2, an escape needs
    1.2 d (:class:`EscapeTracker`'s default) over another cube. A run censored before its first escape
    has no τ_1, but its peak height still tells two settings apart."""
    best = None
    for frame in frames:
        if frame.t < t_from:
            continue
        h, _ = layer_heights(np.asarray(frame.positions, dtype=float), frame.floor_z, side)
        k = int(np.argmax(h))
        if best is None or h[k] > best[0]:
            best = (float(h[k]), float(frame.t))
    return best


def _frame_arrays(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    pos = np.asarray(frame.positions, dtype=float)
    q = np.ascontiguousarray(frame.orientations, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
        raise ObservableError(f"frame.positions has shape {pos.shape}: must be (N, 3) with N >= 1, in m")
    if q.shape != (pos.shape[0], 4):
        raise ObservableError(
            f"frame.orientations has shape {q.shape}: must be (N, 4) quaternions (w, x, y, z), "
            f"N={pos.shape[0]}"
        )
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(q)) and math.isfinite(frame.floor_z)
            and math.isfinite(frame.t)):
        raise ObservableError(
            f"frame at t={frame.t} holds NaN or infinite positions, orientations, floor or time"
        )
    if np.any(np.einsum("ij,ij->i", q, q) < 1e-12):
        raise ObservableError("frame.orientations holds a zero quaternion; each must be a unit (w, x, y, z)")
    return pos, q


# ---------------------------------------------------------------- N_c ---------------------------------


@dataclass(frozen=True)
class EscapeEvent:
    """Cube ``cube`` (index in the frame) left the layer for the first time at ``t_s`` (s)."""

    cube: int
    t_s: float


class EscapeTracker:
    """Counts cubes that have left the layer, with height hysteresis (see the module docstring).

    side           cube side d, m
    escape_height  centre height above the local base of the layer, in d, above which a cube that is
                   over another cube has escaped (1.2)
    return_height  height, in d, below which an escaped cube is back in the layer (0.8)

    ``n_c`` is the number of distinct cubes that escaped so far, ``escape_times`` their first escape
    times (s, ascending), ``out_mask`` the cubes out of the layer now (with hysteresis).
    """

    def __init__(self, side: float, escape_height: float = 1.2, return_height: float = 0.8) -> None:
        self.side = _positive("side", side)
        _positive("escape_height", escape_height)
        _positive("return_height", return_height)
        if return_height >= escape_height:
            raise ObservableError(
                f"return_height={return_height} must be below escape_height={escape_height} (units of d): "
                "the gap is the hysteresis"
            )
        self.escape_height = escape_height * self.side
        self.return_height = return_height * self.side
        self.out_mask: np.ndarray | None = None
        self._ever = None
        self._t_last = -math.inf
        self.events: list[EscapeEvent] = []

    @property
    def n_c(self) -> int:
        return len(self.events)

    @property
    def escape_times(self) -> np.ndarray:
        return np.array([e.t_s for e in self.events])

    @property
    def ever_mask(self) -> np.ndarray | None:
        """(N,) bool: the cubes that escaped at some time so far (None before the first frame)."""
        return self._ever

    @property
    def n_out(self) -> int:
        """Cubes out of the layer now."""
        return 0 if self.out_mask is None else int(self.out_mask.sum())

    def tau_nc(self, n_c: int) -> float | None:
        """Time of the ``n_c``-th distinct escape, s, or None if fewer cubes escaped so far."""
        if not isinstance(n_c, (int, np.integer)) or n_c < 1:
            raise ObservableError(f"n_c={n_c!r}: must be an integer >= 1")
        return self.events[n_c - 1].t_s if n_c <= len(self.events) else None

    def update(self, frame: Frame, layer: LayerResult | None = None) -> list[EscapeEvent]:
        """Read one frame (times must increase); returns the first escapes that happened in it.
        ``layer``, this frame's :meth:`LayerObservables.compute` result, saves computing the heights
        again."""
        pos, _ = _frame_arrays(frame)
        t = float(frame.t)
        if t <= self._t_last:
            raise ObservableError(f"frame time t={t} s is not after the previous frame's t={self._t_last} s")
        if layer is not None and layer.t_s == t and layer.height.shape[0] == pos.shape[0]:
            height, over = layer.height, layer.over_mask
        else:
            height, over = layer_heights(pos, frame.floor_z, self.side)
        if self.out_mask is None:
            self.out_mask = np.zeros(pos.shape[0], dtype=bool)
            self._ever = np.zeros(pos.shape[0], dtype=bool)
        elif self.out_mask.shape[0] != pos.shape[0]:
            raise ObservableError(
                f"frame at t={t} s has {pos.shape[0]} cubes, earlier frames had {self.out_mask.shape[0]}"
            )
        self._t_last = t
        self.out_mask = np.where(self.out_mask, height >= self.return_height,
                                 (height > self.escape_height) & over)
        fresh = np.flatnonzero(self.out_mask & ~self._ever)
        self._ever[fresh] = True
        new = [EscapeEvent(int(i), t) for i in fresh]
        self.events.extend(new)
        return new

    def state(self) -> dict[str, np.ndarray]:
        """What the tracker has seen, as arrays (saved with a twin checkpoint; see :meth:`restore`)."""
        n = 0 if self.out_mask is None else self.out_mask.shape[0]
        return {"out_mask": np.zeros(n, bool) if self.out_mask is None else self.out_mask.copy(),
                "ever": np.zeros(n, bool) if self._ever is None else self._ever.copy(),
                "t_last": np.array([self._t_last]),
                "escape_cube": np.array([e.cube for e in self.events], dtype=np.int64),
                "escape_t": np.array([e.t_s for e in self.events], dtype=float)}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Continue from :meth:`state` of a tracker with the same thresholds, as if it had read the
        same frames."""
        seen = state["out_mask"].shape[0] > 0
        self.out_mask = np.asarray(state["out_mask"], bool).copy() if seen else None
        self._ever = np.asarray(state["ever"], bool).copy() if seen else None
        self._t_last = float(state["t_last"][0])
        self.events = [EscapeEvent(int(c), float(t))
                       for c, t in zip(state["escape_cube"], state["escape_t"], strict=True)]


# ---------------------------------------------------------------- τ_m ---------------------------------


@dataclass(frozen=True)
class MeltingTime:
    """The outcome of a run for τ_m.

    value_s        τ_m in s, or None when the run did not melt by its end
    censored       True when the run ended before the melting criterion was met
    lower_bound_s  for a censored run, the earliest time τ_m can still take, s (otherwise None)
    """

    value_s: float | None
    censored: bool
    lower_bound_s: float | None

    def to_dict(self) -> dict:
        return {"value_s": self.value_s, "censored": self.censored, "lower_bound_s": self.lower_bound_s}


@dataclass
class MeltingDetector:
    """τ_m: the time from the quench until the layer is a stationary liquid.

    Criterion: τ_m is the first time t_x at which Φ_s falls to ``phi_liquid`` or below, provided that
    Φ_s then stays at or below ``phi_recover`` for at least ``hold_s`` seconds. The band between the
    two thresholds absorbs the frame-to-frame noise of Φ_s in the liquid; the hold rejects a brief dip
    of a crystal that recovers. τ_m is known only ``hold_s`` after t_x (``update`` returns it then).

    A run that ends before the hold is complete is censored: τ_m ≥ t_x if Φ_s is below
    ``phi_liquid``-and-holding at the end, τ_m > t_end otherwise — a lower bound, never a value.

    phi_liquid   Φ_s at or below which the layer counts as liquid (default 0.2)
    phi_recover  Φ_s above which a candidate liquid counts as recovered (default 0.4)
    hold_s       how long the liquid must last, s (default 2 s ≈ 120 shaking periods at 60 Hz)
    """

    phi_liquid: float = 0.2
    phi_recover: float = 0.4
    hold_s: float = 2.0
    _candidate: float | None = field(default=None, init=False, repr=False)
    _value: float | None = field(default=None, init=False, repr=False)
    _t_last: float = field(default=-math.inf, init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0 <= self.phi_liquid < self.phi_recover <= 1:
            raise ObservableError(
                f"phi_liquid={self.phi_liquid}, phi_recover={self.phi_recover}: need 0 <= phi_liquid < "
                "phi_recover <= 1"
            )
        if not math.isfinite(self.hold_s) or self.hold_s < 0:
            raise ObservableError(f"hold_s={self.hold_s!r}: must be a finite duration >= 0 s")

    @property
    def value_s(self) -> float | None:
        return self._value

    def update(self, t_s: float, phi_s: float) -> float | None:
        """Feed one sample (times strictly increasing); returns τ_m (s) once, when it is confirmed."""
        if not (math.isfinite(t_s) and math.isfinite(phi_s)):
            raise ObservableError(f"sample t_s={t_s!r}, phi_s={phi_s!r}: both must be finite numbers")
        if t_s <= self._t_last:
            raise ObservableError(f"t_s={t_s} s is not after the previous sample's t_s={self._t_last} s")
        if not -1e-9 <= phi_s <= 1 + 1e-9:
            raise ObservableError(f"phi_s={phi_s}: a solid fraction must lie in [0, 1]")
        self._t_last = t_s
        if self._value is not None:
            return None
        if self._candidate is None:
            if phi_s <= self.phi_liquid:
                self._candidate = t_s
        elif phi_s > self.phi_recover:
            self._candidate = None
        if self._candidate is not None and t_s - self._candidate >= self.hold_s:
            self._value = self._candidate
            return self._value
        return None

    def state(self) -> dict[str, np.ndarray]:
        """The detector's progress, as arrays (NaN for "none"; see :meth:`restore`)."""
        nan = math.nan
        return {"candidate": np.array([nan if self._candidate is None else self._candidate]),
                "value": np.array([nan if self._value is None else self._value]),
                "t_last": np.array([self._t_last])}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Continue from :meth:`state` of a detector with the same thresholds."""
        candidate, value = float(state["candidate"][0]), float(state["value"][0])
        self._candidate = None if math.isnan(candidate) else candidate
        self._value = None if math.isnan(value) else value
        self._t_last = float(state["t_last"][0])

    def result(self, t_end_s: float) -> MeltingTime:
        """τ_m of the run, or a censored lower bound if it ended (at ``t_end_s``, s) before melting."""
        if self._value is not None:
            return MeltingTime(self._value, False, None)
        if not math.isfinite(t_end_s) or t_end_s < self._t_last:
            raise ObservableError(
                f"t_end_s={t_end_s!r}: must be finite and not before the last sample at {self._t_last} s"
            )
        bound = self._candidate if self._candidate is not None else t_end_s
        return MeltingTime(None, True, float(bound))
