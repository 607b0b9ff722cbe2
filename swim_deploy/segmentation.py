"""HSV segmentation of the first camera frame: every coloured object's top face, shape and pose.

Why this way. The objects come in three saturated colours (``spirob.scene.COLOUR_RGB``) on a grey
table, next to a near-white robot with a dark mount: saturation alone separates objects from
everything else, hue names the colour. An overhead camera sees an object's *top* face plus, off
the optical axis, some of its side faces; those are the same hue but lit mostly by the ambient
light, so they are about half as bright as the top (the light comes from above). Keeping the
pixels of a blob brighter than ``TOP_FRACTION`` of its top isolates the top face, whose outline
is the object's footprint at its top height: the scene estimate unprojects it there, and reads
the height itself from how far the blob (top and sides) reaches past the top.

Detection thresholds (``colour_thresholds``), derived from the nominal colours, not tuned per
frame:

* hue within ``HUE_TOL_DEG`` = 25 deg of the nominal hue (red 2, green 128, blue 229 deg: 100 deg
  apart). A +-5 % per-channel white balance moves these hues by < 5 deg; grey light none.
* saturation >= ``SAT_FRACTION`` = 0.5 of the nominal saturation (0.83-0.88): half way between an
  object and the grey table (~0.05; the robot ~0.1 after white balance). Exposure (+-10 %) leaves
  saturation unchanged up to clipping, noise (sigma 2/255) moves it by < 0.02.
* value >= ``V_MIN`` = 40/255, so that hue means something.

Checked at the corners of the published ranges (exposure 0.9 and 1.1 x white balance 0.95/1.05
per channel, and noise sigma 4/255) on 36 training scenes of the twin: every object found with
its colour and shape.

Morphology: the colour mask is *opened by reconstruction* (components that survive a 3x3 opening
are kept whole), which drops specks and one-pixel JPEG chroma fringes without eroding the thin
points of a small star; each top-face mask is closed (3x3) to fill noise pinholes.

Outline (``_top_faces``): a soft top-face membership per pixel, then the 0.5 level of its x4
bilinear upsampling (``_outline``), so the outline follows half-covered pixels at sub-pixel
precision. Membership is the smallest of: coverage on the chroma plane (colour mixes linearly
between the object's and the table's, read on a ring outside the blob), luma relative to the
top (``TOP_FRACTION`` at 0.5: the top/side edge), and — for tops darker than the table by
``LUMA_CONTRAST`` (red, blue) — luma coverage between table and top: JPEG keeps luma at full
resolution but halves and blurs chroma, which would round and shrink small outlines.

Shape (``classify``): the outline's radial harmonics and model fits. Each of the four models is
fitted — centre from the mask's moments, size from its area, yaw from the Fourier phase of the
outline's radius r(theta) (star: 5th harmonic, hexagon: 6th) or the minimum-area rectangle (box:
long axis and side ratio) — and drawn on the same x4 grid for its IoU. Star or not is the 5th
harmonic's amplitude, box or round the box model's IoU lead, hexagon or cylinder the 6th
harmonic (their IoUs differ by < 1 % at 10 px radii, the harmonic by 3x). ``score`` is the
chosen model's IoU, ``confidence`` the distance from the thresholds on the way.

Coordinates: pixels with OpenCV's convention (pixel centres at integers, u right, v down).
``yaw`` is measured counter-clockwise *as seen on the screen* (u right, v up) from the image's +u
axis to the shape's reference feature — a hexagon vertex, a star tip, a box's long axis, the
conventions of ``spirob.scene.footprint`` — normalised to [0, period) with period 180 deg (box),
60 (hexagon), 72 (star), 0 for a cylinder. Screen and table frames are both right-handed, so a
camera looking down maps one to the other by a rotation (the scene estimate does it through the
calibration; in the nominal view, table yaw = image yaw - 90 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from spirob.scene import COLOUR_RGB, PENTAGRAM_INNER_RATIO, SHAPE_NAMES, Colour, Shape, footprint

HUE_TOL_DEG = 25.0
SAT_FRACTION = 0.5
V_MIN = 40
#: Top face: pixels at least this fraction as bright (luma) as the blob's top (90th percentile of
#: its fully covered core). Tops are lit ~1.0-1.15 (ambient 0.35 + diffuse), sides <= ~0.55.
TOP_FRACTION = 0.75
#: Luma step (0..255) from the table down to a top face above which the top's edge on the table
#: is read in luma (sharp after JPEG) rather than chroma (blurred over ~2 px by 4:2:0 subsampling).
LUMA_CONTRAST = 30.0
#: Upsampling of each top-face mask for its sub-pixel outline and the model fits.
UPSAMPLE = 4
#: Blobs smaller than this (pixels of top face) are noise. The smallest object (a 15 mm star) is
#: ~40 px in the 256x256 policy view and ~130 px in a 640x480 webcam at 1 m.
MIN_AREA_PX = 20.0

#: Rotational symmetry period of each shape's footprint, rad (0: any yaw).
SYMMETRY: dict[Shape, float] = {
    Shape.CYLINDER: 0.0,
    Shape.RECTANGULAR_PRISM: math.pi,
    Shape.HEXAGONAL_PRISM: math.pi / 3,
    Shape.PENTAGRAM: 2 * math.pi / 5,
}


class SegmentationError(ValueError):
    """An input the segmenter cannot work on; the message says what is wrong."""


@dataclass(frozen=True)
class ColourThreshold:
    """HSV acceptance of one object colour (hue in degrees, saturation/value in 0..255)."""

    colour: Colour
    hue_deg: float
    hue_tol_deg: float
    s_min: int
    v_min: int

    def hue_lut(self) -> np.ndarray:
        """bool[180] over OpenCV's 8-bit hue (2 deg per step), wrapping at red."""
        h = np.arange(180) * 2.0
        d = np.abs((h - self.hue_deg + 180.0) % 360.0 - 180.0)
        return d <= self.hue_tol_deg


