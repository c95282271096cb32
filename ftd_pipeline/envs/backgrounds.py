"""Background video sources whose frames replace the sky/floor pixels of DMControl frames.

Two sources share one small interface (`BackgroundSource` -> `Clip` -> `frame(t)`):

* `ProceduralBackgrounds`: needs no download. Each clip pans/zooms over one of the photos
  bundled inside scikit-image and has a few textured shapes bouncing across it. Frames are
  rendered lazily from parameters drawn from `np.random.default_rng((seed, clip_id))`, so a
  (seed, clip id, t) triple gives the same bytes in any process.
* `FolderBackgrounds`: real distractor videos (e.g. DMControl-GB `video_hard`, DAVIS frame
  folders), decoded once per clip and kept in a small LRU cache.
"""

from __future__ import annotations

import importlib.util
import math
import os
import re
from collections import OrderedDict
from functools import lru_cache
from pathlib import Path
from typing import Protocol, runtime_checkable

# FFmpeg inside OpenCV logs straight to stderr; our own one-line errors say what failed.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ftd_pipeline.errors import FtdError  # noqa: E402

SPLITS = ("train", "test")

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".webm", ".mkv")
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")


@runtime_checkable
class Clip(Protocol):
    """One background video; `frame(t)` wraps t modulo `num_frames`."""

    clip_id: int
    num_frames: int

    def frame(self, t: int) -> np.ndarray:
        """uint8 (H, W, 3) RGB frame at time t (modulo num_frames)."""
        ...


@runtime_checkable
class BackgroundSource(Protocol):
    """A set of clips with a fixed train/test split by clip id."""

    name: str

    def clip_ids(self, split: str) -> list[int]: ...

    def clip(self, clip_id: int, size: tuple[int, int]) -> Clip: ...


def make_background_source(spec: str, seed: int = 0) -> BackgroundSource:
    """'procedural' -> ProceduralBackgrounds(seed); anything else is a folder path -> FolderBackgrounds."""
    spec = str(spec).strip()
    if not spec:
        raise FtdError("background source is empty: give 'procedural' or a folder of videos")
    if spec == "procedural":
        return ProceduralBackgrounds(seed=seed)
    return FolderBackgrounds(spec)


# ----------------------------------------------------------------------------- helpers


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise FtdError(f"unknown background split {split!r}; expected one of: {', '.join(SPLITS)}")


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in size)
    except (TypeError, ValueError):
        raise FtdError(f"background size must be (height, width), got {size!r}") from None
    if h < 1 or w < 1:
        raise FtdError(f"background size must be positive, got {size!r}")
    return h, w


def _split_ids(n: int, n_train: int, split: str, what: str) -> list[int]:
    _check_split(split)
    if split == "train":
        return list(range(n_train))
    if n_train >= n:
        raise FtdError(f"{what} has too few clips for a test split ({n} clip(s), all used for train)")
    return list(range(n_train, n))


class _LRU:
    """Tiny LRU cache: decoded/prepared clips are reused, but memory stays bounded."""

    def __init__(self, maxsize: int):
        self.maxsize = maxsize
        self._items: OrderedDict = OrderedDict()

    def get(self, key, make):
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]
        value = make()
        self._items[key] = value
        while len(self._items) > self.maxsize:
            self._items.popitem(last=False)
        return value


def _resize(img: np.ndarray, h: int, w: int) -> np.ndarray:
    """INTER_AREA when shrinking (no aliasing), linear when enlarging."""
    shrink = h <= img.shape[0] and w <= img.shape[1]
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


# ----------------------------------------------------------------------------- procedural

