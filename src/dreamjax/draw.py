"""Pictures people look at: frame strips and top-down maps (OpenCV, BGR canvases).

Used by ``show`` (recordings) and later by the dream pictures (paper Figs. 3, 4, 7)
and the trajectory plots (Fig. 6).
"""

from __future__ import annotations

import os

import cv2
import numpy as np

GOAL_BGR = (60, 200, 60)
TEXT_BGR = (30, 30, 30)
BACKGROUND = 245
PALETTE = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148),
           (75, 86, 140), (194, 119, 227), (127, 127, 127), (34, 189, 188), (207, 190, 23)]


def put_text(img, text, org, scale=0.4, color=TEXT_BGR):
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)


def frame_strip(images_rgb: np.ndarray, labels=None, highlight=None, scale: int = 2, pad: int = 3) -> np.ndarray:
    """One row of frames, uint8 (K, H, W, 3) RGB -> BGR canvas.

    ``labels``: K strings drawn under the frames; ``highlight``: K bools, framed in
    green (goal frames).
    """
    k, h, w, _ = images_rgb.shape
    cell_h, cell_w = h * scale, w * scale
    label_h = 14 if labels is not None else 0
    canvas = np.full((cell_h + 2 * pad + label_h, k * (cell_w + pad) + pad, 3), BACKGROUND, np.uint8)
    for i in range(k):
        x = pad + i * (cell_w + pad)
        frame = cv2.resize(images_rgb[i], (cell_w, cell_h), interpolation=cv2.INTER_NEAREST)
        canvas[pad : pad + cell_h, x : x + cell_w] = frame[..., ::-1]
        if highlight is not None and highlight[i]:
            cv2.rectangle(canvas, (x - 2, pad - 2), (x + cell_w + 1, pad + cell_h + 1), GOAL_BGR, 2)
        if labels is not None:
            put_text(canvas, str(labels[i]), (x, pad + cell_h + label_h - 3), 0.33)
    return canvas


def stack(rows, pad: int = 4) -> np.ndarray:
    """Stack BGR canvases vertically, left-aligned, on a common width."""
    width = max(r.shape[1] for r in rows)
    out = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=BACKGROUND) for r in rows]
    gap = np.full((pad, width, 3), BACKGROUND, np.uint8)
    return np.concatenate([x for r in out for x in (r, gap)][:-1], axis=0)


def side_by_side(a: np.ndarray, b: np.ndarray, pad: int = 8) -> np.ndarray:
    h = max(a.shape[0], b.shape[0])
    a = np.pad(a, ((0, h - a.shape[0]), (0, pad), (0, 0)), constant_values=BACKGROUND)
    b = np.pad(b, ((0, h - b.shape[0]), (0, 0), (0, 0)), constant_values=BACKGROUND)
    return np.concatenate([a, b], axis=1)


def title(img: np.ndarray, text: str, color=None) -> np.ndarray:
    """Put a one-line title above ``img``, after a colour swatch when ``color`` is given."""
    bar = np.full((20, img.shape[1], 3), BACKGROUND, np.uint8)
    x = 4
    if color is not None:
        cv2.rectangle(bar, (4, 5), (14, 15), color, -1)
        x = 20
    put_text(bar, text, (x, 14), 0.45)
    return np.concatenate([bar, img], axis=0)


