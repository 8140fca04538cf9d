"""The bench seen from above: cubes found and tracked in camera frames, handed to twin.observables.

    geo = find_box(first_image, box=(0.1515, 0.1515), side=0.005, camera_height_m=0.5)
    va = VideoAnalyser(geo)                       # or BoxGeometry.from_corners(corners_px, ...)
    for frame in camera_frames:                   # drivers.camera.CameraFrame, or (t_s, image)
        res = va.update(frame.t_s, frame.image)   # res.phi_s, res.n_c, res.layer (LayerResult), ...
    summary = va.summary(t_end_s)                 # τ_m (MeltingDetector), τ_{N_c}, series

Nothing here runs the twin's engine: the tracked cubes become :class:`twin.frame.Frame` objects and the
twin's own :class:`LayerObservables` (Φ_s, g(r)), :class:`EscapeTracker` (N_c, same escape definition)
and :class:`MeltingDetector` (τ_m) read them — one definition for the bench and the twin.

**The box** (:func:`find_box`): the walls' rim must be lighter than the floor and the walls' inner
faces all round (a light rim on a dark box, as on the simulated bench). The rim's inner edge is the
hole of the largest light ring in the image; each side is a line fitted to that edge, the four
intersections are the box's inner corners at the rim's height. Otherwise the operator gives the
corners (``BoxGeometry.from_corners``, ``--box-corners``), at the rim or at the floor
(``corner_height_m``). From the corners, the image centre as the principal point, and the camera's
height above the floor: a homography to box coordinates in the plane of the corners, and the camera's
position (the homography decomposed), so that a point seen at height z is put where the ray through it
meets that height — the layer's top faces (z = d) and those of cubes on top (z = 2 d) are corrected for
parallax separately (at 0.5 m, a top face at the box's edge would otherwise be off by 0.15 d).

**Cubes** (:meth:`VideoAnalyser.detect`): a top face is a region brighter than its surroundings
(adaptive threshold over ~1.5 d, so uneven light cancels) and within ``peak_fraction`` (0.75) of the
brightest pixel within d, separated from its neighbours by the face's
darker rounded edges; pips are holes inside it, ignored by taking the region's outer contour. Centre:
the contour's centroid (dice pip patterns are point-symmetric); in-plane angle and side lengths: the
contour's minimum-area rectangle; tilt: arccos(short/long side) relative to an upright face, when
that ratio is below ``TILT_RATIO`` in ``TILT_FRAMES`` (2) full views running (a face cut short by a
cube in flight passing over it, or by its shadow, is so for a frame; a tilted cube rests on its edge;
stored 30 × 30 twin melts: of the faces foreshortened in one view, half are of cubes tilted by less
than 10°). A face seen in part (its rectangle shorter than the crystal's face on a side) is a square
of the crystal's face size all the same: its centre lies within half the shortfall of the rectangle's
centre along that side, and is put at the point of that range nearest where the cube was placed
last (:meth:`VideoAnalyser._square_fit`; the part not seen is where the cube was), not at the
centroid of the part seen (0.2 d off for a face half hidden).

**Where the observables see each cube.** The tracks (nearest-match positions, anchors) serve the
tests above; the positions handed to the observables are the cubes' *places*: a cube seen is placed
at its face (centred as a square where it is seen in part), a cube on top at its track, and a cube of
the layer not seen — under cubes on top or in flight, a third of the layer and more in a twin melt at
Γ_f ≈ 4 — moves with the cubes seen within ``FLOW`` d of it (their mean step,
:meth:`VideoAnalyser._follow_flow`): a patch of crystal under a pile drifts and rattles as one, and a
place kept from seconds ago would break its neighbours' bonds (ψ₄) though it is still crystal.

**In the layer or on top.** From above, a cube lying on the layer differs from one in it by a few %
in apparent size and brightness — not enough to decide. Two cues decide, each tested per face and
frame:

- *Overlap* (always): a cube on top hides (part of) the cubes it lies over. Each cube is tracked
  (nearest match within ``gate`` d of its last position); a detected face within ``OVER`` d of the
  last position of a cube hidden or seen only in part (a face smaller than ``PARTIAL`` of the
  median, whose centroid is not its centre) lies over it, and counts when it is seen whole and flat
  (``FLAT`` of the median area: a cube leaning over its neighbour in the layer shows less).
- *Shadow* (when the light's azimuth is given, ``light_azimuth_deg``; the simulated bench's is
  30°): a cube above the layer casts a shadow on it that reaches beyond its face, along the light's
  direction on the floor, the farther the higher it is. At ``SHADOW_AT`` = 1 d from the face's centre
  the shadow of a cube whose centre is higher than ~1.2 d — the escape height — lies on the layer;
  that of a cube of a flying region of the layer, or of one tilted in it, does not reach there. A face
  with the layer there between ``SHADOW_BAND`` of its own brightness, within ``SHADOW_OVER`` d of a
  cube seen in part or hidden (over it, as the escape definition asks; a cube thrown straight up
  above its own site is over none), is over the layer. This is the cue that finds cubes in flight
  and tilted, which most escapes in a shaken twin are (stored 30 × 30 twin melts: first seen at
  1.5–2 d, tilted 10–45°); without it the detector finds them late or not at all.

A face over the layer in ``CONFIRM`` (2) of ``WINDOW`` (3) frames running is a cube on top — the frames
counted are its track's, and those of a track that held such a face within ``CARRY`` (0.75) d per
frame of it in the frames before and sees none now (:meth:`VideoAnalyser._carry`: a cube leaving the
layer flies over its neighbours up to 0.7 d a frame, its face going from the track of one to the
next; stored 30 × 30 twin melts at Γ_f 4.2: the count ran up to 4 short without it) — at
z = 1.5 d, and stays on top until it is seen as no longer over in ``RELEASE`` (8) frames running; its
escape is dated to the first of those frames (at 30 frames/s, a bench at Γ_f ≈ 4 loses several
cubes a frame, and a count one frame late is several cubes short). A face over the layer near a cube
already on top is that cube (``RECLAIM``; :meth:`VideoAnalyser._reclaim`): a cube in flight moves
up to 0.7 d between frames and hides the cubes it passes over, whose tracks would otherwise take its
face and count its escape again. A cube newly on top is one that has escaped already, if one could
have got there (:meth:`VideoAnalyser._hand_over`): a cube on top whose track has lost it, or a track
whose escape was counted and that has been released to the layer since (``RECYCLE``), within 1 d +
0.7 d per frame since that track last saw it over the layer, anywhere in the box given time. An
escaped cube of a shaken twin stays on top for the run (stored 30 × 30 twin melts at Γ_f 3.6: none
is back in the layer within 9 s), bouncing and sliding across the box in seconds, and its track is
soon left on a face of the layer it passed (at 3.6, 5–9 s, a quarter to a half of the tracks on top
are not on a cube out of the layer); counted as a new escape wherever it is seen over the layer
again, it made the count run 16 high there. The twin's
:class:`EscapeTracker` then counts the escape (h = 1.5 d > 1.2 d, over a cube d/2 lower) with its
own hysteresis.

Faults: a frame of another size or not after the previous one raises :class:`VideoAnalysisError`
(``update``) — :func:`analyse_frames` flags and skips it; a gap in time (dropped frames, a camera
that came back) is flagged and the tracks resume from their last positions.
"""

