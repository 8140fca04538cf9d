"""The simulated camera: cube poses rendered as a camera above the box would see them.

    view = CameraView(box=(0.1515, 0.1515), side=0.005)        # 1280 × 1024, 0.5 m above the floor
    img = render(view, frame)                                   # (H, W) uint8, from a twin.frame.Frame
    cap = SimCapture(view, poses, clock)                       # VideoCapture look-alike for drivers.camera

Geometry. A pinhole camera ``height_m`` above the floor looks straight down at the box's centre
(``tilt_deg`` tilts it about the image's x and y axes); the focal length is chosen so that the box
with its walls fills ``fill`` of the shorter image side. Heights are measured from the floor (the camera
rides with the box; the plate's motion, a fraction of a millimetre, is left out). Image x runs along
the box's x, image y against the box's y (the box's origin is bottom left in the image).

What is drawn, back to front (painter's order by height): the floor (dark), the shadows of the cubes
on it, the box's walls (dark inner faces, a light rim on top), the cubes in the layer, the shadows of
cubes above the layer on the layer, the cubes above it. Each cube shows the faces turned towards the
camera, shaded by the angle between their normal and the light (``light_elevation_deg``,
``light_azimuth_deg``) plus ``ambient``; a face's rounded edges (0.1 d, the twin's rounding) are drawn
as a darker border, and the top face carries its die's pips (opposite faces sum to 7: +z 1, +x 2, +y 3).

Options (all off by default): ``noise`` (σ of Gaussian sensor noise, grey levels), ``blur_px`` (σ of a
Gaussian blur, px), ``uneven`` (relative amplitude of a smooth light gradient and vignette),
``tilt_deg`` (the camera's tilt), ``seed`` for the noise.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers.errors import SetpointError

SHIFT = 4
"""Sub-pixel bits of the polygon and circle coordinates handed to OpenCV (1/16 px)."""
_S = 1 << SHIFT

PIPS = {1: [(0, 0)], 2: [(-1, -1), (1, 1)], 3: [(-1, -1), (0, 0), (1, 1)],
        4: [(-1, -1), (-1, 1), (1, -1), (1, 1)], 5: [(-1, -1), (-1, 1), (0, 0), (1, -1), (1, 1)],
        6: [(-1, -1), (-1, 0), (-1, 1), (1, -1), (1, 0), (1, 1)]}
"""Pip positions of each face value, in units of PIP_OFFSET along the face's two axes; all point-symmetric."""
PIP_OFFSET = 0.25
PIP_RADIUS = 0.075
ROUNDING = 0.1
"""Rounded edge width as a fraction of d (the twin's r_s)."""