def colour_thresholds(
    rgb: dict[Colour, tuple[float, float, float]] = COLOUR_RGB,
    hue_tol_deg: float = HUE_TOL_DEG,
    sat_fraction: float = SAT_FRACTION,
    v_min: int = V_MIN,
) -> tuple[ColourThreshold, ...]:
    """Thresholds derived from the nominal colours (see the module docstring for why these)."""
    out = []
    for colour, c in rgb.items():
        px = np.clip(np.rint(np.asarray(c, dtype=float) * 255), 0, 255).astype(np.uint8)
        h, s, _ = cv2.cvtColor(px.reshape(1, 1, 3), cv2.COLOR_RGB2HSV_FULL)[0, 0]
        out.append(ColourThreshold(Colour(colour), float(h) * 360.0 / 256.0, hue_tol_deg,
                                   int(round(sat_fraction * float(s))), int(v_min)))
    hues = sorted(t.hue_deg for t in out)
    gaps = [(b - a) % 360.0 for a, b in zip(hues, hues[1:] + hues[:1])]
    if len(out) > 1 and min(gaps) <= 2 * hue_tol_deg:
        raise SegmentationError(f"colour_thresholds: hue tolerance {hue_tol_deg} deg overlaps two colours "
                                f"(closest hues {min(gaps):.0f} deg apart)")
    return tuple(out)


DEFAULT_THRESHOLDS = colour_thresholds()


@dataclass(frozen=True)
class Detection:
    """One object's top face in the image (pixels; see the module docstring for conventions)."""

    colour: Colour
    shape: Shape
    centroid_px: tuple[float, float]  # (u, v) of the top face's area centroid
    area_px: float  # top-face area, px^2
    size_px: float  # circumradius of the fitted model, px
    yaw: float  # rad, screen CCW from +u, in [0, period) (see SYMMETRY)
    contour: np.ndarray = field(repr=False)  # (N, 2) float, sub-pixel outline of the top face
    #: outline of the top and the visible side faces together (None if the blob held several
    #: objects): its inner edge is the base, whose offset from the top gives the object's height
    blob_contour: np.ndarray | None = field(default=None, repr=False)
    score: float = 0.0  # IoU of the fitted model with the top face
    confidence: float = 0.0  # of the shape class, in [0, 1] (see ``classify``)
    aspect: float = 1.0  # box: short / long side; 1.0 for the other shapes
    touches_border: bool = False  # the blob reaches the image border (the object may be cut off)
    features: dict[str, float] = field(default_factory=dict, repr=False)  # models' IoUs, harmonics a5, a6

    @property
    def name(self) -> str:
        """'green hexagonal prism': the phrase instructions use."""
        return f"{self.colour.value} {SHAPE_NAMES[self.shape]}"