# (skimage.data name, file bundled in skimage/data/, is_grey). All ship inside the scikit-image
# wheel; the pooch-downloaded ones (eagle, lily, kidney, ...) are deliberately absent.
# horse (a binary silhouette), microaneurysms (102 px) and the synthetic charts are left out
# because they make dull or blurry backgrounds.
_SKIMAGE_IMAGES = (
    ("astronaut", "astronaut.png", False),
    ("chelsea", "chelsea.png", False),
    ("coffee", "coffee.png", False),
    ("rocket", "rocket.jpg", False),
    ("hubble_deep_field", "hubble_deep_field.jpg", False),
    ("immunohistochemistry", "ihc.png", False),
    ("retina", "retina.jpg", False),
    ("stereo_motorcycle", "motorcycle_left.png", False),
    ("camera", "camera.png", True),
    ("coins", "coins.png", True),
    ("moon", "moon.png", True),
    ("page", "page.png", True),
    ("text", "text.png", True),
    ("clock", "clock_motion.png", True),
    ("cell", "cell.png", True),
    ("brick", "brick.png", True),
    ("grass", "grass.png", True),
    ("gravel", "gravel.png", True),
)


def _skimage_data_dir() -> Path | None:
    # Located without importing skimage: importing is slow and its data fetchers may try pooch.
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0]) / "data"


@lru_cache(maxsize=1)
def available_images() -> tuple[tuple[str, str, bool], ...]:
    """The bundled skimage images present in this install (never downloads anything)."""
    data_dir = _skimage_data_dir()
    if data_dir is None:
        return ()
    return tuple(entry for entry in _SKIMAGE_IMAGES if (data_dir / entry[1]).is_file())


@lru_cache(maxsize=None)
def _load_image(filename: str, grey: bool) -> np.ndarray:
    """Read a bundled file straight from disk (skimage.data.* could fall back to a download).

    Returns (H, W) uint8 for grey images and (H, W, 3) RGB uint8 otherwise; loaded once per process.
    """
    from PIL import Image  # not cv2: libpng prints a warning about one file's colour profile

    path = _skimage_data_dir() / filename
    try:
        with Image.open(path) as image:
            img = np.array(image.convert("L" if grey else "RGB"))
    except OSError:
        raise FtdError(f"cannot read scikit-image sample image {path}") from None
    img.flags.writeable = False  # shared by every clip
    return img