@dataclass
class CameraView:
    """Where the simulated camera is and what it sees; see the module docstring. Lengths in m."""

    box: tuple[float, float]
    side: float
    width: int = 1280
    height: int = 1024
    height_m: float = 0.5
    fill: float = 0.94
    tilt_deg: tuple[float, float] = (0.0, 0.0)
    wall_height: float | None = None  # default 4 d
    wall_thickness: float | None = None  # default 2 d
    light_elevation_deg: float = 60.0
    light_azimuth_deg: float = 30.0
    ambient: float = 0.2
    cube_albedo: float = 0.85
    floor_level: int = 30
    rim_level: int = 170
    wall_level: int = 45
    noise: float = 0.0
    blur_px: float = 0.0
    uneven: float = 0.0
    seed: int = 0
    _rng: np.random.Generator | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.box = (float(self.box[0]), float(self.box[1]))
        d = float(self.side)
        if not (d > 0 and self.box[0] > d and self.box[1] > d):
            raise SetpointError("sim camera", f"side={self.side}, box={self.box}: need 0 < d < L_x, L_y (m)")
        if self.wall_height is None:
            self.wall_height = 4 * d
        if self.wall_thickness is None:
            self.wall_thickness = 2 * d
        if not self.height_m > self.wall_height + 2 * d:
            raise SetpointError("sim camera", f"height_m={self.height_m}: the camera must be above the walls "
                                              f"and a stacked cube (> {self.wall_height + 2 * d:.3g} m)")
        if any(abs(t) > 10 for t in self.tilt_deg):
            raise SetpointError("sim camera", f"tilt_deg={self.tilt_deg}: allowed up to 10° about each axis")
        for name in ("noise", "blur_px", "uneven"):
            if getattr(self, name) < 0:
                raise SetpointError("sim camera", f"{name}={getattr(self, name)}: must be >= 0")
        lx, ly = self.box
        t = self.wall_thickness
        half = max(0.5 * (lx + 2 * t) * self.height / self.width, 0.5 * (ly + 2 * t))
        self.focal_px = self.fill * 0.5 * self.height * (self.height_m - self.wall_height) / half
        tx, ty = (math.radians(v) for v in self.tilt_deg)
        rx = np.array([[1, 0, 0], [0, math.cos(tx), -math.sin(tx)], [0, math.sin(tx), math.cos(tx)]])
        ry = np.array([[math.cos(ty), 0, math.sin(ty)], [0, 1, 0], [-math.sin(ty), 0, math.cos(ty)]])
        # camera axes in the world: x_cam = +x, y_cam = −y (image y down), optical axis −z
        base = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
        self.world_to_cam = (rx @ ry) @ base
        self.centre = np.array([0.5 * lx, 0.5 * ly, self.height_m])
        el, az = math.radians(self.light_elevation_deg), math.radians(self.light_azimuth_deg)
        self.light = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        self._rng = np.random.default_rng(self.seed)
        self._gain = None

    @property
    def side_px(self) -> float:
        """Apparent side of a cube's top face in the layer at the image centre, px."""
        return self.focal_px * self.side / (self.height_m - self.side)

    def project(self, pts: np.ndarray) -> np.ndarray:
        """(…, 3) world points (z from the floor), m → (…, 2) pixel coordinates."""
        c = (np.asarray(pts, float) - self.centre) @ self.world_to_cam.T
        z = c[..., 2]
        return np.stack([0.5 * self.width + self.focal_px * c[..., 0] / z,
                         0.5 * self.height + self.focal_px * c[..., 1] / z], axis=-1)

    def box_corners_px(self, z: float | None = None) -> np.ndarray:
        """(4, 2) pixels of the box's inner corners at height z (default: the rim, the walls' top):
        (0, 0), (L_x, 0), (L_x, L_y), (0, L_y)."""
        z = self.wall_height if z is None else z
        lx, ly = self.box
        return self.project(np.array([[0, 0, z], [lx, 0, z], [lx, ly, z], [0, ly, z]], float))

    def light_gain(self) -> np.ndarray:
        """(H, W) float32 factor of the uneven light (ones when ``uneven`` is 0)."""
        if self._gain is None:
            yy, xx = np.mgrid[0:self.height, 0:self.width].astype(np.float32)
            u = (xx - 0.5 * self.width) / self.width
            v = (yy - 0.5 * self.height) / self.height
            g = 1.0 + self.uneven * (0.8 * u - 0.5 * v - 1.2 * (u * u + v * v))
            self._gain = g.astype(np.float32)
        return self._gain


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) → (N, 3, 3) rotation matrices (body → lab)."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def _poly(img, pts, level) -> None:
    cv2.fillConvexPoly(img, np.round(pts * _S).astype(np.int32), int(level), cv2.LINE_AA, SHIFT)


def die_faces(n: int) -> np.ndarray:
    """(n, 6) the value on each body face (+x, −x, +y, −y, +z, −z) of n dice, opposite faces summing
    to 7; cube i shows 1 + i mod 6 on its +z face, so an upright crystal shows every value."""
    top = 1 + np.arange(n) % 6
    out = np.empty((n, 6), np.int64)
    out[:, 4], out[:, 5] = top, 7 - top
    pairs = {1: (2, 3), 6: (2, 3), 2: (1, 3), 5: (1, 3), 3: (1, 2), 4: (1, 2)}
    for v, (a, b) in pairs.items():
        m = top == v
        out[m, 0], out[m, 1], out[m, 2], out[m, 3] = a, 7 - a, b, 7 - b
    return out


