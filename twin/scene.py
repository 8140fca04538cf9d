"""What the twin simulates: the cubes' material and geometry, the box, and the study's initial lattice.

Everything is SI (m, kg, s, N/m). ``Materials`` holds every material and contact parameter; ``Scene``
holds the lattice, the box and the shape model; ``CubeState`` is the dynamical state the engine evolves.

Contact law (one contact = one vertex sphere, or one edge–edge crossing, touching something):

    normal     F_n = max(0, k_n δ - γ_n v_n)           δ overlap (m), v_n separation speed (m/s)
    tangential F_t = -k_t ξ - γ_t v_t,  |F_t| ≤ μ F_n  ξ: the contact's tangential spring (m), kept
                                                        from step to step and rotated with the contact
                                                        plane; truncated to μ F_n / k_t when it slides.

Damping from restitution: a linear spring–dashpot with damping ratio ζ (and the no-attraction clamp
F_n ≥ 0) returns a body with restitution ε(ζ) = -ẋ(t*)/ẋ(0), t* the instant the force falls to zero;
``damping_ratio(ε)`` inverts that relation exactly (no small-ζ approximation). Contacts act in parallel:
a cube resting flat touches the floor with 4 vertex spheres, two cubes face to face touch with 8. So
that those configurations — the ones of the monolayer — rebound with the chosen ε, each contact's
dashpot is γ_n = 2 ζ √(m_eff k_n / n) with n = 4 (walls, floor; m_eff = m) or n = 8 (cube–cube;
m_eff = m/2). A single-vertex impact is then less damped than the flat one (measured in the tests).
The tangential dashpot has the same damping ratio: γ_t = γ_n √(k_t / k_n).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from drivers.protocol import G
from twin.shapes import MODELS, check_model


def restitution_of(zeta: float) -> float:
    """Restitution of a linear spring–dashpot contact with damping ratio ``zeta`` (0 ≤ ζ < 1/√2),
    the contact ending when the (clamped, non-attractive) force vanishes."""
    if zeta <= 0.0:
        return 1.0
    wd = math.sqrt(1.0 - zeta * zeta)
    t_end = (math.pi - math.atan2(2.0 * zeta * wd, 1.0 - 2.0 * zeta * zeta)) / wd
    return -math.exp(-zeta * t_end) * (math.cos(wd * t_end) - zeta / wd * math.sin(wd * t_end))


def damping_ratio(restitution: float) -> float:
    """Damping ratio ζ whose clamped spring–dashpot contact rebounds with ``restitution`` (0.05..1)."""
    if not 0.05 <= restitution <= 1.0:
        raise ValueError(f"restitution={restitution}: allowed 0.05 ≤ ε ≤ 1")
    if restitution == 1.0:
        return 0.0
    lo, hi = 0.0, 0.7
    for _ in range(80):  # bisection: ε(ζ) decreases monotonically on [0, 0.7]
        mid = 0.5 * (lo + hi)
        if restitution_of(mid) > restitution:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Materials:
    """Cube, contact and wall parameters (SI). The defaults are the study's dice where it gives them."""

    side_m: float = 5e-3
    """Cube side d, m."""
    mass_kg: float = 0.123e-3
    """Cube mass m, kg."""
    rounding: float = 0.1
    """Vertex-sphere and edge-cylinder radius r_s as a fraction of d (the study: 0.1)."""
    k_n: float = 2.4e4
    """Normal stiffness of one contact, N/m (same for cube–cube and cube–wall)."""
    kt_over_kn: float = 2.0 / 7.0
    """Tangential stiffness k_t / k_n (2/7 makes the tangential and normal periods of a sphere match).
    Elasticity puts it between 2/7 and 1. A soft k_t makes impacts nearly frictionless and leaves
    lasting contacts their full static friction."""
    kt_over_kn_wall: float | None = None
    """k_t / k_n of the floor and wall contacts; None: the cube–cube ``kt_over_kn``. The study gives the
    planes only ε_w and μ_w, so a cube–cube calibration of k_t may leave the planes at the default 2/7
    (a soft k_t on the floor also makes its impacts nearly frictionless)."""
    restitution_wall: float = 0.8
    """ε_w of a cube landing flat on the floor or a wall (the study: 0.8)."""
    friction_wall: float = 0.2
    """μ_w against floor and walls (the study: 0.2)."""
    restitution_cube: float = 0.6
    """Cube–cube restitution for a face-to-face impact. Our choice (hard plastic dice rebound with about
    0.5–0.7); the study's cube–cube law is unknown, so this is a calibration parameter."""
    friction_cube: float = 0.47
    """μ_m between cubes (the dice's face-on-face friction, 0.47)."""
    wall_contacts_flat: int = 4
    """Contacts in parallel for the wall-damping calibration (a cube flat on the floor: 4 vertices)."""
    cube_contacts_face: int = 8
    """Contacts in parallel for the cube–cube calibration (face to face: 4 + 4 vertices)."""
    shared_contacts: bool = False
    """Share the dashpots among the sub-contacts that carry one contact (docs/contact_law.md): the
    vertex terms touching one plane, or all the terms of a cube pair, together keep the damping ratio
    of the restitution set, so that a cube landing flat, on an edge or on a vertex rebounds with it.
    Off: each dashpot is fixed for the flat configuration (``wall_contacts_flat``,
    ``cube_contacts_face``), and a landing on fewer contacts is less damped."""

    def __post_init__(self) -> None:
        positive = ("side_m", "mass_kg", "k_n", "kt_over_kn", "kt_over_kn_wall")
        for name in positive:
            v = getattr(self, name)
            if v is None and name == "kt_over_kn_wall":  # None: the planes follow kt_over_kn
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Materials.{name}={v!r}: must be a positive finite number")
        if not 0.01 <= self.rounding <= 0.45:
            raise ValueError(f"Materials.rounding={self.rounding}: allowed 0.01..0.45 (r_s / d)")
        for name in ("restitution_wall", "restitution_cube"):
            v = getattr(self, name)
            if not 0.05 <= v <= 1.0:
                raise ValueError(f"Materials.{name}={v}: allowed 0.05 ≤ ε ≤ 1")
        for name in ("friction_wall", "friction_cube"):
            v = getattr(self, name)
            if not 0.0 <= v <= 5.0:
                raise ValueError(f"Materials.{name}={v}: allowed 0 ≤ μ ≤ 5")
        if not isinstance(self.shared_contacts, bool):
            raise ValueError(f"Materials.shared_contacts={self.shared_contacts!r}: must be true or false")
        for name in ("wall_contacts_flat", "cube_contacts_face"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"Materials.{name}: must be ≥ 1")

    @property
    def r_s(self) -> float:
        """Rounding radius r_s, m."""
        return self.rounding * self.side_m

    @property
    def half_core(self) -> float:
        """Half-side h of the core cube (the skeleton), m: d/2 - r_s."""
        return 0.5 * self.side_m - self.r_s

    @property
    def inertia(self) -> float:
        """Moment of inertia about any axis through the centre, kg m² (m d²/6, isotropic)."""
        return self.mass_kg * self.side_m**2 / 6.0

    @property
    def k_t(self) -> float:
        """Tangential stiffness of one cube–cube contact, N/m."""
        return self.k_n * self.kt_over_kn

    @property
    def wall_kt_over_kn(self) -> float:
        """k_t / k_n of the floor and wall contacts (``kt_over_kn_wall``, else ``kt_over_kn``)."""
        return self.kt_over_kn if self.kt_over_kn_wall is None else self.kt_over_kn_wall

    @property
    def k_t_wall(self) -> float:
        """Tangential stiffness of one floor or wall contact, N/m."""
        return self.k_n * self.wall_kt_over_kn

    @property
    def damping_wall(self) -> float:
        """γ_n of one wall/floor contact, N s/m."""
        z = damping_ratio(self.restitution_wall)
        return 2.0 * z * math.sqrt(self.mass_kg * self.k_n / self.wall_contacts_flat)

    @property
    def damping_cube(self) -> float:
        """γ_n of one cube–cube contact, N s/m."""
        z = damping_ratio(self.restitution_cube)
        return 2.0 * z * math.sqrt(0.5 * self.mass_kg * self.k_n / self.cube_contacts_face)

    @property
    def damping_t_wall(self) -> float:
        """γ_t of one wall/floor contact, N s/m (the normal damping ratio: γ_n √(k_t / k_n))."""
        return self.damping_wall * math.sqrt(self.wall_kt_over_kn)

    @property
    def damping_t_cube(self) -> float:
        """γ_t of one cube–cube contact, N s/m (the normal damping ratio: γ_n √(k_t / k_n))."""
        return self.damping_cube * math.sqrt(self.kt_over_kn)

    def contact_time(self) -> float:
        """Duration of a single-vertex impact on the floor, s: π / ω_d with ω_d = √(k_n/m)·√(1-ζ²)."""
        z = damping_ratio(self.restitution_wall) / math.sqrt(self.wall_contacts_flat)
        return math.pi / (math.sqrt(self.k_n / self.mass_kg) * math.sqrt(1.0 - z * z))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Materials:
        return cls(**data)