def _colourise(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Grey -> RGB through a random 3-stop colour gradient; RGB -> random hue/saturation shift.

    Always draws the same number of random values, so later draws do not depend on the image kind.
    """
    stops = rng.uniform(0, 255, size=(3, 3))
    stops[0] *= 0.5  # dark end stays darkish, so the texture keeps its contrast
    stops[2] = 128 + stops[2] / 2
    hue_shift = int(rng.integers(0, 180)) if rng.random() < 0.6 else 0
    sat_scale = rng.uniform(0.8, 1.4)
    if img.ndim == 2:
        levels = np.arange(256)
        lut = np.stack([np.interp(levels, [0, 128, 255], stops[:, c]) for c in range(3)], axis=-1)
        lut = lut.round().astype(np.uint8).reshape(256, 1, 3)
        return cv2.LUT(cv2.cvtColor(img, cv2.COLOR_GRAY2RGB), lut)
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    h = ((hsv[..., 0].astype(np.int16) + hue_shift) % 180).astype(np.uint8)
    s = np.clip(hsv[..., 1] * sat_scale, 0, 255).astype(np.uint8)
    return cv2.cvtColor(np.dstack([h, s, hsv[..., 2]]), cv2.COLOR_HSV2RGB)


def _triangle(phase: float) -> float:
    """Bounce: 0 -> 1 -> 0 as phase goes 0 -> 0.5 -> 1 (periodic with period 1)."""
    return 1.0 - abs(2.0 * (phase % 1.0) - 1.0)


class _Shape:
    """A textured shape (ellipse, rectangle or polygon) bouncing across the frame.

    Alpha blending terms are precomputed at construction so pasting is a few small numpy ops.
    """

    def __init__(self, rng: np.random.Generator, images, size: tuple[int, int]):
        H, W = size
        short = min(H, W)
        # --- all random draws first, independent of `size`
        kind = int(rng.integers(0, 3))  # 0 ellipse, 1 rectangle, 2 polygon
        rel_h, rel_w = rng.uniform(0.18, 0.45, size=2)
        if kind == 0 and rng.random() < 0.5:
            rel_w = rel_h  # a circle
        name, filename, grey = images[int(rng.integers(0, len(images)))]
        crop_frac = rng.uniform(0.15, 0.5)
        crop_pos = rng.random(2)
        corners = int(rng.integers(3, 7))  # evenly spread, jittered angles keep the polygon fat
        spread = (np.arange(corners) + rng.uniform(-0.3, 0.3, corners)) * 2 * np.pi / corners
        angles = rng.uniform(0, 2 * np.pi) + spread
        radii = rng.uniform(0.75, 1.0, size=corners)
        # Integer bounces per clip period keep the clip loop seamless at t = num_frames.
        self.kx, self.ky = (int(k) for k in rng.integers(1, 6, size=2))
        self.px, self.py = rng.random(2)
        src = _load_image(filename, grey)
        colour_rng = np.random.default_rng(rng.integers(0, 2**63))

        # --- size-dependent preparation
        self.h = max(2, round(rel_h * short))
        self.w = max(2, round(rel_w * short))
        ih, iw = src.shape[:2]
        ch = max(2, round(crop_frac * min(ih, iw)))
        cw = max(2, min(iw, round(ch * self.w / self.h)))
        y0 = int(crop_pos[0] * (ih - ch))
        x0 = int(crop_pos[1] * (iw - cw))
        patch = _colourise(_resize(src[y0 : y0 + ch, x0 : x0 + cw], self.h, self.w), colour_rng)

        mask = np.zeros((self.h, self.w), np.uint8)
        cy, cx = (self.h - 1) / 2, (self.w - 1) / 2
        if kind == 0:
            centre, axes = (round(cx), round(cy)), (max(1, round(cx)), max(1, round(cy)))
            cv2.ellipse(mask, centre, axes, 0, 0, 360, 255, -1, cv2.LINE_AA)
        elif kind == 1:
            mask[:] = 255
        else:
            pts = np.stack([cx + cx * radii * np.cos(angles), cy + cy * radii * np.sin(angles)], axis=1)
            cv2.fillConvexPoly(mask, np.round(pts).astype(np.int32), 255, cv2.LINE_AA)
        alpha = (mask.astype(np.float32) / 255.0)[..., None]
        self._premul = patch.astype(np.float32) * alpha + 0.5  # +0.5: round on the uint8 cast
        self._keep = 1.0 - alpha
        # Shapes may leave the frame by up to a third of their size, like objects passing by.
        self.x_lo, self.x_hi = -self.w / 3, W - 2 * self.w / 3
        self.y_lo, self.y_hi = -self.h / 3, H - 2 * self.h / 3

    def paste(self, out: np.ndarray, phase: float) -> None:
        H, W = out.shape[:2]
        x = round(self.x_lo + (self.x_hi - self.x_lo) * _triangle(self.px + self.kx * phase))
        y = round(self.y_lo + (self.y_hi - self.y_lo) * _triangle(self.py + self.ky * phase))
        x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + self.w, W), min(y + self.h, H)
        if x0 >= x1 or y0 >= y1:
            return
        region = out[y0:y1, x0:x1]
        sy, sx = slice(y0 - y, y1 - y), slice(x0 - x, x1 - x)
        region[...] = region * self._keep[sy, sx] + self._premul[sy, sx]


class ProceduralClip:
    """Pan/zoom/rotate over one photo plus bouncing textured shapes, rendered per frame."""

    def __init__(self, seed: int, clip_id: int, num_frames: int, size: tuple[int, int]):
        self.clip_id = clip_id
        self.num_frames = num_frames
        self.size = size
        H, W = size
        images = available_images()
        rng = np.random.default_rng((seed, clip_id))

        # Base image and its look.
        name, filename, grey = images[int(rng.integers(0, len(images)))]
        self.image_name = name
        flip = rng.random() < 0.5
        # How much bigger than the output the resized photo is (visible fraction ~ 1/margin).
        margin = rng.uniform(1.4, 2.0)
        colour_rng = np.random.default_rng(rng.integers(0, 2**63))
        # Camera path: sums of sinusoids with an integer number of cycles per clip, so the
        # motion is smooth and loops seamlessly when t wraps at num_frames.
        self._kx = rng.integers(1, 5, size=2)
        self._ky = rng.integers(1, 5, size=2)
        self._phx, self._phy = rng.uniform(0, 2 * np.pi, size=(2, 2))
        self._wx, self._wy = rng.uniform(0.2, 1.0, size=(2, 2))
        self._zoom_hi = 1.0 + rng.uniform(0.15, 0.6)
        self._kz = int(rng.integers(1, 4))
        self._phz = rng.uniform(0, 2 * np.pi)
        self._rot_amp = math.radians(rng.uniform(0, 8))
        self._kr = int(rng.integers(1, 3))
        self._phr = rng.uniform(0, 2 * np.pi)
        num_shapes = int(rng.integers(2, 6))
        shape_seeds = rng.integers(0, 2**63, size=num_shapes)

        src = _load_image(filename, grey)
        ih, iw = src.shape[:2]
        scale = max(margin * H / ih, margin * W / iw)
        bh, bw = max(H, round(ih * scale)), max(W, round(iw * scale))
        base = _colourise(_resize(src, bh, bw), colour_rng)
        self._base = np.ascontiguousarray(base[:, ::-1] if flip else base)
        # Pan amplitude: keep the un-zoomed window (zoom 1.0 == output size) inside the photo.
        self._ax = 0.45 * (bw - W) / self._wx.sum()
        self._ay = 0.45 * (bh - H) / self._wy.sum()
        self._centre = (bw / 2, bh / 2)
        self._shapes = [_Shape(np.random.default_rng(s), images, size) for s in shape_seeds]

    def _affine(self, u: float) -> np.ndarray:
        """Output->photo map at clip phase u in [0, 2*pi): rotate, zoom and pan about the centre."""
        cx = self._centre[0] + self._ax * float(self._wx @ np.sin(self._kx * u + self._phx))
        cy = self._centre[1] + self._ay * float(self._wy @ np.sin(self._ky * u + self._phy))
        zoom = 1.0 + (self._zoom_hi - 1.0) * 0.5 * (1.0 + math.sin(self._kz * u + self._phz))
        rot = self._rot_amp * math.sin(self._kr * u + self._phr)
        c, s = math.cos(rot) / zoom, math.sin(rot) / zoom
        H, W = self.size
        ox, oy = (W - 1) / 2, (H - 1) / 2
        return np.array([[c, -s, cx - (c * ox - s * oy)], [s, c, cy - (s * ox + c * oy)]])

    def frame(self, t: int) -> np.ndarray:
        t = int(t) % self.num_frames
        H, W = self.size
        out = cv2.warpAffine(
            self._base,
            self._affine(2 * math.pi * t / self.num_frames),
            (W, H),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REFLECT_101,  # only rotated corners can reach the border
        )
        phase = t / self.num_frames
        for shape in self._shapes:
            shape.paste(out, phase)
        return out


class ProceduralBackgrounds:
    """Download-free distractor videos made from scikit-image's bundled photos.

    Clip ids 0..num_train-1 are the train split, num_train..num_clips-1 the test split.
    """

    def __init__(self, seed: int = 0, num_clips: int = 100, num_train: int = 80, num_frames: int = 500):
        if num_clips < 1:
            raise FtdError(f"num_clips must be at least 1, got {num_clips}")
        if not 1 <= num_train <= num_clips:
            raise FtdError(f"num_train must be between 1 and num_clips={num_clips}, got {num_train}")
        if num_frames < 1:
            raise FtdError(f"num_frames must be at least 1, got {num_frames}")
        if not available_images():
            raise FtdError("no scikit-image sample images found; 'procedural' backgrounds need scikit-image")
        self.name = "procedural"
        self.seed = int(seed)
        self.num_clips = num_clips
        self.num_train = num_train
        self.num_frames = num_frames
        self._cache = _LRU(maxsize=16)

    def clip_ids(self, split: str) -> list[int]:
        return _split_ids(self.num_clips, self.num_train, split, "the procedural background set")

    def clip(self, clip_id: int, size: tuple[int, int]) -> ProceduralClip:
        clip_id = int(clip_id)
        if not 0 <= clip_id < self.num_clips:
            raise FtdError(f"procedural background clip id {clip_id} out of range 0..{self.num_clips - 1}")
        size = _check_size(size)
        return self._cache.get(
            (clip_id, size), lambda: ProceduralClip(self.seed, clip_id, self.num_frames, size)
        )


# ----------------------------------------------------------------------------- folder


class FramesClip:
    """A decoded clip held in memory as a (T, H, W, 3) uint8 RGB array."""

    def __init__(self, clip_id: int, frames: np.ndarray):
        self.clip_id = clip_id
        self.frames = frames
        self.num_frames = len(frames)

    def frame(self, t: int) -> np.ndarray:
        # A copy, so a caller compositing in place cannot corrupt the cached clip.
        return self.frames[int(t) % self.num_frames].copy()


def _natural_key(text: str) -> list:
    """'video2' sorts before 'video10'."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", text)]