# ----- geometry on a right-handed plane (screen coordinates or the table frame) --------------
def polygon_area_centroid(pts: np.ndarray) -> tuple[float, np.ndarray]:
    """Signed shoelace area (> 0 counter-clockwise) and area centroid of a closed polygon."""
    p = np.asarray(pts, dtype=float)
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a = 0.5 * float(cross.sum())
    if abs(a) < 1e-15:
        return 0.0, p.mean(axis=0)
    c = np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * a)
    return a, c


def unit_area(shape: Shape, aspect: float = 1.0) -> float:
    """Footprint area of a shape with circumradius 1 (a cylinder is a true circle)."""
    if shape is Shape.CYLINDER:
        return math.pi
    if shape is Shape.PENTAGRAM:
        return 5.0 * PENTAGRAM_INNER_RATIO * math.sin(math.pi / 5)
    if shape is Shape.HEXAGONAL_PRISM:
        return 1.5 * math.sqrt(3.0)
    return 4.0 * aspect / (1.0 + aspect * aspect)


def radial_harmonic(pts: np.ndarray, centre: np.ndarray, k: int, samples: int = 360) -> complex:
    """k-th Fourier coefficient of the outline's radius r(theta) about ``centre``, over mean r.

    The outline is resampled uniformly in angle, so dense and sparse stretches weigh the same.
    Peaks of r at angle a give a phase of -k a.
    """
    d = np.asarray(pts, dtype=float) - centre
    th = np.arctan2(d[:, 1], d[:, 0])
    r = np.hypot(d[:, 0], d[:, 1])
    order = np.argsort(th)
    grid = np.linspace(-math.pi, math.pi, samples, endpoint=False)
    rg = np.interp(grid, th[order], r[order], period=2 * math.pi)
    return complex(np.mean(rg * np.exp(-1j * k * grid)) / max(float(rg.mean()), 1e-12))


def wrap_yaw(yaw: float, shape: Shape) -> float:
    """Yaw normalised to [0, period) of the shape's symmetry (0 for a cylinder)."""
    period = SYMMETRY[Shape(shape)]
    if period == 0.0:
        return 0.0
    y = math.fmod(yaw, period)
    return y + period if y < 0 else (0.0 if y >= period else y)


def yaw_error(a: float, b: float, shape: Shape) -> float:
    """Smallest |a - b| under the shape's symmetry, rad."""
    period = SYMMETRY[Shape(shape)]
    if period == 0.0:
        return 0.0
    d = math.fmod(a - b, period)
    d = d + period if d < 0 else d
    return min(d, period - d)


def rectangle_fit(pts: np.ndarray) -> tuple[float, float, float]:
    """Minimum-area rectangle of an outline: (long-axis yaw in [0, pi), long side, short side).

    The angle is recomputed from the box corners, never read from ``minAreaRect``'s angle, whose
    range changed across OpenCV versions.
    """
    rect = cv2.minAreaRect(np.asarray(pts, dtype=np.float32).reshape(-1, 1, 2))
    corners = cv2.boxPoints(rect).astype(float)
    e1, e2 = corners[1] - corners[0], corners[2] - corners[1]
    l1, l2 = float(np.hypot(*e1)), float(np.hypot(*e2))
    long_edge = e1 if l1 >= l2 else e2
    yaw = math.atan2(long_edge[1], long_edge[0]) % math.pi
    return yaw, max(l1, l2), min(l1, l2)


@dataclass(frozen=True)
class ShapePose:
    """A shape model's pose fitted to an outline: centre, yaw, circumradius, box side ratio."""

    shape: Shape
    centre: np.ndarray
    yaw: float
    size: float
    aspect: float = 1.0

    def outline(self) -> np.ndarray:
        a = self.aspect if self.shape is Shape.RECTANGULAR_PRISM else 0.6
        return footprint(self.shape, self.size, float(self.centre[0]), float(self.centre[1]), self.yaw, a)