from __future__ import annotations

import collections
import itertools
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from twin.frame import Frame
from twin.observables import EscapeEvent, EscapeTracker, LayerObservables, LayerResult, MeltingDetector

OVER = 0.62
"""A face closer than this (in d, floor plane) to a hidden or partly hidden cube's last position lies
over it. The escape definition's radius is 0.75 d, but a cube tilted in the layer, leaning over its
neighbour, shows its face's centre 0.2 d towards it, 0.66–0.75 d from it; a cube lying on the layer
between two cubes is 0.5 d from each (rendered melts: 0.27–0.59 d). A cube lying in the hollow of
four (0.71 d from each) counts once it hides one of them more."""
GATE = 0.6
"""Largest distance (in d) a tracked cube moves between frames and is still matched to its own face."""
PARTIAL = 0.88
"""A face with less than this fraction of the frame's median face area is a cube partly hidden."""
HOLLOW = 0.75
"""A whole face within this distance (in d) of two or more cubes seen only in part lies over their
corners (a cube in the hollow of four); a cube leaning in the layer hides part of one."""
ANCHOR = 0.95
"""The over test measures from where each cube was last seen whole (at least this fraction of the
median face area): a neighbour's face half in the shadow of a cube that has jumped, or partly hidden
by it, has its centroid off by 0.1 d and more."""
ANCHOR_AGE_S = 2.0
"""An anchor older than this (s) is not measured from: a cube not seen whole for that long is partly
hidden by its neighbours in a dense liquid, and where it was is no longer where it is."""
COVERED = 0.7
"""A cube seen with less than this fraction of the median face area is covered (by a cube on top)."""
FLAT = 0.93
"""A face on top is seen whole and flat: at least this fraction of the median face area (a cube tilted
by 25°, leaning over its neighbour in the layer, shows 0.9 of it; one lying on the layer 1.02)."""
MERGED = 1.6
"""A region larger than this many median faces, or longer than 1.25 × its width, is two faces run
together (never a cube on top)."""
TILT_RATIO = 0.85
"""A face whose short/long side ratio (relative to an upright face's) is below this is tilted by
arccos(ratio); above it the cube counts as upright (the ratio of an upright face scatters by a few %
in noisy, compressed frames, and arccos turns 0.94 into 20°, the solid test's limit)."""
TILT_FRAMES = 2
"""Full views running in which a face must be foreshortened to count as tilted."""
CONFIRM = 2
WINDOW = 3
"""A face seen over the layer in CONFIRM of WINDOW frames running is a cube on top (once: a cube
sliding or tilting in the layer, a neighbour in another's shadow for a frame)."""
RELEASE = 8
"""Frames running a cube on top must be seen as no longer over the layer to count as back in it: a track
left on a face of the layer while its cube flies on is released so, and its escape passes to the next
cube seen newly on top that it could be (``RECYCLE``), so the cube is not counted twice."""
SHADOW_AT = 1.0
"""Where the shadow test looks (in d from the face's centre, along the light's direction on the floor):
beyond the face's edge, inside the shadow a cube on top casts (up to 0.5 + 0.58 d at 60° elevation)
and outside the shorter one of a cube raised with its region of a flying layer (≤ 0.85 d)."""
SHADOW_BAND = (0.28, 0.7)
"""Shadowed layer relative to the lit face: the renderer's and a lamp's shadows halve it; the floor
seen through a vacancy is below 0.25."""
SHADOW_MIN_AREA = 0.5
"""A face smaller than this fraction of the median is too much hidden to place its shadow."""
SHADOW_OVER = 0.9
"""With a shadow, a face within this distance (in d) of a cube seen in part lies over it."""
HAND_OVER = True
"""Hand a cube on top that lost its track over to the track that sees it over the layer again."""
HAND_OVER_STEP = 0.7
"""How far (in d) a lost cube on top may have gone per frame since its track last saw it over the layer
(with no cap, however long ago: an escaped cube crosses the box on top of the layer in seconds)."""
RECYCLE = True
"""Tracks whose escape was counted and that are back in the layer take part in the hand-over (an escaped
cube whose track was left on the layer, :data:`RELEASE`)."""
CARRY = 0.75
"""A face over the layer takes the candidate frames of a track that held such a face this close (in d per
frame) in the last ``WINDOW`` − 1 frames and is hidden now (0: no; :meth:`VideoAnalyser._carry`)."""
RECLAIM = 1.2
"""A face over the layer this close (in d) to a cube on top that holds no such face is that cube."""
PIP_CLOSE = 0.25
"""Size (in d) of the max filter that closes pips, rounded edges and gaps before the shadow test."""
SQUARE_FIT = True
"""Place a cube whose face is seen in part where it was placed last, within what the visible part of
its face allows (:meth:`VideoAnalyser._square_fit`)."""
SQUARE_FIT_MIN = 0.03
"""A face whose visible rectangle falls short of the face size by less than twice this (in d) on
every side is seen whole."""
FLOW = 3.0
"""A cube of the layer not seen moves with the cubes seen within this distance (in d; 0: it stays
where it was last placed; :meth:`VideoAnalyser._follow_flow`)."""
FLOW_MAX = 0.2
"""A seen cube's step (in d) between frames counts as flow below this (a larger one is a face handed
from one track to another, or a jump)."""
FAR_GATE = 1.5
"""Second pass: a face no track claimed goes to a free track this close (in d): a fast jump."""


class VideoAnalysisError(ValueError):
    """A video, frame or setting the analysis cannot use; the message says what to give instead."""


def _to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 2:
        return image
    raise VideoAnalysisError(f"an image of shape {image.shape}: need (H, W) or (H, W, 3)")


# ---------------------------------------------------------------- geometry ----------------------------


