"""Background sources: procedural clips from skimage photos and folders of videos / frame folders."""

import hashlib
import subprocess
import sys

import cv2
import numpy as np
import pytest

from ftd_pipeline.envs.backgrounds import (
    SPLITS,
    FolderBackgrounds,
    ProceduralBackgrounds,
    available_images,
    make_background_source,
)
from ftd_pipeline.errors import FtdError

SIZE = (84, 84)


def mean_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean())


def write_video(path_stem, colours_bgr, size=(24, 32)):
    """Write one solid-colour frame per entry; mp4v .mp4, or MJPG .avi where mp4v cannot write."""
    h, w = size
    for suffix, fourcc in ((".mp4", "mp4v"), (".avi", "MJPG")):
        path = path_stem.with_suffix(suffix)
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10, (w, h))
        if writer.isOpened():
            for colour in colours_bgr:
                writer.write(np.full((h, w, 3), colour, np.uint8))
            writer.release()
            return path
        writer.release()
        path.unlink(missing_ok=True)
    pytest.skip("OpenCV here can write neither mp4v nor MJPG video")


# ----------------------------------------------------------------------------- procedural


def test_procedural_is_deterministic_across_instances():
    a, b = ProceduralBackgrounds(seed=0), ProceduralBackgrounds(seed=0)
    for clip_id in (0, 37, 99):
        ca, cb = a.clip(clip_id, SIZE), b.clip(clip_id, SIZE)
        for t in (0, 1, 123, 499):
            assert np.array_equal(ca.frame(t), cb.frame(t))


def test_procedural_is_byte_identical_in_a_fresh_process_and_never_downloads():
    frames = [ProceduralBackgrounds(seed=3).clip(i, SIZE).frame(i * 7) for i in (5, 42, 81)]
    expected = hashlib.sha256(b"".join(f.tobytes() for f in frames)).hexdigest()
    code = (
        "import hashlib, sys\n"
        "from ftd_pipeline.envs.backgrounds import ProceduralBackgrounds\n"
        "fs = [ProceduralBackgrounds(seed=3).clip(i, (84, 84)).frame(i * 7) for i in (5, 42, 81)]\n"
        "print(hashlib.sha256(b''.join(f.tobytes() for f in fs)).hexdigest())\n"
        # Reading the bundled files directly means neither skimage's fetchers nor pooch load.
        "print('pooch' in sys.modules, 'skimage.data' in sys.modules)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    out = run.stdout.split()
    assert out == [expected, "False", "False"]


def test_procedural_seeds_and_clips_differ():
    s0, s1 = ProceduralBackgrounds(seed=0), ProceduralBackgrounds(seed=1)
    assert mean_abs_diff(s0.clip(4, SIZE).frame(10), s1.clip(4, SIZE).frame(10)) > 10
    assert mean_abs_diff(s0.clip(4, SIZE).frame(10), s0.clip(5, SIZE).frame(10)) > 10


def test_procedural_splits_are_80_20_and_disjoint():
    src = ProceduralBackgrounds()
    train, test = src.clip_ids("train"), src.clip_ids("test")
    assert train == list(range(80)) and test == list(range(80, 100))
    assert not set(train) & set(test)
    small = ProceduralBackgrounds(num_clips=10, num_train=7)
    assert (len(small.clip_ids("train")), len(small.clip_ids("test"))) == (7, 3)


@pytest.mark.parametrize("size", [(84, 84), (64, 96), (7, 5)])
def test_procedural_frames_are_uint8_rgb_at_requested_size(size):
    frame = ProceduralBackgrounds().clip(11, size).frame(0)
    assert frame.dtype == np.uint8 and frame.shape == (*size, 3)


def test_procedural_frames_move_smoothly():
    src = ProceduralBackgrounds()
    for clip_id in range(0, 100, 10):
        clip = src.clip(clip_id, SIZE)
        frames = [clip.frame(t) for t in range(30)]
        steps = [mean_abs_diff(frames[t], frames[t + 1]) for t in range(29)]
        assert min(steps) >= 0 and np.mean(steps) > 0.5, "no motion between consecutive frames"
        # Smooth: one step changes far less than half a clip of motion does.
        assert np.mean(steps) < 30
        assert np.mean(steps) < 0.6 * mean_abs_diff(clip.frame(0), clip.frame(250))


def test_procedural_frames_are_colourful_and_textured():
    grey_images = {name for name, _, grey in available_images() if grey}
    src = ProceduralBackgrounds()
    clips = [src.clip(i, SIZE) for i in range(20)]
    frames = np.stack([c.frame(3) for c in clips]).astype(np.int16)
    r, g, b = frames[..., 0], frames[..., 1], frames[..., 2]
    colourfulness = (np.abs(r - g) + np.abs(g - b)).mean(axis=(1, 2))
    on_grey = [c.image_name in grey_images for c in clips]
    assert any(on_grey) and not all(on_grey)
    assert np.median(colourfulness[on_grey]) > 30  # grey photos get tinted, not left grey
    assert frames.std(axis=(1, 2)).mean(axis=-1).min() > 10  # no flat frames
    assert len({c.image_name for c in clips}) >= 8  # varied photos


def test_procedural_time_wraps_modulo_num_frames():
    clip = ProceduralBackgrounds(num_frames=20).clip(2, SIZE)
    assert clip.num_frames == 20
    assert np.array_equal(clip.frame(3), clip.frame(23))
    assert np.array_equal(clip.frame(-1), clip.frame(19))
    assert not np.array_equal(clip.frame(3), clip.frame(4))


def test_procedural_rejects_bad_input():
    src = ProceduralBackgrounds()
    with pytest.raises(FtdError, match="split"):
        src.clip_ids("validation")
    with pytest.raises(FtdError, match="out of range"):
        src.clip(100, SIZE)
    with pytest.raises(FtdError, match="too few clips"):
        ProceduralBackgrounds(num_clips=5, num_train=5).clip_ids("test")


# ----------------------------------------------------------------------------- folder


def test_folder_of_videos_loads_in_natural_order(tmp_path):
    # Name order would be video1, video10, video2; natural order is video1, video2, video10.
    red, green, blue = (0, 0, 255), (0, 255, 0), (255, 0, 0)  # BGR
    write_video(tmp_path / "video10", [blue] * 5)
    write_video(tmp_path / "video2", [green] * 3)
    write_video(tmp_path / "video1", [red] * 4)
    (tmp_path / "notes.txt").write_text("not a video")
    src = FolderBackgrounds(tmp_path)
    assert src.name == str(tmp_path.resolve())
    assert [p.stem for p in src.paths] == ["video1", "video2", "video10"]
    assert src.clip_ids("train") == [0, 1] and src.clip_ids("test") == [2]  # round(0.8 * 3) = 2

    counts, dominant = [], []
    for clip_id in range(3):
        clip = src.clip(clip_id, (16, 20))
        frame = clip.frame(0)
        assert frame.dtype == np.uint8 and frame.shape == (16, 20, 3)
        counts.append(clip.num_frames)
        dominant.append(int(frame.reshape(-1, 3).mean(axis=0).argmax()))
        assert np.array_equal(clip.frame(clip.num_frames + 1), clip.frame(1))
    assert counts == [4, 3, 5]
    assert dominant == [0, 1, 2]  # red, green, blue in RGB order: BGR was converted


def test_folder_frame_is_a_copy(tmp_path):
    write_video(tmp_path / "video0", [(10, 20, 30)] * 2)
    clip = FolderBackgrounds(tmp_path).clip(0, (8, 8))
    clip.frame(0)[:] = 0
    assert clip.frame(0).max() > 0


def test_davis_style_frame_folders(tmp_path):
    for name, n in (("dog", 3), ("bear", 2)):
        seq = tmp_path / "JPEGImages" / "480p" / name
        seq.mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(seq / f"{i:05d}.jpg"), np.full((48, 64, 3), 40 * i, np.uint8))
        # DAVIS ships segmentation masks next to the frames; they must not become clips.
        masks = tmp_path / "Annotations" / "480p" / name
        masks.mkdir(parents=True)
        cv2.imwrite(str(masks / "00000.png"), np.zeros((48, 64), np.uint8))
    src = FolderBackgrounds(tmp_path, train_fraction=0.5)
    assert [p.name for p in src.paths] == ["bear", "dog"]
    assert src.clip_ids("train") == [0] and src.clip_ids("test") == [1]
    dog = src.clip(1, SIZE)
    assert dog.num_frames == 3 and dog.frame(0).shape == (84, 84, 3)
    assert dog.frame(0).mean() < dog.frame(2).mean()  # frames in file order