def fit_shape(pts: np.ndarray, shape: Shape, area: float | None = None,
              centre: np.ndarray | None = None) -> ShapePose:
    """Pose of ``shape`` fitted to an outline on a right-handed plane (see module docstring).

    ``area`` and ``centre`` default to the outline polygon's; pass the pixel-count area when the
    outline runs inside the true boundary.
    """
    shape = Shape(shape)
    a, c = polygon_area_centroid(pts)
    area = abs(a) if area is None else float(area)
    c = c if centre is None else np.asarray(centre, dtype=float)
    aspect = 1.0
    if shape is Shape.CYLINDER:
        yaw = 0.0
    elif shape is Shape.RECTANGULAR_PRISM:
        yaw, long_side, short_side = rectangle_fit(pts)
        aspect = float(np.clip(short_side / max(long_side, 1e-12), 0.2, 1.0))
    else:
        k = 5 if shape is Shape.PENTAGRAM else 6
        yaw = -np.angle(radial_harmonic(pts, c, k)) / k
    size = math.sqrt(max(area, 0.0) / unit_area(shape, aspect))
    return ShapePose(shape, c, wrap_yaw(float(yaw), shape), size, aspect)


# ----- the segmenter ------------------------------------------------------------------------
def _check_image(image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray):
        raise SegmentationError(f"segment: expected an HxWx3 uint8 RGB image (numpy array), got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise SegmentationError(f"segment: expected an HxWx3 uint8 RGB image, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise SegmentationError(f"segment: expected an HxWx3 uint8 RGB image, got dtype {image.dtype}")
    if image.shape[0] < 16 or image.shape[1] < 16:
        raise SegmentationError(f"segment: image {image.shape[1]}x{image.shape[0]} is too small (>= 16x16)")


_K3 = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))


def _open_by_reconstruction(mask: np.ndarray) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Components of ``mask`` that survive a 3x3 opening, kept whole: (n, labels, stats, keep)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    opened = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _K3)
    keep = np.zeros(n, dtype=bool)
    keep[np.unique(labels[opened > 0])] = True
    keep[0] = False
    return n, labels, stats, keep


def segment(
    image_rgb: np.ndarray,
    thresholds: tuple[ColourThreshold, ...] = DEFAULT_THRESHOLDS,
    min_area_px: float = MIN_AREA_PX,
    top_fraction: float = TOP_FRACTION,
) -> list[Detection]:
    """Every object's top face in an RGB frame, sorted by colour, then v, then u.

    Raises ``SegmentationError`` for anything but an HxWx3 uint8 image.
    """
    _check_image(image_rgb)
    if not 0.5 < top_fraction < 1.0:
        raise SegmentationError(f"segment: top_fraction must be in (0.5, 1), got {top_fraction}")
    hsv = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    ycc = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2YCrCb)
    height, width = h.shape
    out: list[Detection] = []
    for th in thresholds:
        hue_ok = th.hue_lut()[h]
        mask = (hue_ok & (s >= th.s_min) & (v >= th.v_min)).astype(np.uint8)
        n, labels, stats, keep = _open_by_reconstruction(mask)
        for i in range(1, n):
            x0, y0, w, hh, area = (int(t) for t in stats[i])
            if not keep[i] or area < min_area_px:
                continue
            border = x0 == 0 or y0 == 0 or x0 + w == width or y0 + hh == height
            pad = 6  # room for the soft edge and the table ring around it
            xa, ya = max(x0 - pad, 0), max(y0 - pad, 0)
            xb, yb = min(x0 + w + pad, width), min(y0 + hh + pad, height)
            comp = labels[ya:yb, xa:xb] == i
            faces = _top_faces(comp, ycc[ya:yb, xa:xb].astype(np.float32), top_fraction, min_area_px)
            # the colour blob (top and visible sides) of a single object: its base's parallax
            blob = _outline(comp.astype(np.float32), xa, ya) if len(faces) == 1 else None
            for soft in faces:
                det = _describe(soft, xa, ya, th.colour, border, None if blob is None else blob[0])
                if det is not None and det.area_px >= min_area_px:
                    out.append(det)
    out.sort(key=lambda d: (list(Colour).index(d.colour), d.centroid_px[1], d.centroid_px[0]))
    return out