_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_QUAD = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], float)


def render(view: CameraView, frame=None, *, positions=None, orientations=None, floor_z: float = 0.0,
           values: np.ndarray | None = None) -> np.ndarray:
    """The camera image (H, W) uint8 of a frame (``twin.frame.Frame``) or of ``positions`` (N, 3) m and
    ``orientations`` (N, 4) quaternions. ``values`` (N, 6): the die value on each body face
    (default :func:`die_faces`)."""
    if frame is not None:
        positions, orientations, floor_z = frame.positions, frame.orientations, frame.floor_z
    pos = np.asarray(positions, float).copy()
    n = pos.shape[0]
    pos[:, 2] -= floor_z
    rot = quat_to_matrix(orientations)
    values = die_faces(n) if values is None else np.asarray(values)
    d = view.side
    half = 0.5 * d
    cam = view.centre
    img = np.full((view.height, view.width), view.floor_level, np.uint8)
    corners = pos[:, None, :] + half * np.einsum("nij,kj->nki", rot, _SIGNS)          # (N, 8, 3)
    upper = pos[:, 2] > 0.9 * d
    mask = np.zeros_like(img)
    _shadows(view, mask, corners, 0.0)
    _darken(img, mask, 0.45)
    _walls(view, img)
    # face k = 2a + (0: +, 1: −) along body axis a
    normals = np.stack([rot[:, :, k // 2] * (1.0 if k % 2 == 0 else -1.0) for k in range(6)], 1)  # (N,6,3)
    fc = pos[:, None, :] + half * normals
    visible = np.einsum("nkj,nkj->nk", normals, cam - fc) > 0
    level = 255.0 * view.cube_albedo * np.clip(view.ambient + np.clip(normals @ view.light, 0, None), 0, 1)
    axes_u = np.stack([rot[:, :, (k // 2 + 1) % 3] for k in range(6)], 1)
    axes_v = np.stack([rot[:, :, (k // 2 + 2) % 3] for k in range(6)], 1)
    quad = (_QUAD[None, None, :, 0, None] * axes_u[:, :, None, :]
            + _QUAD[None, None, :, 1, None] * axes_v[:, :, None, :])                   # (N, 6, 4, 3)
    full_i = np.round(view.project(fc[:, :, None, :] + half * quad) * _S).astype(np.int32)
    core_px = view.project(fc[:, :, None, :] + half * (1 - 2 * ROUNDING) * quad)
    core_i = np.round(core_px * _S).astype(np.int32)
    top = np.argmax(normals[:, :, 2], axis=1)
    pip_xy, pip_r, pip_level = [None] * n, [None] * n, [0] * n
    tv = values[np.arange(n), top]
    for v, offs in PIPS.items():
        idx = np.flatnonzero(tv == v)
        if idx.size == 0:
            continue
        o = np.array(offs, float) * (2 * half * PIP_OFFSET)
        u, w = axes_u[idx, top[idx]], axes_v[idx, top[idx]]
        p3 = (fc[idx, top[idx]][:, None, :] + o[None, :, 0:1] * u[:, None, :]
              + o[None, :, 1:2] * w[:, None, :])
        px = np.round(view.project(p3) * _S).astype(np.int32)
        dist = (p3 - cam) @ view.world_to_cam[2]
        nz = np.abs(normals[idx, top[idx], 2])
        r = np.maximum(_S, np.round(view.focal_px * 2 * half * PIP_RADIUS / dist * np.sqrt(nz)[:, None] * _S))
        for j, i in enumerate(idx):
            pip_xy[i], pip_r[i] = px[j], r[j].astype(int)
            pip_level[i] = int(0.12 * level[i, top[i]])
    dist_cam = np.linalg.norm(pos - cam, axis=1)
    vis_list = [np.flatnonzero(row).tolist() for row in visible]
    lv_list = level.astype(int).tolist()
    dark_list = (0.55 * level).astype(int).tolist()
    top_list = top.tolist()
    for layer in (False, True):
        if layer:
            ups = np.flatnonzero(upper)
            if ups.size == 0:
                break
            mask[:] = 0
            _shadows(view, mask, corners[ups], d)
            _darken(img, mask, 0.5)
        sel = np.flatnonzero(upper == layer)
        for i in sel[np.argsort(-dist_cam[sel])].tolist():  # far cubes first: near ones hide sides
            fi, ci, lv = full_i[i], core_i[i], lv_list[i]
            for k in vis_list[i]:
                cv2.fillConvexPoly(img, fi[k], dark_list[i][k], cv2.LINE_AA, SHIFT)
                cv2.fillConvexPoly(img, ci[k], lv[k], cv2.LINE_AA, SHIFT)
            if top_list[i] in vis_list[i] and pip_xy[i] is not None:
                for (x, y), rr in zip(pip_xy[i].tolist(), pip_r[i].tolist(), strict=True):
                    cv2.circle(img, (x, y), rr, pip_level[i], -1, cv2.LINE_AA, SHIFT)
    out = img
    if view.uneven > 0:
        out = np.clip(out.astype(np.float32) * view.light_gain(), 0, 255).astype(np.uint8)
    if view.blur_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), view.blur_px)
    if view.noise > 0:
        noise = view._rng.normal(0.0, view.noise, out.shape).astype(np.float32)
        out = np.clip(out.astype(np.float32) + noise, 0, 255).astype(np.uint8)
    return out


def _shadows(view: CameraView, mask: np.ndarray, corners: np.ndarray, z0: float) -> None:
    """Fill into ``mask`` the shadows of cubes (corners (M, 8, 3)) cast along the light onto z = z0."""
    lit = view.light
    sh = corners[..., :2] - (corners[..., 2:3] - z0) * lit[:2] / lit[2]
    px = np.round(view.project(np.concatenate([sh, np.full(sh.shape[:2] + (1,), z0)], -1)) * _S)
    px = px.astype(np.int32)
    for j in range(px.shape[0]):
        cv2.fillConvexPoly(mask, cv2.convexHull(px[j]), 255, cv2.LINE_AA, SHIFT)


def _darken(img: np.ndarray, mask: np.ndarray, factor: float) -> None:
    """img ← img · (1 − (1 − factor)·mask/255), in place."""
    m = mask.astype(np.float32) * ((1.0 - factor) / 255.0)
    img[:] = np.clip(img.astype(np.float32) * (1.0 - m), 0, 255).astype(np.uint8)


def _walls(view: CameraView, img: np.ndarray) -> None:
    lx, ly = view.box
    t, hw = view.wall_thickness, view.wall_height
    inner = np.array([[0, 0], [lx, 0], [lx, ly], [0, ly]], float)
    outer = np.array([[-t, -t], [lx + t, -t], [lx + t, ly + t], [-t, ly + t]], float)
    top_in = view.project(np.c_[inner, np.full(4, hw)])
    top_out = view.project(np.c_[outer, np.full(4, hw)])
    bottom_in = view.project(np.c_[inner, np.zeros(4)])
    for k in range(4):  # inner faces, then the rim as four trapezoids
        j = (k + 1) % 4
        _poly(img, np.array([bottom_in[k], bottom_in[j], top_in[j], top_in[k]]), view.wall_level)
    for k in range(4):
        j = (k + 1) % 4
        _poly(img, np.array([top_in[k], top_in[j], top_out[j], top_out[k]]), view.rim_level)


# ---------------------------------------------------------------- poses and the capture ------------


def lattice_poses(box: tuple[float, float], side: float, n: int = 30, spacing: float = 1.001):
    """(N, 3) centres and (N, 4) quaternions of an n × n crystal centred in the box, resting on the
    floor (the twin's initial lattice)."""
    lx, ly = box
    a = spacing * side
    ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    pos = np.zeros((n * n, 3))
    pos[:, 0] = 0.5 * (lx - (n - 1) * a) + a * ix.ravel()
    pos[:, 1] = 0.5 * (ly - (n - 1) * a) + a * iy.ravel()
    pos[:, 2] = 0.5 * side
    q = np.zeros((n * n, 4))
    q[:, 0] = 1.0
    return pos, q


class FramePoses:
    """Poses at bench time t from a twin run's frames (``twin.frames.FrameFile`` or a list of
    ``Frame``): the latest frame at or before t − ``t_quench`` (bench time of the twin's t = 0)."""

    def __init__(self, frames, t_quench: float = 0.0):
        self.frames = frames
        self.t_quench = float(t_quench)
        self._times = np.array([f.t for f in frames]) if isinstance(frames, list) else frames.times()
        if self._times.size == 0:
            raise SetpointError("sim camera", "the twin run to replay holds no frames")
        first = frames[0]
        self.box, self.side = tuple(first.box), float(first.side)

    def __call__(self, t: float):
        k = int(np.searchsorted(self._times, t - self.t_quench, side="right")) - 1
        return self.frames[max(0, k)]


class StaticPoses:
    """The same poses at every time (default: the 30 × 30 crystal in the twin's default box)."""

    def __init__(self, positions=None, orientations=None, box=(0.1515, 0.1515), side=0.005, n=30):
        if positions is None:
            positions, orientations = lattice_poses(box, side, n)
        self.positions, self.orientations = np.asarray(positions), np.asarray(orientations)
        self.box, self.side = tuple(box), float(side)

    def __call__(self, t: float):
        from twin.frame import Frame  # plain data; no engine

        return Frame(t=t, positions=self.positions, orientations=self.orientations, floor_z=0.0,
                     side=self.side, box=self.box)


class SimCapture:
    """A ``cv2.VideoCapture`` look-alike for :class:`drivers.camera.Camera`: frame k is rendered at
    bench time k / fps on ``clock`` (``grab`` waits for it), from ``poses(t)`` (a Frame).

    ``drop_after`` (bench s) unplugs the camera then until ``reconnect_after`` (bench s), for the fault
    tests; ``BenchConfig.faults["camera"]`` sets both as ``drop_after=S&back_after=S``."""

    model = "shakelab simulated camera"

    def __init__(self, view: CameraView, poses: Callable, clock, fps: float = 30.0,
                 drop_after: float | None = None, back_after: float | None = None, color: bool = True):
        self.view, self.poses, self.clock = view, poses, clock
        self.fps = float(fps)
        self.drop_after, self.back_after = drop_after, back_after
        self.color = color
        self._t0 = clock.now()
        self._k = -1
        self._t = None
        self._open = True
        self._lock = threading.Lock()
        self.props = {cv2.CAP_PROP_FPS: self.fps, cv2.CAP_PROP_FRAME_WIDTH: float(view.width),
                      cv2.CAP_PROP_FRAME_HEIGHT: float(view.height)}

    def isOpened(self) -> bool:  # noqa: N802 - VideoCapture's name
        return self._open

    def _unplugged(self, t: float) -> bool:
        if self.drop_after is None or t < self.drop_after:
            return False
        return self.back_after is None or t < self.back_after

    def grab(self) -> bool:
        with self._lock:
            now = self.clock.now()
            k = max(self._k + 1, int(math.floor((now - self._t0) * self.fps)))
            t_k = self._t0 + k / self.fps
            if t_k > now:
                self.clock.sleep(t_k - now)
            if self._unplugged(t_k):
                self._open = False
                return False
            self._k, self._t = k, t_k
            return True

    def retrieve(self):
        img = render(self.view, self.poses(self._t))
        return True, (cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if self.color else img)

    def read(self):
        return self.retrieve() if self.grab() else (False, None)

    def get(self, prop) -> float:
        return float(self.props.get(prop, 0.0))

    def set(self, prop, value) -> bool:
        if prop == cv2.CAP_PROP_FPS and value > 0:
            self.fps = float(value)
            self.props[prop] = self.fps
        return prop == cv2.CAP_PROP_FPS

    def reopen(self) -> None:
        self._open = not self._unplugged(self.clock.now())

    def release(self) -> None:
        self._open = False


__all__ = ["CameraView", "FramePoses", "SimCapture", "StaticPoses", "lattice_poses", "quat_to_matrix",
           "render"]