@dataclass
class BoxGeometry:
    """Image ↔ box coordinates. corners_px (4, 2): the inner corners (0, 0), (L_x, 0), (L_x, L_y),
    (0, L_y) in pixels, at height ``corner_height_m`` above the floor; camera_height_m: the camera's
    optical centre above the floor (the homography's decomposition refines it: ``camera``)."""

    corners_px: np.ndarray
    box: tuple[float, float]
    side: float
    camera_height_m: float
    corner_height_m: float
    image_size: tuple[int, int]
    camera: np.ndarray = field(init=False)  # (3,) optical centre in box coordinates, z from the floor

    def __post_init__(self) -> None:
        c = np.asarray(self.corners_px, float)
        if c.shape != (4, 2) or not np.all(np.isfinite(c)):
            raise VideoAnalysisError(f"box corners {self.corners_px!r}: need 4 (x, y) pixel pairs, in the "
                                     "order (0, 0), (L_x, 0), (L_x, L_y), (0, L_y) of the box")
        self.corners_px = c
        lx, ly = self.box = (float(self.box[0]), float(self.box[1]))
        if not self.camera_height_m > self.corner_height_m + 2 * self.side:
            raise VideoAnalysisError(f"camera_height_m={self.camera_height_m}: the camera must be above "
                                     f"the corners ({self.corner_height_m} m) and a stacked cube")
        plane = np.array([[0, 0], [lx, 0], [lx, ly], [0, ly]], float)
        area = cv2.contourArea(c.astype(np.float32))
        if area < 0.01 * self.image_size[0] * self.image_size[1]:
            raise VideoAnalysisError(f"box corners {c.round(1).tolist()} enclose {area:.0f} px²: not a box "
                                     "in this image (give the inner corners in pixels)")
        self.to_plane = cv2.getPerspectiveTransform(c.astype(np.float32), plane.astype(np.float32))
        self.from_plane = np.linalg.inv(self.to_plane)
        self.camera = self._camera_centre()

    def _camera_centre(self) -> np.ndarray:
        """The optical centre from the homography (principal point at the image centre, square pixels;
        focal length from the box's apparent size at the stated camera height)."""
        w, h = self.image_size
        c = self.corners_px
        side_px = 0.25 * sum(np.linalg.norm(c[(k + 1) % 4] - c[k]) for k in range(4))
        mean_l = 0.5 * (self.box[0] + self.box[1])
        f = side_px * (self.camera_height_m - self.corner_height_m) / mean_l
        k = np.array([[f, 0, 0.5 * w], [0, f, 0.5 * h], [0, 0, 1.0]])
        m = np.linalg.inv(k) @ self.from_plane
        lam = 2.0 / (np.linalg.norm(m[:, 0]) + np.linalg.norm(m[:, 1]))
        r1, r2, t = lam * m[:, 0], lam * m[:, 1], lam * m[:, 2]
        if t[2] < 0:
            r1, r2, t = -r1, -r2, -t
        r = np.column_stack([r1, r2, np.cross(r1, r2)])
        u, _, vt = np.linalg.svd(r)
        r = u @ vt
        centre = -r.T @ t  # in plane coordinates, z towards the camera or away
        centre[2] = abs(centre[2]) + self.corner_height_m
        return centre

    @classmethod
    def from_corners(cls, corners_px, box, side, camera_height_m, image_size, corner_height_m=None):
        """Corners given by the operator; ``corner_height_m`` None: at the floor (0)."""
        return cls(np.asarray(corners_px, float), box, side, camera_height_m,
                   0.0 if corner_height_m is None else corner_height_m, image_size)

    def to_box(self, px: np.ndarray, z: np.ndarray | float) -> np.ndarray:
        """(M, 2) pixels of points at heights z (m above the floor) → (M, 2) box coordinates, m."""
        px = np.asarray(px, float).reshape(-1, 1, 2)
        p = cv2.perspectiveTransform(px, self.to_plane).reshape(-1, 2)
        cxy, hc = self.camera[:2], self.camera[2]
        scale = (hc - np.asarray(z, float)) / (hc - self.corner_height_m)
        return cxy + (p - cxy) * np.reshape(scale, (-1, 1))

    def to_image(self, xy: np.ndarray, z: np.ndarray | float) -> np.ndarray:
        """Inverse of :meth:`to_box`."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        cxy, hc = self.camera[:2], self.camera[2]
        scale = (hc - self.corner_height_m) / (hc - np.asarray(z, float))
        p = cxy + (xy - cxy) * np.reshape(scale, (-1, 1))
        return cv2.perspectiveTransform(p.reshape(-1, 1, 2), self.from_plane).reshape(-1, 2)

    @property
    def side_px(self) -> float:
        """Apparent side of a top face in the layer, px (at the box's centre)."""
        centre = np.array([[0.5 * self.box[0], 0.5 * self.box[1]]])
        a = self.to_image(centre, self.side)[0]
        b = self.to_image(centre + [self.side, 0.0], self.side)[0]
        return float(np.linalg.norm(b - a))

    def to_dict(self) -> dict:
        return {"corners_px": self.corners_px.round(3).tolist(), "corner_height_m": self.corner_height_m,
                "box_m": list(self.box), "side_m": self.side, "camera_height_m": self.camera_height_m,
                "camera_centre_m": self.camera.round(5).tolist(), "image_size": list(self.image_size)}


def _order_corners(pts: np.ndarray) -> np.ndarray:
    """Four image points → (0, 0), (L_x, 0), (L_x, L_y), (0, L_y): bottom left, bottom right, top right,
    top left in the image (image y runs against the box's y)."""
    s, dif = pts.sum(1), pts[:, 0] - pts[:, 1]
    return np.array([pts[np.argmin(dif)], pts[np.argmax(s)], pts[np.argmax(dif)], pts[np.argmin(s)]])


def find_box(image: np.ndarray | Iterable[np.ndarray], box, side, camera_height_m,
             rim_height_m: float | None = None) -> BoxGeometry:
    """The box's inner corners at its rim from the first frame(s) (a list: their median); see the module
    docstring. ``rim_height_m`` default 4 d (the simulated bench's walls). Raises
    :class:`VideoAnalysisError` saying what to give when the box is not found."""
    imgs = [image] if isinstance(image, np.ndarray) else list(image)
    if not imgs:
        raise VideoAnalysisError("no frame to find the box in")
    gray = [_to_gray(np.asarray(im)) for im in imgs]
    g = gray[0] if len(gray) == 1 else np.median(np.stack(gray), axis=0).astype(np.uint8)
    hint = ("give the box's inner corners in pixels (--box-corners x0,y0,x1,y1,x2,y2,x3,y3 for the box's "
            "(0,0), (Lx,0), (Lx,Ly), (0,Ly)) and --corner-height")
    smooth = cv2.GaussianBlur(g, (0, 0), 1.5)
    _, bw = cv2.threshold(smooth, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    contours, hier = cv2.findContours(bw, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hier is None:
        raise VideoAnalysisError(f"the box was not found: the image has no light region; {hint}")
    hier = hier[0]
    best, best_area = None, 0.0
    for hc in hier:
        if hc[3] != -1:
            continue  # an outer contour has no parent in RETR_CCOMP
        child = hc[2]
        while child != -1:
            a = cv2.contourArea(contours[child])
            if a > best_area:
                best, best_area = child, a
            child = hier[child][0]
    h, w = g.shape
    if best is None or best_area < 0.05 * w * h:
        raise VideoAnalysisError("the box was not found: no light rim encloses a dark floor in the first "
                                 f"frames (largest enclosed region {best_area:.0f} px² of {w * h}); {hint}")
    ring = contours[best].reshape(-1, 2).astype(float)
    edge = contours[best]
    approx = cv2.approxPolyDP(edge, 0.02 * cv2.arcLength(edge, True), True).reshape(-1, 2)
    if approx.shape[0] != 4:
        raise VideoAnalysisError(f"the box was not found: the rim's inner edge has {approx.shape[0]} "
                                 f"corners, not 4 (something lies on the rim?); {hint}")
    rough = _order_corners(approx.astype(float))
    lines = []
    for k in range(4):
        a, b = rough[k], rough[(k + 1) % 4]
        ab = b - a
        length = np.linalg.norm(ab)
        t = (ring - a) @ ab / length**2
        rel = ring - a
        dist = np.abs(ab[0] * rel[:, 1] - ab[1] * rel[:, 0]) / length
        sel = (t > 0.1) & (t < 0.9) & (dist < 0.02 * length)
        if sel.sum() < 10:
            raise VideoAnalysisError(f"the box was not found: side {k} of the rim's inner edge is not "
                                     f"straight; {hint}")
        vx, vy, x0, y0 = cv2.fitLine(ring[sel].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        lines.append((np.array([x0, y0], float), np.array([vx, vy], float)))
    corners = []
    for k in range(4):
        (p1, d1), (p2, d2) = lines[k - 1], lines[k]
        s = np.linalg.solve(np.column_stack([d1, -d2]), p2 - p1)
        corners.append(p1 + s[0] * d1)
    # the contour runs along the rim's inner pixels: half a pixel inside the edge
    corners = np.array(corners)
    centre = corners.mean(0)
    corners = corners + 0.5 * (corners - centre) / np.linalg.norm(corners - centre, axis=1, keepdims=True)
    rim = 4 * side if rim_height_m is None else rim_height_m
    return BoxGeometry(corners, box, side, camera_height_m, rim, (w, h))


# ---------------------------------------------------------------- detection and tracking --------------


@dataclass
class Detections:
    """Top faces found in one image: xy (M, 2) box coordinates at z = d, m; px (M, 2) pixels;
    angle (M,) in-plane angle in box coordinates, rad in (−π/4, π/4]; area (M,) px²;
    aspect (M,) short/long side."""

    xy: np.ndarray
    px: np.ndarray
    angle: np.ndarray
    area: np.ndarray
    aspect: np.ndarray
    rect_xy: np.ndarray | None = None
    """(M, 2) the centre of each face's minimum-area rectangle, box coordinates at z = d, m."""
    rect_len: np.ndarray | None = None
    """(M, 2) that rectangle's sides along ``angle``'s direction and across it, m."""


@dataclass
class VideoFrameResult:
    """One analysed frame. positions (N, 3) and on_top (N,) of the tracked cubes, hidden (N,) not seen
    in this frame; layer: the twin's LayerResult; n_c: distinct escapes so far; flags: "gap"."""

    t_s: float
    phi_s: float
    n_c: int
    n_detected: int
    n_on_top: int
    n_hidden: int
    positions: np.ndarray
    theta: np.ndarray
    on_top: np.ndarray
    hidden: np.ndarray
    layer: LayerResult
    tau_m_s: float | None
    flags: tuple[str, ...] = ()


def _quats(theta: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """Rotation about z by θ, then a tilt about the cube's own x axis."""
    cz, sz = np.cos(theta / 2), np.sin(theta / 2)
    cx, sx = np.cos(tilt / 2), np.sin(tilt / 2)
    # q = qz ⊗ qx
    return np.column_stack([cz * cx, cz * sx, sz * sx, sz * cx])


class VideoAnalyser:
    """Frame-by-frame analysis (see the module docstring). ``n_cubes``: how many cubes the box holds
    (default: the faces found in the first frame). Thresholds of the observables are the twin's
    defaults (``observables`` overrides them, keyword arguments of LayerObservables)."""

    def __init__(self, geometry: BoxGeometry, n_cubes: int | None = None, *, block_d: float = 1.5,
                 contrast: float = 6.0, peak_fraction: float = 0.75, gate: float = GATE,
                 fps: float | None = None, melting: MeltingDetector | None = None,
                 observables: dict | None = None, light_azimuth_deg: float | None = None):
        self.geo = geometry
        d = geometry.side
        self.side = d
        self.side_px = geometry.side_px
        self.block = max(3, int(round(block_d * self.side_px)) | 1)
        self.contrast = float(contrast)
        self.peak_fraction = float(peak_fraction)
        k = max(3, int(round(self.side_px)) | 1)
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
        self.gate = gate * d
        self.shadow_dir = None
        if light_azimuth_deg is not None:
            az = math.radians(float(light_azimuth_deg))
            self.shadow_dir = -np.array([math.cos(az), math.sin(az)])  # on the floor, away from the light
        k = max(3, int(round(PIP_CLOSE * self.side_px)) | 1)
        self._pip_kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
        self.fps = fps
        self.n_cubes = n_cubes
        r_max = min(10.0 * d, 0.999 * (min(geometry.box) - d))  # the twin worker's g(r) range
        self.obs = LayerObservables(side=d, box=geometry.box, r_max=r_max,
                                    **(observables or {}))
        self.escapes = EscapeTracker(side=d)
        self.melting = melting or MeltingDetector()
        self.tau_m: float | None = None
        self.size = None
        self.t_last = -math.inf
        self._roi = None
        self.tracks: np.ndarray | None = None
        self.place: np.ndarray | None = None
        self.theta = None
        self.seen_at = None
        self.tilt = None
        self.upright_aspect = 1.0
        self.face_len = 0.0
        self.flags: list[tuple[float, str]] = []

    # -- detection ----------------------------------------------------------------------------------

    def _mask_roi(self, shape) -> np.ndarray:
        if self._roi is None:
            inner = self.geo.to_image(np.array([[0, 0], [self.geo.box[0], 0], self.geo.box,
                                                [0, self.geo.box[1]]], float), self.geo.corner_height_m)
            centre = inner.mean(0)
            reach = np.linalg.norm(inner - centre, axis=1, keepdims=True)
            inner = centre + (inner - centre) * (1 - 0.1 * self.side_px / reach)
            roi = np.zeros(shape, np.uint8)
            cv2.fillConvexPoly(roi, np.round(inner).astype(np.int32), 255)
            self._roi = roi
        return self._roi

    def detect(self, image: np.ndarray) -> Detections:
        g = _to_gray(image)
        bw = cv2.adaptiveThreshold(g, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, self.block,
                                   -self.contrast)
        # and near the brightest face around: a face's rounded edges stay out even beside a dark wall
        peak = cv2.dilate(g, self._kernel)
        near_peak = cv2.compare(g, cv2.multiply(peak, self.peak_fraction, dtype=cv2.CV_8U), cv2.CMP_GT)
        cv2.bitwise_and(bw, near_peak, dst=bw)
        cv2.bitwise_and(bw, self._mask_roi(g.shape), dst=bw)
        contours, _ = cv2.findContours(bw, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        expect = (0.8 * self.side_px) ** 2
        lo, hi = 0.3 * expect, 2.0 * expect
        px, area, ang, asp, rc, rl = [], [], [], [], [], []
        for c in contours:
            m = cv2.moments(c)
            a = m["m00"]
            if a < lo or a > hi:
                continue
            (rx, ry), (rw, rh), deg = cv2.minAreaRect(c)
            px.append((m["m10"] / a, m["m01"] / a))
            area.append(a)
            ang.append(deg)
            asp.append(min(rw, rh) / max(rw, rh, 1e-9))
            rc.append((rx, ry))
            rl.append((rw, rh))
        if not px:
            e = np.empty((0, 2))
            return Detections(e, e, np.empty(0), np.empty(0), np.empty(0), e, e)
        px = np.array(px)
        rad = np.radians(np.array(ang))
        asp = np.array(asp)
        xy = self.geo.to_box(px, self.side)
        step = 0.25 * self.side_px
        tip = self.geo.to_box(px + step * np.column_stack([np.cos(rad), np.sin(rad)]), self.side)
        raw = np.arctan2(tip[:, 1] - xy[:, 1], tip[:, 0] - xy[:, 0])
        theta = (raw + math.pi / 4) % (math.pi / 2) - math.pi / 4
        # the rectangle's sides in box coordinates, ordered along θ's direction and across it (θ is
        # the rw side's direction turned by a multiple of π/2: odd multiples swap the sides)
        rl = np.array(rl) * (self.side / self.side_px)
        swap = (np.rint((raw - theta) / (math.pi / 2)).astype(np.int64) % 2) == 1
        rl[swap] = rl[swap][:, ::-1]
        return Detections(xy, px, theta, np.array(area), asp, self.geo.to_box(np.array(rc), self.side), rl)

    # -- tracking -----------------------------------------------------------------------------------

    def _match(self, det: Detections) -> np.ndarray:
        """(M,) track index of each detection, −1 for none."""
        n, m = self.tracks.shape[0], det.xy.shape[0]
        owner = np.full(m, -1)
        if m == 0:
            return owner
        taken = np.zeros(n, bool)
        tree = cKDTree(self.tracks)
        for gate in (self.gate, FAR_GATE * self.side):
            free = np.flatnonzero(owner < 0)
            if free.size == 0:
                break
            dist, idx = tree.query(det.xy[free], k=min(4, n), distance_upper_bound=gate)
            dist, idx = np.atleast_2d(dist), np.atleast_2d(idx)
            pairs = [(dist[a, b], free[a], idx[a, b]) for a in range(free.size) for b in range(dist.shape[1])
                     if np.isfinite(dist[a, b])]
            pairs.sort()
            for _, j, i in pairs:
                if owner[j] < 0 and not taken[i]:
                    owner[j], taken[i] = i, True
        return owner

    # -- in the layer or on top ----------------------------------------------------------------------

    def _over_by_overlap(self, det, high, owner, shaded, covered, med) -> np.ndarray:
        """(M,) a whole, flat face over a cube seen in part or hidden (``shaded``, its anchor within
        ``OVER`` d, ``covered``), or over the anchors of two or more such cubes within ``HOLLOW`` d."""
        d = self.side
        whole = (det.area >= FLAT * med) & (det.area <= MERGED * med) & (det.aspect >= 0.8)
        tree = cKDTree(high)
        over_one = np.zeros(det.xy.shape[0], bool)
        over_corners = np.zeros(det.xy.shape[0], np.int64)
        for j in np.flatnonzero(shaded):
            for k in tree.query_ball_point(self.anchor[j], HOLLOW * d):
                if owner[k] == j:
                    continue
                over_corners[k] += 1
                if covered[j] and np.hypot(*(high[k] - self.anchor[j])) < OVER * d:
                    over_one[k] = True
        return whole & (over_one | (over_corners >= 2))

    def _over_by_shadow(self, det, high, owner, shaded, med, image) -> np.ndarray:
        """(M,) a face that casts a shadow on the layer and lies over a cube seen in part or hidden.

        Shadow: the layer ``SHADOW_AT`` d from the face's centre along the light's direction on the
        floor is between ``SHADOW_BAND`` of the brighter of the face itself and the layer as far on
        the lit side (a cube in the layer casts none there; a vacancy shows the floor, darker still).
        Over: a cube seen in part or hidden has its anchor within ``SHADOW_OVER`` d of the face taken
        at 2 d."""
        d = self.side
        g = _to_gray(image)
        bright = cv2.dilate(g, self._pip_kernel)  # pips, rounded edges and gaps closed
        h, w = g.shape

        def level(xy):
            px = np.rint(self.geo.to_image(xy, d)).astype(int)
            px[:, 0] = np.clip(px[:, 0], 0, w - 1)
            px[:, 1] = np.clip(px[:, 1], 0, h - 1)
            return bright[px[:, 1], px[:, 0]].astype(float)

        off = SHADOW_AT * d * self.shadow_dir
        dark = level(det.xy + off)
        ref = np.maximum(level(det.xy), level(det.xy - off))
        ratio = dark / np.maximum(ref, 1.0)
        # where the sample falls on the walls (dark inner faces) or outside, there is no layer to see
        at = det.xy + off
        margin = 0.2 * d
        inside = ((at[:, 0] > margin) & (at[:, 0] < self.geo.box[0] - margin) & (at[:, 1] > margin)
                  & (at[:, 1] < self.geo.box[1] - margin))
        shadow = (inside & (ratio > SHADOW_BAND[0]) & (ratio < SHADOW_BAND[1])
                  & (det.area >= SHADOW_MIN_AREA * med))
        over = np.zeros(det.xy.shape[0], bool)
        sh = np.flatnonzero(shaded)
        cand = np.flatnonzero(shadow)
        if sh.size and cand.size:
            near = cKDTree(self.anchor[sh]).query_ball_point(high[cand], SHADOW_OVER * d)
            for a, k in enumerate(cand):
                over[k] = any(sh[j] != owner[k] for j in near[a])
        return shadow & over

    def _reclaim(self, high, owner, on_top_det) -> np.ndarray:
        """A face over the layer near a cube already on top is that cube, not the cube of the layer whose
        track the matching gave it: a cube on top moves up to 0.7 d between frames at 30 frames/s, and
        hides the cubes it passes over, whose tracks would take its face and count a second escape. The
        nearest such cube on top (within ``RECLAIM`` d, at 2 d) that holds no face over the layer takes
        it; the layer's track gets the cube on top's face, if it had one."""
        tops = np.flatnonzero(self._on_top)
        held = np.zeros(self._on_top.shape[0], bool)
        held[owner[on_top_det & (owner >= 0)]] = True
        free = tops[~held[tops]]
        cands = np.flatnonzero(on_top_det & ~np.isin(owner, tops))
        if free.size == 0 or cands.size == 0:
            return owner
        owner = owner.copy()
        dist, idx = cKDTree(self.tracks[free]).query(high[cands], distance_upper_bound=RECLAIM * self.side)
        taken = np.zeros(free.size, bool)
        for a in np.argsort(dist):
            if not np.isfinite(dist[a]) or taken[idx[a]]:
                continue
            taken[idx[a]] = True
            i, j = free[idx[a]], cands[a]
            prev = owner[j]
            owner[owner == i] = prev
            owner[j] = i
        return owner

    def _square_fit(self, det: Detections, owner: np.ndarray, sel: np.ndarray) -> np.ndarray:
        """(M, 2) centres of the faces: a face is a square of the crystal's face size, so where the
        visible rectangle of one seen in part (``sel``, matched) is shorter than that along one of its
        sides, its centre lies anywhere within half the shortfall of the rectangle's centre along that
        side; it is put at the point of that range nearest where the cube was placed last (the part
        not seen is where the cube was). Faces seen whole keep their centroid."""
        out = det.xy.copy()
        j = np.flatnonzero(sel)
        if j.size == 0:
            return out
        half = 0.5 * np.clip(self.face_len - det.rect_len[j], 0.0, None)  # (k, 2) along, across θ
        short = half.max(axis=1) > SQUARE_FIT_MIN * self.side
        j, half = j[short], half[short]
        if j.size == 0:
            return out
        th = det.angle[j]
        u = np.column_stack([np.cos(th), np.sin(th)])
        v = np.column_stack([-np.sin(th), np.cos(th)])
        c = det.rect_xy[j]
        rel = self.place[owner[j]] - c
        a = np.clip(np.einsum("ij,ij->i", rel, u), -half[:, 0], half[:, 0])
        b = np.clip(np.einsum("ij,ij->i", rel, v), -half[:, 1], half[:, 1])
        out[j] = c + a[:, None] * u + b[:, None] * v
        return out

    def _follow_flow(self, before: np.ndarray, seen: np.ndarray, lost: np.ndarray) -> None:
        """Cubes of the layer not seen in this frame (``lost``) move with the cubes seen around them
        (``seen``: the mean step of those within ``FLOW`` d, each under ``FLOW_MAX`` d — a face handed
        to another track is no flow): a patch of crystal under cubes on top drifts and rattles as one.
        Moves ``place``, from ``before`` (the places of the previous frame)."""
        d = self.side
        idx = np.flatnonzero(seen)
        lost = np.flatnonzero(lost)
        if lost.size == 0 or idx.size < 3:
            return
        step = self.place[idx] - before[idx]
        ok = np.hypot(*step.T) < FLOW_MAX * d
        idx, step = idx[ok], step[ok]
        if idx.size < 3:
            return
        near = cKDTree(before[idx]).query_ball_point(before[lost], FLOW * d)
        count = np.fromiter(map(len, near), np.int64, lost.size)
        if not count.any():
            return
        rows = np.repeat(np.arange(lost.size), count)
        cols = np.fromiter(itertools.chain.from_iterable(near), np.int64, int(count.sum()))
        mean = np.column_stack([np.bincount(rows, step[cols, k], lost.size) for k in (0, 1)])
        ok = count >= 2
        self.place[lost[ok]] = before[lost[ok]] + mean[ok] / count[ok, None]

    def _carry(self, xy: np.ndarray, owner: np.ndarray, sel: np.ndarray, candidate: np.ndarray,
               hidden: np.ndarray) -> None:
        """A face over the layer whose track saw none in the previous frame takes the candidate frames of
        a track that held such a face within ``CARRY`` d per frame of it in the last ``WINDOW`` − 1
        frames and now sees none (hidden, not on top): a cube leaving the layer at Γ_f 4.2 flies over
        its neighbours up to 0.7 d a frame, its face going from the track of one to the next, and no
        track would see it over the layer in ``CONFIRM`` frames of ``WINDOW``."""
        ring = self._cand_ring
        j_all = owner[sel]
        if j_all.size and any(e[1].size for e in ring):
            new = ~self._hist[0, j_all] & ~self._on_top[j_all]
            js, pts = j_all[new], xy[sel][new]
            used = np.zeros(self._hist.shape[1], bool)
            todo = np.ones(js.size, bool)
            for age, (pxy, pown) in enumerate(ring, start=1):
                if pown.size == 0 or not todo.any():
                    continue
                elig = hidden[pown] & ~candidate[pown] & ~self._on_top[pown]
                if not elig.any():
                    continue
                pxy, pown = pxy[elig], pown[elig]
                dist = np.hypot(pts[:, None, 0] - pxy[None, :, 0], pts[:, None, 1] - pxy[None, :, 1])
                dist[dist >= CARRY * age * self.side] = np.inf
                for r in np.flatnonzero(todo):
                    row = np.where(used[pown] | (pown == js[r]), np.inf, dist[r])
                    b = int(np.argmin(row))
                    if np.isfinite(row[b]):
                        k, j = pown[b], js[r]
                        used[k] = True
                        todo[r] = False
                        self._hist[:, j] |= self._hist[:, k]
                        self._hist[:, k] = False
        ring.appendleft((xy[sel].copy(), owner[sel].copy()))

    def _confirm(self, t_s: float, candidate: np.ndarray, visible: np.ndarray) -> np.ndarray:
        """(N,) on top: a candidate in ``CONFIRM`` of the last ``WINDOW`` frames; it stays on top until its
        face is seen as no candidate in ``RELEASE`` frames running (a hidden cube on top stays on top).
        The escape is dated to the first candidate frame of that window (:meth:`update`)."""
        self._hist = np.roll(self._hist, 1, axis=0)
        self._hist_t = np.roll(self._hist_t, 1)
        self._hist[0], self._hist_t[0] = candidate, t_s
        count = self._hist.sum(axis=0)
        off = visible & ~candidate
        self._off = np.where(off, self._off + 1, np.where(candidate, 0, self._off))
        on = self._on_top | (count >= CONFIRM)
        on &= ~(self._on_top & (self._off >= RELEASE))
        newly = np.flatnonzero(on & ~self._on_top)
        if newly.size:
            first = WINDOW - 1 - np.argmax(self._hist[::-1, newly], axis=0)  # oldest candidate row
            self._since[newly] = self._hist_t[first]
        self._on_top = on
        return on.copy()

    def _hand_over(self, t_s: float, on_top: np.ndarray, candidate: np.ndarray) -> np.ndarray:
        """A cube newly on top near a cube on top whose track has lost it (no face over the layer for a
        frame or more), or near a track whose escape was counted and that is back in the layer
        (``RECYCLE``), within 1 d plus ``HAND_OVER_STEP`` d per frame since that track last saw a face
        over the layer, is that cube: a cube in flight crosses the layer faster than its track follows,
        and its face, seen over the layer again by another track, would count its escape twice. The
        nearest such track and the new one swap what they hold, so the cube on top keeps its identity
        (and its escape) and the other track is the cube of the layer it was."""
        d = self.side
        newly = np.flatnonzero(on_top & ~self._was_on_top)
        lost = on_top & self._was_on_top & ~candidate
        if RECYCLE and self.escapes.ever_mask is not None:
            lost |= self.escapes.ever_mask & ~on_top
        lost = np.flatnonzero(lost)
        if newly.size and lost.size:
            age = np.maximum(1.0, (t_s - self._last_cand[lost]) * (self.fps or 30.0))
            reach = (1.0 + HAND_OVER_STEP * age) * d
            used = np.zeros(lost.size, bool)
            for j in newly:
                dist = np.hypot(*(self.tracks[lost] - self.tracks[j]).T)
                ok = (dist < reach) & ~used
                if not ok.any():
                    continue
                a = int(np.argmin(np.where(ok, dist, np.inf)))
                used[a] = True
                i = lost[a]
                for arr in (self.tracks, self.place, self.anchor, self.anchor_t, self.theta, self.seen_at,
                            self.tilt, self._off, self._since, self._last_cand, self._short):
                    arr[[i, j]] = arr[[j, i]]
                self._hist[:, [i, j]] = self._hist[:, [j, i]]
                on_top[j] = False
                on_top[i] = True
                self._on_top[[i, j]] = on_top[[i, j]]
        self._was_on_top = on_top.copy()
        return on_top

    def update(self, t_s: float, image: np.ndarray) -> VideoFrameResult:
        """Analyse one frame at ``t_s`` (s from the quench; strictly after the previous frame)."""
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise VideoAnalysisError(f"frame time {t_s!r}: must be a finite number of seconds")
        size = image.shape[:2]
        if self.size is None:
            self.size = size
            if (size[1], size[0]) != tuple(self.geo.image_size):
                raise VideoAnalysisError(f"frames are {size[1]}×{size[0]} px, the box was found in "
                                         f"{self.geo.image_size[0]}×{self.geo.image_size[1]} px frames")
        elif size != self.size:
            raise VideoAnalysisError(f"frame at t={t_s:.4f} s is {size[1]}×{size[0]} px, the video's frames "
                                     f"{self.size[1]}×{self.size[0]} px")
        if t_s <= self.t_last:
            raise VideoAnalysisError(f"frame at t={t_s:.4f} s is not after the previous one at "
                                     f"t={self.t_last:.4f} s (frames out of order)")
        flags = []
        if self.fps and self.t_last > -math.inf and t_s - self.t_last > 1.5 / self.fps:
            flags.append("gap")
            self.flags.append((t_s, "gap"))
        self.t_last = t_s
        det = self.detect(image)
        d = self.side
        if self.tracks is None:
            if det.xy.shape[0] == 0:
                raise VideoAnalysisError(f"no cube found in the first frame (t={t_s:.3f} s): check the box "
                                         "corners, the camera height and the light")
            n = self.n_cubes or det.xy.shape[0]
            if det.xy.shape[0] < n:
                raise VideoAnalysisError(f"the first frame shows {det.xy.shape[0]} cubes, the box holds {n}: "
                                         "start the analysis on a frame of the whole crystal")
            keep = np.argsort(-det.area)[:n]
            keep = keep[np.lexsort((det.xy[keep, 0], det.xy[keep, 1]))]  # row by row from (0, 0)
            self.tracks = det.xy[keep].copy()
            self.place = self.tracks.copy()
            self.anchor = self.tracks.copy()
            self.anchor_t = np.full(n, t_s)
            self.theta = det.angle[keep].copy()
            self.seen_at = np.full(n, t_s)
            self.tilt = np.zeros(n)
            self._hist = np.zeros((WINDOW, n), bool)
            self._hist_t = np.full(WINDOW, -np.inf)
            self._last_cand = np.full(n, -np.inf)
            self._was_on_top = np.zeros(n, bool)
            self._off = np.zeros(n, np.int64)
            self._since = np.full(n, t_s)
            self._on_top = np.zeros(n, bool)
            self._short = np.zeros(n, np.int64)
            self._cand_ring = collections.deque(maxlen=WINDOW - 1)
            self.upright_aspect = float(np.median(det.aspect))
            self.face_len = float(np.median(det.rect_len.max(axis=1)))
            self.n_cubes = n
        n = self.tracks.shape[0]
        owner = self._match(det)
        hit = owner >= 0
        visible = np.zeros(n, bool)
        visible[owner[hit]] = True
        hidden = ~visible
        # a face much smaller than the typical one is a cube partly hidden: its centroid is not its
        # centre, so its track keeps the last full view's position
        med = float(np.median(det.area)) if det.xy.shape[0] else 0.0
        partial = det.area < PARTIAL * med
        covered = hidden.copy()
        covered[owner[hit & (det.area < COVERED * med)]] = True
        shaded = hidden.copy()
        shaded[owner[hit & partial]] = True
        # on top: a whole face over a hidden or mostly hidden cube, or over the corners of two or more
        # (without a light direction); with one, a face that casts a shadow on the layer beside it and
        # lies over a cube seen in part
        on_top_det = np.zeros(det.xy.shape[0], bool)
        # a face on top is at 2 d: test where it would be then (0.1 d off at the box's edge else)
        high = self.geo.to_box(det.px, 2 * d) if det.xy.shape[0] else np.empty((0, 2))
        if shaded.any() and det.xy.shape[0]:
            fresh = t_s - self.anchor_t <= ANCHOR_AGE_S
            if self.shadow_dir is None:
                on_top_det = self._over_by_overlap(det, high, owner, shaded & fresh, covered, med)
            else:
                on_top_det = self._over_by_shadow(det, high, owner, shaded & fresh, med, image)
        if on_top_det.any() and self._on_top.any():
            owner = self._reclaim(high, owner, on_top_det)
            hit = owner >= 0
            visible = np.zeros(n, bool)
            visible[owner[hit]] = True
            hidden = ~visible
        # the top faces of cubes on top are at 2 d: put them where their ray meets that height
        if on_top_det.any():
            det.xy[on_top_det] = self.geo.to_box(det.px[on_top_det], 2 * d)
        # every face seen moves its track (in a dense liquid most faces are partly hidden by a tilted
        # neighbour, and a position kept from the crystal would keep it ordered); the over test above
        # measures from the anchors, where each cube was last seen whole
        full = hit & ~partial
        ti = owner[full]
        self.tracks[owner[hit]] = det.xy[hit]
        # where each cube is placed for the observables: the track's face, centred as a square where it
        # is seen in part; a cube of the layer not seen moves with those seen around it
        before = self.place.copy()
        centre = self._square_fit(det, owner, hit & ~on_top_det) if SQUARE_FIT else det.xy
        self.place[owner[hit]] = centre[hit]
        if FLOW:
            seen = np.zeros(n, bool)
            seen[owner[hit & ~on_top_det]] = True
            self._follow_flow(before, seen & ~self._on_top, ~seen & ~self._on_top)
        self.theta[owner[hit]] = det.angle[hit]  # a face seen in part still shows its edges' direction
        clear = hit & (det.area >= ANCHOR * med) & ~on_top_det
        self.anchor[owner[clear]] = det.xy[clear]
        self.anchor_t[owner[clear]] = t_s
        self.seen_at[ti] = t_s
        candidate = np.zeros(n, bool)
        candidate[owner[hit]] = on_top_det[hit]
        if CARRY:
            self._carry(det.xy, owner, hit & on_top_det, candidate, hidden)
        on_top = self._confirm(t_s, candidate, visible)
        if on_top.any() and shaded.any():
            # the tracks of the cubes a cube on top lies over go back to where they were last seen
            # whole, not where the visible rest of their faces puts them (the over tests and the
            # matching measure from there; their places, for the observables, follow the flow)
            sh = np.flatnonzero(shaded & ~on_top)
            if sh.size:
                near = cKDTree(self.anchor[sh]).query_ball_point(self.tracks[on_top], HOLLOW * d)
                hits = [np.asarray(x, int) for x in near]
                under = sh[np.unique(np.concatenate(hits))] if hits else sh[:0]
                self.tracks[under] = self.anchor[under]
        # a face cut short by a cube passing over it, or by its shadow, changes from frame to frame;
        # a tilted cube rests on its edge: tilted when foreshortened in TILT_FRAMES full views running
        ratio = np.clip(det.aspect[full] / self.upright_aspect, 0.0, 1.0)
        short = ratio < TILT_RATIO
        self._short[ti] = np.where(short, self._short[ti] + 1, 0)
        self.tilt[ti] = np.where(short & (self._short[ti] >= TILT_FRAMES), np.arccos(ratio), 0.0)
        self._last_cand[candidate] = t_s
        if HAND_OVER:
            on_top = self._hand_over(t_s, on_top, candidate)
        tilt = self.tilt
        z = np.where(on_top, 1.5 * d, 0.5 * d)
        self.place[on_top] = self.tracks[on_top]
        pos = np.column_stack([self.place, z])
        frame = Frame(t=t_s, positions=pos, orientations=_quats(self.theta, tilt), floor_z=0.0, side=d,
                      box=self.geo.box)
        layer = self.obs.compute(frame)
        new = self.escapes.update(frame, layer)
        if new:
            # dated to the first frame of the run that put the cube on top (the escape was seen there;
            # CONFIRM frames later it is sure)
            events = self.escapes.events
            events[-len(new):] = [EscapeEvent(e.cube, min(e.t_s, float(self._since[e.cube]))) for e in new]
            events.sort(key=lambda e: e.t_s)
        tau = self.melting.update(t_s, layer.phi_s)
        if tau is not None:
            self.tau_m = tau
        return VideoFrameResult(t_s, layer.phi_s, self.escapes.n_c, int(hit.sum()), int(on_top.sum()),
                                int(hidden.sum()), pos, self.theta.copy(), on_top, hidden, layer,
                                self.tau_m, tuple(flags))

    def summary(self, t_end_s: float | None = None) -> dict:
        """τ_m (MeltingDetector: value or censored lower bound), N_c and τ_{N_c} for every N_c reached."""
        t_end = self.t_last if t_end_s is None else t_end_s
        tau = self.melting.result(t_end)
        return {"tau_m": tau.to_dict(), "n_c": self.escapes.n_c,
                "escape_times_s": self.escapes.escape_times.tolist(), "n_cubes": self.n_cubes,
                "gaps": [t for t, f in self.flags if f == "gap"], "box": self.geo.to_dict()}


def draw_detections(image: np.ndarray, res: VideoFrameResult, geo: BoxGeometry) -> np.ndarray:
    """A copy of the frame (BGR) with each tracked cube marked: green solid, orange liquid, red on top,
    grey hidden; the box's corners in blue."""
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    d = geo.side
    z = np.where(res.on_top, 2 * d, d)
    px = geo.to_image(res.positions[:, :2], z)
    r = max(2, int(0.25 * geo.side_px))
    for k, (x, y) in enumerate(px):
        if res.hidden[k]:
            col = (128, 128, 128)
        elif res.on_top[k]:
            col = (0, 0, 255)
        elif res.layer.solid_mask[k]:
            col = (0, 200, 0)
        else:
            col = (0, 140, 255)
        cv2.circle(out, (int(round(x)), int(round(y))), r, col, 2)
    for x, y in geo.corners_px:
        cv2.drawMarker(out, (int(round(x)), int(round(y))), (255, 0, 0), cv2.MARKER_CROSS, 20, 2)
    return out




# ---------------------------------------------------------------- a whole video ------------------------

BOX_FRAMES = 5
"""Frames whose median image the box is found in."""


def analyse_video(source, *, box, side, camera_height_m, corners_px=None, corner_height_m=None,
                  rim_height_m=None, fps=None, t0_s=0.0, n_cubes=None, rdf_every=10, on_result=None,
                  camera=None, light_azimuth_deg=None) -> dict:
    """Analyse a recorded video (a file, or any :class:`drivers.camera.Camera`) from start to end.

    box, side, camera_height_m   the box's inner size (m), the cube side d (m), the camera's height (m)
    corners_px          the box's inner corners in pixels (4 × 2), else found (:func:`find_box`) in the
                        median of the first frames; corner_height_m: their height (default the floor)
    fps                 the frame rate, when the file's is wrong; t0_s: the time of the file's first
                        frame relative to the quench (e.g. −5 for a recording started 5 s before it)
    rdf_every           keep g(r) of every k-th frame
    on_result           called with each VideoFrameResult (and its image)
    light_azimuth_deg   the light's azimuth in box coordinates (from +x towards +y), for the shadow
                        test of cubes above the layer (module docstring); None: overlap only

    Returns a JSON-able dict: series ``t``, ``phi_s``, ``n_c`` (escapes dated to the frame they were
    first seen in), ``n_on_top``, ``n_hidden``; ``rdf`` (list
    of {t, r, g}); ``summary`` (:meth:`VideoAnalyser.summary`, τ_m and τ_{N_c}); ``flags`` (gaps, refused
    frames with their reason); ``frames`` analysed."""
    from drivers.camera import Camera

    cam = camera if camera is not None else Camera(source, fps=fps, t0_s=t0_s)
    try:
        first = []
        while len(first) < BOX_FRAMES:
            f = cam.read()
            if f is None:
                break
            first.append(f)
        if not first:
            raise VideoAnalysisError(f"{source}: the video holds no frame")
        h, w = first[0].image.shape[:2]
        if corners_px is not None:
            geo = BoxGeometry.from_corners(corners_px, box, side, camera_height_m, (w, h), corner_height_m)
        else:
            geo = find_box([f.image for f in first], box, side, camera_height_m, rim_height_m)
        va = VideoAnalyser(geo, n_cubes=n_cubes, fps=cam.fps, light_azimuth_deg=light_azimuth_deg)
        out = {"t": [], "phi_s": [], "n_c": [], "n_on_top": [], "n_hidden": [], "rdf": [], "flags": []}

        def feed(f):
            try:
                res = va.update(f.t_s, f.image)
            except VideoAnalysisError as exc:
                if va.tracks is None:
                    raise
                out["flags"].append({"t_s": f.t_s, "flag": "refused", "reason": str(exc)})
                return
            for key, v in (("t", res.t_s), ("phi_s", res.phi_s), ("n_c", res.n_c),
                           ("n_on_top", res.n_on_top), ("n_hidden", res.n_hidden)):
                out[key].append(v)
            if "gap" in res.flags or "dropped" in f.flags:
                out["flags"].append({"t_s": f.t_s, "flag": "gap", "dropped_before": f.dropped_before})
            if rdf_every and (len(out["t"]) - 1) % rdf_every == 0:
                lay = res.layer
                out["rdf"].append({"t": res.t_s, "r": lay.rdf_r.tolist(), "g": lay.rdf_g.tolist()})
            if on_result is not None:
                on_result(res, f.image)

        for f in first:
            feed(f)
        while (f := cam.read()) is not None:
            feed(f)
        if cam.bad_frames:
            out["flags"].append({"flag": "refused", "count": cam.bad_frames, "reason": cam.last_flag})
        out["summary"] = va.summary()
        # N_c(t) from the escapes' times: an escape is dated to the first frame it was seen in, which
        # the live count (VideoFrameResult.n_c) reaches a frame or two later
        times = np.sort(np.asarray(out["summary"]["escape_times_s"], float))
        out["n_c"] = np.searchsorted(times, np.asarray(out["t"], float) + 1e-9, side="right").tolist()
        out["frames"] = len(out["t"])
        out["fps"] = cam.fps
        return out
    finally:
        if camera is None:
            cam.close()


__all__ = ["BoxGeometry", "Detections", "VideoAnalyser", "VideoAnalysisError", "VideoFrameResult",
           "analyse_video", "draw_detections", "find_box"]