@dataclass
class CubeState:
    """Positions (N,3) m, orientations (N,4) unit quaternions (w,x,y,z) body→lab, velocities (N,3) m/s and
    angular velocities (N,3) rad/s in the lab frame."""

    positions: np.ndarray
    orientations: np.ndarray
    velocities: np.ndarray
    angular_velocities: np.ndarray

    def __post_init__(self) -> None:
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float64)
        n = self.positions.shape[0] if self.positions.ndim == 2 else -1
        if n < 1 or self.positions.shape[1] != 3:
            raise ValueError(f"positions: need shape (N, 3) with N ≥ 1, got {self.positions.shape}")
        for name, cols in (("orientations", 4), ("velocities", 3), ("angular_velocities", 3)):
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (n, cols):
                raise ValueError(f"{name}: need shape ({n}, {cols}), got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: contains NaN or infinity")
            setattr(self, name, arr)
        norms = np.linalg.norm(self.orientations, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-6):
            raise ValueError("orientations: quaternions must have unit norm")

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    def copy(self) -> CubeState:
        return CubeState(self.positions.copy(), self.orientations.copy(), self.velocities.copy(),
                         self.angular_velocities.copy())


@dataclass(frozen=True)
class Scene:
    """N_x × N_y cubes on a square lattice in an open box whose floor moves as the protocol says.

    lattice         (N_x, N_y) cubes per side (1..60 each)
    model           "spherocube" or "wireframe" (see twin.shapes)
    materials       Materials (SI)
    spacing         lattice spacing / d (the study: 1.001)
    height          initial centre height above the floor / d (the study: 0.501)
    margin          λ / d: the box is N d + λ wide (the study: 0.3)
    v0_m_s          initial velocity components uniform in [-v0, v0], m/s (the study: 0.05)
    w0_rad_s        initial angular velocity components uniform in [-w0, w0], rad/s; None: v0/(√3 d)
    walls           False removes the four walls (floor only), for tests on an unbounded plane
    box_m           (L_x, L_y) override of the box size, m
    gravity         gravity vector, m/s² (tilt it to model an inclined floor)

    The floor and the walls touch the cubes' vertex spheres only, as in the study: a cube lying on an
    edge or a face touches the floor with 2 or 4 spheres.
    """

    lattice: tuple[int, int] = (30, 30)
    model: str = "spherocube"
    materials: Materials = field(default_factory=Materials)
    spacing: float = 1.001
    height: float = 0.501
    margin: float = 0.3
    v0_m_s: float = 0.05
    w0_rad_s: float | None = None
    walls: bool = True
    box_m: tuple[float, float] | None = None
    gravity: tuple[float, float, float] = (0.0, 0.0, -G)

    def __post_init__(self) -> None:
        lat = self.lattice
        if isinstance(lat, int):
            lat = (lat, lat)
        lat = tuple(lat)
        if len(lat) != 2 or not all(isinstance(v, (int, np.integer)) and 1 <= v <= 60 for v in lat):
            raise ValueError(f"lattice={self.lattice!r}: need (N_x, N_y) integers within 1..60")
        object.__setattr__(self, "lattice", (int(lat[0]), int(lat[1])))
        check_model(self.model)
        if not self.spacing >= 1.0:
            raise ValueError(f"spacing={self.spacing}: must be ≥ 1 (cubes may not start overlapping)")
        if not self.height >= 0.5:
            raise ValueError(f"height={self.height}: must be ≥ 0.5 d (above the floor)")
        if not self.margin >= 0.0:
            raise ValueError(f"margin={self.margin}: must be ≥ 0")
        if self.box_m is not None:
            object.__setattr__(self, "box_m", (float(self.box_m[0]), float(self.box_m[1])))
        object.__setattr__(self, "gravity", tuple(float(g) for g in self.gravity))
        if len(self.gravity) != 3:
            raise ValueError(f"gravity={self.gravity}: need a 3-vector in m/s²")
        lx, ly = self.box
        d = self.materials.side_m
        if (lat[0] - 1) * self.spacing * d + d > lx or (lat[1] - 1) * self.spacing * d + d > ly:
            raise ValueError(f"the {lat[0]}×{lat[1]} lattice at spacing {self.spacing} d does not fit "
                             f"the box {lx:.4g}×{ly:.4g} m")

    @property
    def n(self) -> int:
        return self.lattice[0] * self.lattice[1]

    @property
    def box(self) -> tuple[float, float]:
        """Inner box size (L_x, L_y), m; walls at 0 and L."""
        if self.box_m is not None:
            return self.box_m
        d = self.materials.side_m
        return (self.lattice[0] * d + self.margin * d, self.lattice[1] * d + self.margin * d)

    @property
    def w0(self) -> float:
        d = self.materials.side_m
        return self.w0_rad_s if self.w0_rad_s is not None else self.v0_m_s / (math.sqrt(3.0) * d)

    def lattice_sites(self) -> np.ndarray:
        """(N, 3) initial centres: the lattice centred in the box at height ``height`` d, m."""
        d = self.materials.side_m
        nx, ny = self.lattice
        lx, ly = self.box
        a = self.spacing * d
        x0 = 0.5 * (lx - (nx - 1) * a)
        y0 = 0.5 * (ly - (ny - 1) * a)
        ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        pos = np.empty((nx * ny, 3))
        pos[:, 0] = x0 + a * ix.ravel()
        pos[:, 1] = y0 + a * iy.ravel()
        pos[:, 2] = self.height * d
        return pos

    def initial_state(self, seed: int = 0) -> CubeState:
        """The study's initial state: lattice sites, upright, uniform random v and ω from ``seed``."""
        rng = np.random.default_rng(seed)
        n = self.n
        pos = self.lattice_sites()
        quat = np.zeros((n, 4))
        quat[:, 0] = 1.0
        vel = rng.uniform(-self.v0_m_s, self.v0_m_s, size=(n, 3))
        omg = rng.uniform(-self.w0, self.w0, size=(n, 3))
        return CubeState(pos, quat, vel, omg)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["materials"] = self.materials.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict) -> Scene:
        data = dict(data)
        data["materials"] = Materials.from_dict(data["materials"])
        data["lattice"] = tuple(data["lattice"])
        if data.get("box_m") is not None:
            data["box_m"] = tuple(data["box_m"])
        data["gravity"] = tuple(data["gravity"])
        return cls(**data)




def cubes_at(positions, orientations=None, velocities=None, angular_velocities=None) -> CubeState:
    """A CubeState from centres (N,3) m; orientations default upright, velocities default zero."""
    pos = np.atleast_2d(np.asarray(positions, dtype=np.float64))
    n = pos.shape[0]
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) if orientations is None else orientations
    vel = np.zeros((n, 3)) if velocities is None else velocities
    omg = np.zeros((n, 3)) if angular_velocities is None else angular_velocities
    return CubeState(pos, np.atleast_2d(quat), np.atleast_2d(vel), np.atleast_2d(omg))


__all__ = ["MODELS", "CubeState", "Materials", "Scene", "cubes_at", "damping_ratio", "restitution_of"]