class MapCanvas:
    """A top-down map, metres -> pixels with y up, covering ``lo``..``hi`` (m).

    With ``room`` the rectangle (0, 0)..``hi`` is drawn as the room's walls.
    """

    def __init__(self, lo=(0.0, 0.0), hi=(6.0, 5.0), room: bool = True, pixels_per_m: int = 80, margin: int = 24):
        self.lo, self.hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        self.ppm, self.margin = pixels_per_m, margin
        w, h = ((self.hi - self.lo) * pixels_per_m).astype(int) + 2 * margin
        self.img = np.full((h, w, 3), 255, np.uint8)
        if room:
            cv2.rectangle(self.img, self.px(*self.lo), self.px(*self.hi), (60, 60, 60), 2)

    @classmethod
    def around(cls, points_xy, pixels_per_m: int = 80) -> "MapCanvas":
        """A canvas for data without a room layout: the points' bounding box + 0.5 m."""
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        return cls(pts.min(0) - 0.5, pts.max(0) + 0.5, room=False, pixels_per_m=pixels_per_m)

    def px(self, x, y):
        return (int(round(self.margin + (x - self.lo[0]) * self.ppm)),
                int(round(self.img.shape[0] - self.margin - (y - self.lo[1]) * self.ppm)))

    def furniture(self, items):
        for it in items:
            bgr = tuple(int(255 * c) for c in it["rgba"][2::-1])
            x, y = it["xy"]
            if it["kind"] == "box":
                sx, sy = it["size"][0] / 2, it["size"][1] / 2
                cv2.rectangle(self.img, self.px(x - sx, y - sy), self.px(x + sx, y + sy), bgr, -1)
            else:
                cv2.circle(self.img, self.px(x, y), int(it["size"][0] * self.ppm), bgr, -1)

    def trajectory(self, poses: np.ndarray, color, radius_m: float = 0.06):
        """Draw an (N, 3) pose track: a line, the start as a ring with a heading tick."""
        pts = np.array([self.px(x, y) for x, y, _ in poses], np.int32)
        cv2.polylines(self.img, [pts], False, color, 1, cv2.LINE_AA)
        x, y, th = poses[0]
        cv2.circle(self.img, self.px(x, y), int(radius_m * self.ppm), color, 2)
        cv2.line(self.img, self.px(x, y), self.px(x + 0.25 * np.cos(th), y + 0.25 * np.sin(th)), color, 2)

    def goal_points(self, poses: np.ndarray):
        """Small green dots at the (N, 2+) positions of goal frames."""
        for x, y in np.asarray(poses)[:, :2]:
            cv2.circle(self.img, self.px(x, y), 2, GOAL_BGR, -1)

    def target(self, xy, color, label: str = "", radius_m: float = 0.15):
        c = self.px(*xy)
        cv2.circle(self.img, c, max(2, int(radius_m * self.ppm)), color, -1)
        cv2.circle(self.img, c, max(2, int(radius_m * self.ppm)), (0, 0, 0), 1)
        if label:
            put_text(self.img, label, (c[0] + 6, c[1] - 6), 0.35)


def line_plot(series: dict, title_text: str = "", xlabel: str = "", size=(520, 300)) -> np.ndarray:
    """A line plot of ``{name: ys}`` (each a 1-D sequence, x = 1..len) on a BGR canvas,
    one colour per series, with the y range and the last value of each written on it."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 56, 12, 24, 34
    ys = [np.asarray(v, np.float64) for v in series.values()]
    finite = np.concatenate([y[np.isfinite(y)] for y in ys]) if ys else np.zeros(1)
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    n = max(len(y) for y in ys) if ys else 1
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (150, 150, 150), 1)
    put_text(img, f"{hi:.3g}", (4, top + 8))
    put_text(img, f"{lo:.3g}", (4, h - bottom))
    put_text(img, xlabel + f" (1..{n})", (left, h - 10))
    put_text(img, title_text, (left, 16), 0.45)
    for i, (name, y) in enumerate(zip(series, ys)):
        color = PALETTE[i % len(PALETTE)]
        xs = left + (np.arange(len(y)) / max(n - 1, 1)) * (w - left - right)
        py = (h - bottom) - (np.nan_to_num(y, nan=lo) - lo) / (hi - lo) * (h - top - bottom)
        pts = np.stack([xs, py], axis=1).round().astype(np.int32)
        cv2.polylines(img, [pts], False, color, 1, cv2.LINE_AA)
        last = f"{name}: {y[-1]:.3g}" if len(y) else name
        put_text(img, last, (w - right - 150, top + 14 + 14 * i), 0.38, color)
    return img


def save(path: str, img_bgr: np.ndarray) -> None:
    """Write a picture; the file type follows the extension."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    if not cv2.imwrite(path, img_bgr):
        raise OSError(f"could not write picture {path} (unsupported extension?)")