def test_single_clip_folder_has_no_test_split(tmp_path):
    write_video(tmp_path / "video0", [(0, 0, 0)] * 2)
    src = FolderBackgrounds(tmp_path)
    assert src.clip_ids("train") == [0]
    with pytest.raises(FtdError, match="too few clips for a test split"):
        src.clip_ids("test")


def test_folder_errors(tmp_path):
    def error(fn):
        with pytest.raises(FtdError) as info:
            fn()
        message = str(info.value)
        assert "\n" not in message
        return message

    assert "does not exist" in error(lambda: FolderBackgrounds(tmp_path / "missing"))
    (tmp_path / "file.mp4").write_bytes(b"")
    assert "not a directory" in error(lambda: FolderBackgrounds(tmp_path / "file.mp4"))
    empty = tmp_path / "empty"
    (empty / "sub").mkdir(parents=True)
    (empty / "readme.txt").write_text("nothing here")
    assert "no video files" in error(lambda: FolderBackgrounds(empty))

    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "video0.mp4").write_bytes(np.random.default_rng(0).bytes(4096))
    src = FolderBackgrounds(corrupt)
    assert "video0.mp4" in error(lambda: src.clip(0, SIZE))
    assert "split" in error(lambda: src.clip_ids("val"))
    assert "train_fraction" in error(lambda: FolderBackgrounds(corrupt, train_fraction=0))


def test_make_background_source(tmp_path):
    proc = make_background_source("procedural", seed=5)
    assert isinstance(proc, ProceduralBackgrounds) and proc.seed == 5 and proc.name == "procedural"
    write_video(tmp_path / "video0", [(0, 0, 0)] * 2)
    folder = make_background_source(str(tmp_path))
    assert isinstance(folder, FolderBackgrounds) and folder.clip_ids(SPLITS[0]) == [0]
    with pytest.raises(FtdError, match="does not exist"):
        make_background_source(str(tmp_path / "nope"))