def _find_clips(root: Path) -> list[Path]:
    """Video files and frame folders (directories directly holding images) under root."""
    clips: list[Path] = []
    for dirpath, dirnames, filenames in os.walk(root):
        # Hidden entries (e.g. macOS '._video0.mp4') and DAVIS mask folders are not backgrounds.
        dirnames[:] = [d for d in dirnames if not d.startswith(".") and d.lower() != "annotations"]
        files = [f for f in filenames if not f.startswith(".")]
        clips += [Path(dirpath, f) for f in files if f.lower().endswith(VIDEO_EXTENSIONS)]
        if any(f.lower().endswith(IMAGE_EXTENSIONS) for f in files):
            clips.append(Path(dirpath))
    return sorted(clips, key=lambda p: _natural_key(p.relative_to(root).as_posix()))


def _decode_video(path: Path, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise FtdError(f"cannot open background video {path}")
        frames = []
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(_resize(bgr, h, w), cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    if not frames:
        raise FtdError(f"background video {path} yielded no frames (corrupt or unsupported codec)")
    return np.stack(frames)


def _read_frame_folder(path: Path, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    files = sorted(
        (f for f in path.iterdir() if f.suffix.lower() in IMAGE_EXTENSIONS and not f.name.startswith(".")),
        key=lambda f: _natural_key(f.name),
    )
    frames = []
    for f in files:
        bgr = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FtdError(f"cannot read background frame {f}")
        frames.append(cv2.cvtColor(_resize(bgr, h, w), cv2.COLOR_BGR2RGB))
    return np.stack(frames)


class FolderBackgrounds:
    """Clips from a folder of videos (*.mp4, *.avi, *.mov, *.webm, *.mkv) and/or frame folders.

    Clips are numbered in natural path order; the first round(train_fraction * n) (at least 1)
    are the train split, the rest the test split. Clips are decoded on first use at the
    requested size and the last few are kept in memory.
    """

    def __init__(self, path: str | Path, train_fraction: float = 0.8, cache_size: int = 4):
        root = Path(path).expanduser()
        if not root.exists():
            raise FtdError(f"background folder {root} does not exist")
        if not root.is_dir():
            raise FtdError(f"background path {root} is not a directory")
        if not 0.0 < train_fraction <= 1.0:
            raise FtdError(f"train_fraction must be in (0, 1], got {train_fraction}")
        self.root = root.resolve()
        self.name = str(self.root)
        self.paths = _find_clips(self.root)
        if not self.paths:
            kinds = ", ".join(VIDEO_EXTENSIONS)
            raise FtdError(f"background folder {root} contains no video files ({kinds}) or frame folders")
        self.num_train = max(1, round(train_fraction * len(self.paths)))
        self._cache = _LRU(maxsize=cache_size)

    def clip_ids(self, split: str) -> list[int]:
        return _split_ids(len(self.paths), self.num_train, split, f"background folder {self.root}")

    def clip(self, clip_id: int, size: tuple[int, int]) -> FramesClip:
        clip_id = int(clip_id)
        if not 0 <= clip_id < len(self.paths):
            last = len(self.paths) - 1
            raise FtdError(f"background clip id {clip_id} out of range 0..{last} in {self.root}")
        size = _check_size(size)

        def load() -> FramesClip:
            path = self.paths[clip_id]
            frames = _read_frame_folder(path, size) if path.is_dir() else _decode_video(path, size)
            return FramesClip(clip_id, frames)

        return self._cache.get((clip_id, size), load)
