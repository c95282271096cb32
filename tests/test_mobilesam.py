"""MobileSAM backend: loading, equality with mobile_sam's own generator, levers, bad checkpoints.

No real weights can be downloaded here: the checkpoint is `make_random_checkpoint`'s (the real
vit_t layout, random encoder, hand-structured decoder that keeps ~100 masks per frame).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ftd_pipeline.errors import FtdError
from ftd_pipeline.segment.base import fingerprint_id
from ftd_pipeline.segment.mobilesam import (
    CHECKPOINT_ENV,
    MobileSamSegmenter,
    load_mobilesam,
    make_random_checkpoint,
)
from mobile_sam import SamAutomaticMaskGenerator  # noqa: E402  (after the quiet import above)
from mobile_sam.build_sam import build_sam_vit_t  # noqa: E402

PAPER = dict(points_per_side=8, pred_iou_thresh=0.5, stability_score_thresh=0.5, box_nms_thresh=0.7)
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return make_random_checkpoint(tmp_path_factory.mktemp("mobilesam") / "mobile_sam.pt", seed=0)


@pytest.fixture(scope="module")
def frames():
    from ftd_pipeline.envs.backgrounds import ProceduralBackgrounds

    source = ProceduralBackgrounds()
    return np.stack([source.clip(0, (84, 84)).frame(3), source.clip(1, (84, 84)).frame(7)])


@pytest.fixture(scope="module")
def segmenter(checkpoint):
    return MobileSamSegmenter(checkpoint)


@pytest.fixture(scope="module")
def default_segments(segmenter, frames):
    """The default settings on the first frame (~8 s on 2 CPU cores), shared by the tests."""
    return segmenter.segment(frames[:1])[0]


def assert_same(a, b, exact=True):
    assert len(a) == len(b)
    assert np.array_equal(a.masks, b.masks)
    if exact:
        assert np.array_equal(a.scores, b.scores) and np.array_equal(a.stability, b.stability)
    else:
        np.testing.assert_allclose(a.scores, b.scores, atol=1e-5)
        np.testing.assert_allclose(a.stability, b.stability, atol=1e-5)


def test_random_checkpoint_loads_and_segments(checkpoint, default_segments):
    model = load_mobilesam(checkpoint)
    assert not model.training and model.image_encoder.img_size == 1024
    # eval() after loading: the cached per-window biases are the checkpoint's (random, non-zero) ones.
    for module in model.image_encoder.modules():
        if hasattr(module, "attention_biases"):
            assert torch.equal(module.ab, module.attention_biases[:, module.attention_bias_idxs])
            assert module.attention_biases.abs().sum() > 0
    seg = default_segments
    assert len(seg) > 10 and seg.masks.shape[1:] == (84, 84) and seg.masks.dtype == bool
    assert seg.scores.dtype == np.float32 and (seg.scores > 0.5).all()
    assert (seg.stability >= 0.5).all() and (seg.stability <= 1).all()
    assert (seg.areas > 0).all() and (seg.areas < 84 * 84 / 2).all()  # blobs, not the whole frame


def test_default_equals_mobile_sam_generator(checkpoint, frames, default_segments):
    # The reference exactly as MobileSAM's README builds it, independent of load_mobilesam.
    model = build_sam_vit_t(checkpoint=str(checkpoint)).eval()
    records = SamAutomaticMaskGenerator(model, **PAPER).generate(frames[0])
    assert len(records) > 10
    assert len(default_segments) == len(records)
    for i, record in enumerate(records):
        assert np.array_equal(default_segments.masks[i], record["segmentation"])
        assert default_segments.scores[i] == np.float32(record["predicted_iou"])
        assert default_segments.stability[i] == np.float32(record["stability_score"])


@pytest.mark.parametrize("image_size", [256, pytest.param(1024, marks=pytest.mark.slow)])
def test_batched_encoder_equals_one_frame_at_a_time(checkpoint, frames, image_size):
    one = MobileSamSegmenter(checkpoint, image_size=image_size, batch_size=1).segment(frames)
    batched = MobileSamSegmenter(checkpoint, image_size=image_size, batch_size=2).segment(frames)
    assert len(one) == len(batched) == 2 and all(len(s) > 10 for s in one)
    for a, b in zip(one, batched):
        assert_same(a, b, exact=False)  # CPU kernels give bit-identical embeddings; GPU may not
    # A batch size that does not divide the frames, and an empty call.
    odd = MobileSamSegmenter(checkpoint, image_size=image_size, batch_size=3).segment(frames)
    for a, b in zip(one, odd):
        assert_same(a, b, exact=False)
    assert MobileSamSegmenter(checkpoint, image_size=image_size).segment(frames[:0]) == []


def test_image_size_512_loads_and_runs(checkpoint, frames, default_segments):
    segmenter = MobileSamSegmenter(checkpoint, image_size=512)
    assert segmenter.model.image_encoder.img_size == 512
    assert segmenter.model.prompt_encoder.image_embedding_size == (32, 32)
    seg = segmenter.segment(frames[:1])[0]
    assert len(seg) > 10 and seg.masks.shape[1:] == (84, 84)
    # Same weights at a smaller input: the blobs sit where the 1024 run put them.
    a = default_segments.masks.reshape(len(default_segments), -1).astype(np.float32)
    b = seg.masks.reshape(len(seg), -1).astype(np.float32)
    inter = a @ b.T
    iou = inter / (a.sum(1)[:, None] + b.sum(1)[None] - inter)
    assert iou.max(axis=1).mean() > 0.5


def test_points_per_side_is_passed_through(checkpoint, frames):
    seg = MobileSamSegmenter(checkpoint, image_size=256, points_per_side=2).segment(frames[:1])[0]
    assert 0 < len(seg) <= 2 * 2 * 3


def test_fingerprint(checkpoint, segmenter, tmp_path):
    fp = segmenter.fingerprint()
    assert fp["backend"] == "mobilesam" and fp["image_size"] == 1024 and fp["points_per_side"] == 8
    assert fp["pred_iou_thresh"] == 0.5 and fp["stability_score_thresh"] == 0.5 and fp["box_nms_thresh"] == 0.7
    assert fp["half"] is False and len(fp["checkpoint_sha256"]) == 64
    assert MobileSamSegmenter(checkpoint, batch_size=4).fingerprint() == fp  # same masks
    assert MobileSamSegmenter(checkpoint, image_size=512).fingerprint() != fp
    assert MobileSamSegmenter(checkpoint, points_per_side=4).fingerprint() != fp
    other = make_random_checkpoint(tmp_path / "other.pt", seed=1)
    assert MobileSamSegmenter(other).fingerprint()["checkpoint_sha256"] != fp["checkpoint_sha256"]
    assert fingerprint_id(fp).startswith("mobilesam-")


def test_checkpoint_from_environment(checkpoint, monkeypatch):
    monkeypatch.setenv(CHECKPOINT_ENV, str(checkpoint))
    assert load_mobilesam(None, image_size=256).image_encoder.img_size == 256


def _write(path, data):
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        torch.save(data, path)
    return path


def _bad_state(checkpoint, change):
    state = torch.load(checkpoint, weights_only=True)
    change(state)
    return state


BAD_CHECKPOINTS = {
    "junk bytes": (lambda ck: b"this is not a checkpoint\n" * 40, "not a PyTorch weights file"),
    "empty file": (lambda ck: b"", "not a PyTorch weights file"),
    "truncated": (lambda ck: ck.read_bytes()[: 1 << 20], "a damaged or truncated PyTorch file"),
    "a list": (lambda ck: [torch.zeros(3)], "holds a list, not a state dict"),
    "a pickled module": (lambda ck: torch.nn.Linear(2, 2), "not a plain state dict: it holds Python objects"),
    "missing key": (lambda ck: _bad_state(ck, lambda s: s.pop("mask_decoder.iou_token.weight")),
                    r"1 of its \d+ keys missing \(first 'mask_decoder.iou_token.weight'\)"),
    "wrong shape": (lambda ck: _bad_state(ck, lambda s: s.update({"mask_decoder.iou_token.weight": torch.zeros(1, 128)})),
                    r"mask_decoder.iou_token.weight has shape \(1, 128\), vit_t has \(1, 256\)"),
    "SAM vit_b": (lambda ck: {"image_encoder.pos_embed": torch.zeros(1, 64, 64, 768),
                              "image_encoder.blocks.0.attn.qkv.weight": torch.zeros(2304, 768)},
                  r"keys missing .* 2 unexpected keys .* looks like a SAM ViT-B/L/H checkpoint"),
}


@pytest.mark.parametrize("case", list(BAD_CHECKPOINTS))
def test_bad_checkpoint(checkpoint, tmp_path, case):
    make, message = BAD_CHECKPOINTS[case]
    path = _write(tmp_path / "bad.pt", make(checkpoint))
    with pytest.raises(FtdError, match=message) as info:
        load_mobilesam(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_missing_checkpoint(tmp_path, monkeypatch):
    monkeypatch.delenv(CHECKPOINT_ENV, raising=False)
    with pytest.raises(FtdError, match=r"pass --checkpoint path/to/mobile_sam.pt or set FTD_MOBILESAM_CHECKPOINT.*"
                                         r"weights/mobile_sam.pt in the MobileSAM repository"):
        MobileSamSegmenter()
    with pytest.raises(FtdError, match="checkpoint not found: .*nope.pt"):
        load_mobilesam(tmp_path / "nope.pt")
    monkeypatch.setenv(CHECKPOINT_ENV, str(tmp_path / "from_env.pt"))
    with pytest.raises(FtdError, match="checkpoint not found: .*from_env.pt"):
        load_mobilesam(None)
    with pytest.raises(FtdError, match="is not a file"):
        load_mobilesam(tmp_path)


@pytest.mark.parametrize("options, message", [
    pytest.param(dict(device="cuda"), "no CUDA device is available", marks=no_cuda),
    pytest.param(dict(half=True), "--half needs a CUDA device"),
    pytest.param(dict(device="tpu"), "unknown device 'tpu'"),
    pytest.param(dict(image_size=1000), "multiple of 16"),
    pytest.param(dict(image_size=32), "at least 64"),
    pytest.param(dict(batch_size=0), "batch size must be a positive integer"),
    pytest.param(dict(pred_iou_thresh=1.5), r"pred_iou_thresh must be within \[0, 1\]"),
])
def test_bad_options(checkpoint, options, message):
    with pytest.raises(FtdError, match=message):
        MobileSamSegmenter(checkpoint, **options)


def test_bad_frames(segmenter):
    with pytest.raises(FtdError, match=r"\(B, H, W, 3\) uint8"):
        segmenter.segment(np.zeros((84, 84, 3), np.uint8))
    with pytest.raises(FtdError, match=r"\(B, H, W, 3\) uint8"):
        segmenter.segment(np.zeros((1, 84, 84, 3), np.float32))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="half needs CUDA")
def test_half_on_cuda(checkpoint, frames):
    full = MobileSamSegmenter(checkpoint, device="cuda").segment(frames)
    half = MobileSamSegmenter(checkpoint, device="cuda", half=True).segment(frames)
    for a, b in zip(full, half):
        assert len(b) > 0.8 * len(a)
        x = a.masks.reshape(len(a), -1).astype(np.float32)
        y = b.masks.reshape(len(b), -1).astype(np.float32)
        inter = x @ y.T
        assert (inter / (x.sum(1)[:, None] + y.sum(1)[None] - inter)).max(axis=1).mean() > 0.9