def _top_faces(comp: np.ndarray, ycc: np.ndarray, top_fraction: float, min_area_px: float) -> list[np.ndarray]:
    """Soft top-face masks (one per top face) of one colour blob, in the blob's ROI.

    Coverage by the object is measured on the chroma plane, where a pixel's colour mixes linearly
    between the object's and the table's (the table's chroma is read on a ring 3-5 px outside the
    blob, beyond the mixed pixels). Chroma scales with brightness, so the shaded side faces sit at
    about half coverage too. Brightness is luma (Y): JPEG keeps it at full resolution while it
    halves and blurs chroma, so a value/saturation cut would eat into a face's edge where blurred
    chroma meets sharp luma. The top's luma is the 90th percentile over the blob's fully covered
    core (its table-mixed rim, brighter than a blue or red top, is left out).
    """
    y, chroma = ycc[..., 0], ycc[..., 1:]
    c8 = comp.astype(np.uint8)
    ring = cv2.dilate(c8, _K3, iterations=5).astype(bool) & ~cv2.dilate(c8, _K3, iterations=2).astype(bool)
    c_bg = np.median(chroma[ring], axis=0) if ring.any() else np.array([128.0, 128.0])
    d = chroma - c_bg
    dist = np.hypot(d[..., 0], d[..., 1])
    strong = comp & (dist >= np.percentile(dist[comp], 80))
    axis = d[strong].mean(axis=0)
    f_col = np.clip((d @ axis) / max(float(axis @ axis), 1.0), 0.0, 1.0)
    core = comp & (f_col >= 0.8)
    if not core.any():
        return []
    y_top = float(np.percentile(y[core], 90))
    top = (core & (y >= top_fraction * y_top)).astype(np.uint8)
    top = cv2.morphologyEx(top, cv2.MORPH_CLOSE, _K3) & c8
    m, tl, tstats, _ = cv2.connectedComponentsWithStats(top, connectivity=8)
    lo = 2.0 * top_fraction - 1.0  # f_top = 0.5 exactly at top_fraction * y_top
    f_top = np.clip((y / max(y_top, 1.0) - lo) / (1.0 - lo), 0.0, 1.0)
    y_bg = float(np.median(y[ring])) if ring.any() else 255.0
    if y_bg - y_top >= LUMA_CONTRAST:
        # a top darker than the table: its edge on the table is sharper in luma than in chroma
        f_lum = np.clip((y_bg - y) / (y_bg - y_top), 0.0, 1.0)
        soft = np.minimum(np.minimum(f_lum, f_top), np.clip(2.0 * f_col, 0.0, 1.0))
    else:
        soft = np.minimum(f_col, f_top)
    out = []
    for j in range(1, m):
        if tstats[j, cv2.CC_STAT_AREA] < min_area_px:
            continue
        near = cv2.dilate((tl == j).astype(np.uint8), _K3, iterations=2).astype(np.float32)
        out.append(soft * near)
    return out


_PAD = 2  # zero border around an ROI before upsampling, so outlines close


def _up_to_px(q: np.ndarray, x0: int, y0: int) -> np.ndarray:
    """Upsampled-ROI coordinates -> image pixels: upsampled pixel centre i is at (i + 0.5) / F - 0.5
    (``cv2.resize``'s half-pixel alignment), offset by the ROI's corner."""
    return (np.asarray(q, dtype=float) + 0.5) / UPSAMPLE - 0.5 + np.array([x0 - _PAD, y0 - _PAD], dtype=float)


def _outline(soft: np.ndarray, x0: int, y0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Sub-pixel outline of a soft mask (ROI at pixel (x0, y0)): the 0.5 level of its x``UPSAMPLE``
    bilinear upsampling. Returns (outline in image pixels, filled upsampled mask, outline in
    upsampled pixels), or None if nothing is left."""
    F, pad = UPSAMPLE, _PAD
    up = cv2.resize(np.pad(soft.astype(np.float32), pad), None, fx=F, fy=F, interpolation=cv2.INTER_LINEAR)
    up_mask = (up >= 0.5).astype(np.uint8)
    contours, _ = cv2.findContours(up_mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    cnt = max(contours, key=cv2.contourArea).reshape(-1, 2)
    if len(cnt) < 8:
        return None
    filled = np.zeros_like(up_mask)
    cv2.drawContours(filled, [cnt.reshape(-1, 1, 2)], -1, 1, thickness=cv2.FILLED)
    cnt = cnt.astype(float)
    return _up_to_px(cnt, x0, y0), filled, cnt


def _describe(soft: np.ndarray, x0: int, y0: int, colour: Colour, border: bool,
              blob: np.ndarray | None) -> Detection | None:
    """Outline, shape class and pose of one top face's soft mask (ROI at pixel (x0, y0))."""
    found = _outline(soft, x0, y0)
    if found is None:
        return None
    contour_px, up_mask, cnt = found
    F = UPSAMPLE
    mom = cv2.moments(up_mask, binaryImage=True)
    if mom["m00"] <= 0:
        return None
    centre_up = np.array([mom["m10"] / mom["m00"], mom["m01"] / mom["m00"]])
    area_up = float(mom["m00"])
    # screen coordinates (x = u, y = -v): right-handed, so footprints and yaws read as on screen
    scr = np.column_stack([cnt[:, 0], -cnt[:, 1]])
    scr_c = np.array([centre_up[0], -centre_up[1]])
    fits = {sh: fit_shape(scr, sh, area=area_up, centre=scr_c) for sh in Shape}
    scores = {sh: _iou(up_mask, f) for sh, f in fits.items()}
    a5 = 2.0 * abs(radial_harmonic(scr, scr_c, 5))
    a6 = 2.0 * abs(radial_harmonic(scr, scr_c, 6))
    shape, confidence = classify(scores, a5, a6)
    best = fits[shape]
    return Detection(
        colour=colour,
        shape=shape,
        centroid_px=tuple(float(t) for t in _up_to_px(centre_up, x0, y0)),
        area_px=area_up / (F * F),
        size_px=best.size / F,
        yaw=best.yaw,
        contour=contour_px,
        blob_contour=blob,
        score=float(scores[shape]),
        confidence=confidence,
        aspect=best.aspect,
        touches_border=border,
        features={**{f"iou_{sh.value}": round(float(v), 4) for sh, v in scores.items()},
                  "a5": round(a5, 4), "a6": round(a6, 4)},
    )


#: Decision thresholds of ``classify``, each at the geometric mean of the closest values of the
#: two classes it separates, measured on the *training* conditions (132 reaching/grasping scenes,
#: ~500 objects) laid out on the twin (640x480, JPEG q80, ~1.5 mm/px): the outline's 5th radial
#: harmonic is >= 0.205 for stars, <= 0.030 for the rest; the 6th is >= 0.038 for hexagons,
#: <= 0.014 for cylinders (an ideal hexagon's is 0.058). The test conditions were not looked at.
STAR_A5 = 0.078
HEXAGON_A6 = 0.023
#: IoU lead of the box model over the best round model that counts as a sure box.
BOX_IOU_SCALE = 0.05


def classify(ious: dict[Shape, float], a5: float, a6: float) -> tuple[Shape, float]:
    """Shape class from an outline's model IoUs and radial harmonics, and a confidence in [0, 1].

    Three decisions: star or not (5th harmonic: five points), box or round (IoU of the box model
    against the better of cylinder and hexagon: four straight sides), hexagon or cylinder (6th
    harmonic: six corners; the IoUs of these two differ by < 1 % at 10 px radii, the harmonic by
    3x). The confidence is the smallest relative distance from a threshold along the way
    (1 = at least a threshold's width away, 0 = on it).
    """
    def sure(x: float, t: float, scale: float) -> float:
        return float(min(1.0, abs(x - t) / scale))

    if a5 >= STAR_A5:
        return Shape.PENTAGRAM, sure(a5, STAR_A5, STAR_A5)
    c_star = sure(a5, STAR_A5, STAR_A5)
    lead = ious[Shape.RECTANGULAR_PRISM] - max(ious[Shape.CYLINDER], ious[Shape.HEXAGONAL_PRISM])
    if lead > 0:
        return Shape.RECTANGULAR_PRISM, min(c_star, sure(lead, 0.0, BOX_IOU_SCALE))
    c_box = sure(lead, 0.0, BOX_IOU_SCALE)
    shape = Shape.HEXAGONAL_PRISM if a6 >= HEXAGON_A6 else Shape.CYLINDER
    return shape, min(c_star, c_box, sure(a6, HEXAGON_A6, HEXAGON_A6))


_SHIFT = 4


def _iou(mask: np.ndarray, pose: ShapePose) -> float:
    """IoU of a binary mask with a model outline (screen coordinates) drawn on the same grid."""
    poly = pose.outline()
    pix = np.column_stack([poly[:, 0], -poly[:, 1]])
    canvas = np.zeros_like(mask)
    pts = np.rint(pix * (1 << _SHIFT)).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(canvas, [pts], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    inter = int(np.count_nonzero(canvas & mask))
    union = int(np.count_nonzero(canvas | mask))
    return inter / union if union else 0.0
