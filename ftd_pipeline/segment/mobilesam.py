"""`mobilesam`: MobileSAM (TinyViT, "vit_t") in automatic "segment everything" mode, as in FTD.

At the default settings a frame goes through `mobile_sam.SamAutomaticMaskGenerator` unchanged,
with the paper's values (points_per_side 8, pred_iou_thresh 0.5, stability_score_thresh 0.5,
box_nms_thresh 0.7). The speed levers:

* `batch_size` > 1: the frames of a batch go through the TinyViT encoder in one forward pass;
  each frame's point prompts are then decoded exactly as the generator does.
* `image_size` < 1024: the same weights at a smaller encoder input. Nothing in the state dict
  depends on it (TinyViT's attention biases are per 7x7/14x14 window, the prompt encoder's
  Fourier features are per frequency). It is the big lever: SAM's decoder copies the whole
  (image_size/16)^2-token embedding for every point prompt, and that decoder, not the
  encoder, is ~80% of a frame at 1024 (64 prompts x 4096 tokens).
* `points_per_side`: the prompt grid; `half`: float16 autocast, CUDA only.
"""

from __future__ import annotations

import contextlib
import math
import os
import pickle
import re
import warnings
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import torch

from ftd_pipeline.devices import check_device
from ftd_pipeline.errors import FtdError
from ftd_pipeline.segment.base import Segments, file_sha256

with warnings.catch_warnings():
    # timm warns about mobile_sam's old import paths and its re-registered TinyViT names.
    warnings.simplefilter("ignore")
    from mobile_sam import SamAutomaticMaskGenerator, SamPredictor
    from mobile_sam.build_sam import build_sam_vit_t
    from mobile_sam.modeling import MaskDecoder, PromptEncoder, Sam, TinyViT, TwoWayTransformer

CHECKPOINT_ENV = "FTD_MOBILESAM_CHECKPOINT"
NO_CHECKPOINT = (
    f"no MobileSAM checkpoint: pass --checkpoint path/to/mobile_sam.pt or set {CHECKPOINT_ENV} "
    "(the weights are weights/mobile_sam.pt in the MobileSAM repository)"
)
# TinyViT's four stride-2 convs round odd sides up while its blocks assume side // 2**k, so
# the side must be a multiple of 16 (else an assertion fails inside TinyViT). Below 64 the
# embedding is under 4x4: it runs, but the masks are mush.
SIZE_STEP, MIN_IMAGE_SIZE = 16, 64

# build_sam_vit_t's TinyViT, minus img_size.
_TINYVIT = dict(in_chans=3, num_classes=1000, embed_dims=[64, 128, 160, 320], depths=[2, 2, 6, 2],
                num_heads=[2, 4, 5, 10], window_sizes=[7, 7, 14, 7], mlp_ratio=4.0, drop_rate=0.0,
                drop_path_rate=0.0, use_checkpoint=False, mbconv_expand_ratio=4.0, local_conv_size=3,
                layer_lr_decay=0.8)


class _AnySizeTinyViT(TinyViT):
    """TinyViT whose forward does not assume a 1024 input (the original reshapes to 64x64)."""

    def forward_features(self, x):
        x = self.patch_embed(x)
        for layer in self.layers:
            x = layer(x)
        side = self.img_size // SIZE_STEP
        return self.neck(x.view(len(x), side, side, -1).permute(0, 3, 1, 2))


def _build_vit_t(image_size: int) -> Sam:
    """MobileSAM's own vit_t at 1024; the same modules at another encoder input size."""
    if image_size == 1024:
        return build_sam_vit_t()
    side = image_size // SIZE_STEP
    return Sam(
        image_encoder=_AnySizeTinyViT(img_size=image_size, **_TINYVIT),
        prompt_encoder=PromptEncoder(embed_dim=256, image_embedding_size=(side, side),
                                     input_image_size=(image_size, image_size), mask_in_chans=16),
        mask_decoder=MaskDecoder(num_multimask_outputs=3, transformer_dim=256, iou_head_depth=3,
                                 iou_head_hidden_dim=256,
                                 transformer=TwoWayTransformer(depth=2, embedding_dim=256, mlp_dim=2048, num_heads=8)),
        pixel_mean=[123.675, 116.28, 103.53],
        pixel_std=[58.395, 57.12, 57.375],
    )


def check_image_size(image_size) -> int:
    if isinstance(image_size, bool) or not isinstance(image_size, (int, np.integer)) \
            or image_size < MIN_IMAGE_SIZE or image_size % SIZE_STEP:
        raise FtdError(f"MobileSAM image size must be a multiple of {SIZE_STEP} and at least "
                       f"{MIN_IMAGE_SIZE} (got {image_size!r}); the paper uses 1024")
    return int(image_size)


def resolve_checkpoint(checkpoint: str | Path | None) -> Path:
    """The checkpoint argument, else $FTD_MOBILESAM_CHECKPOINT; it must be an existing file."""
    checkpoint = checkpoint or os.environ.get(CHECKPOINT_ENV) or None
    if checkpoint is None:
        raise FtdError(NO_CHECKPOINT)
    path = Path(checkpoint).expanduser()
    if not path.exists():
        raise FtdError(f"MobileSAM checkpoint not found: {path}")
    if not path.is_file():
        raise FtdError(f"MobileSAM checkpoint is not a file: {path}")
    return path


def _first_line(exc: BaseException, limit: int = 120) -> str:
    line = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip().split("\n")[0]
    line = line if len(line) <= limit else line[: limit - 3] + "..."
    return f"{type(exc).__name__}: {line}" if line else type(exc).__name__


def _read_state_dict(path: Path) -> dict:
    try:
        # weights_only: a checkpoint is data; never run code from its pickle.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # e.g. about a pickle protocol; the error says enough
            state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights only load failed" not in str(exc).lower():
            raise FtdError(f"cannot read MobileSAM checkpoint {path}: not a PyTorch weights file "
                           f"({_first_line(exc)})") from None
        raise FtdError(f"MobileSAM checkpoint {path} is not a plain state dict: it holds Python objects that a safe "
                       "torch.load(weights_only=True) refuses (save model.state_dict() instead)") from None
    except OSError as exc:  # e.g. no permission to read it
        raise FtdError(f"cannot read MobileSAM checkpoint {path}: {_first_line(exc)}") from None
    except Exception as exc:  # torch raises a different type for each way a file can be broken
        with open(path, "rb") as f:  # torch.save writes a zip archive
            zipped = f.read(4) == b"PK\x03\x04"
        what = "a damaged or truncated PyTorch file" if zipped else "not a PyTorch weights file"
        raise FtdError(f"cannot read MobileSAM checkpoint {path}: {what} ({_first_line(exc)})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise FtdError(f"MobileSAM checkpoint {path} holds a {type(state).__name__}, not a state dict of tensors")
    return state


def _check_layout(state: dict, expected: dict, path: Path) -> None:
    """One line on the first way `state` differs from vit_t: missing/unexpected keys, then shapes."""
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"{len(missing)} of its {len(expected)} keys missing (first {missing[0]!r})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys (first {unexpected[0]!r})")
        hint = "; this looks like a SAM ViT-B/L/H checkpoint" if any(".blocks." in k for k in unexpected) \
            and any(k.startswith("image_encoder.pos_embed") for k in unexpected) else ""
        raise FtdError(f"{path} is not a MobileSAM vit_t checkpoint: {' and '.join(parts)}{hint}")
    for key, want in expected.items():
        if state[key].shape != want.shape:
            raise FtdError(f"{path} is not a MobileSAM vit_t checkpoint: {key} has shape "
                           f"{tuple(state[key].shape)}, vit_t has {tuple(want.shape)}")


def load_mobilesam(checkpoint: str | Path | None, device: str = "cpu", image_size: int = 1024) -> torch.nn.Module:
    """MobileSAM vit_t with the checkpoint's weights, in eval mode on `device`.

    The state dict is the one for a 1024 input at any image_size: no weight surgery is needed.
    """
    dev = check_device(device)
    image_size = check_image_size(image_size)
    path = resolve_checkpoint(checkpoint)
    state = _read_state_dict(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # timm's deprecation warnings while TinyViT builds
        model = _build_vit_t(image_size)
    _check_layout(state, model.state_dict(), path)
    model.load_state_dict(state)
    # eval() after loading, always: TinyViT caches attention_biases[:, idxs] as the buffer `ab`
    # when it is switched to eval (build_sam_vit_t does so before it loads), so without it the
    # encoder would run with the biases of the random initialisation.
    return model.to(dev).eval()


class _EmbeddingPredictor(SamPredictor):
    """SamPredictor that can take the next image's embedding from a batched encoder pass.

    With no embedding handed over, set_image is SamPredictor's own (the reference path). The
    generator calls set_image once per generate() (one crop: the whole frame).
    """

    pending: torch.Tensor | None = None

    def set_image(self, image: np.ndarray, image_format: str = "RGB") -> None:
        if self.pending is None:
            return super().set_image(image, image_format)
        self.reset_image()
        self.original_size = image.shape[:2]
        self.input_size = self.transform.get_preprocess_shape(*image.shape[:2], self.transform.target_length)
        self.features, self.pending = self.pending, None
        self.is_image_set = True

    def predict_torch(self, *args, **kwargs):
        # Under half's autocast the decoder returns float16: hand the generator's filters, NMS
        # and numpy conversion float32 as usual (a no-op, no copy, when already float32).
        return tuple(t.float() for t in super().predict_torch(*args, **kwargs))


class MobileSamSegmenter:
    """FTD's segmenter: MobileSAM's automatic mask generator on each frame."""

    name = "mobilesam"

    def __init__(self, checkpoint=None, device: str = "cpu", image_size: int = 1024, points_per_side: int = 8,
                 pred_iou_thresh: float = 0.5, stability_score_thresh: float = 0.5, box_nms_thresh: float = 0.7,
                 half: bool = False, batch_size: int = 1):
        dev = check_device(device)
        if half and dev.type != "cuda":
            raise FtdError("--half needs a CUDA device (float16 on the CPU is slower, not faster)")
        if not isinstance(points_per_side, (int, np.integer)) or points_per_side < 1:
            raise FtdError(f"points_per_side must be a positive integer (got {points_per_side!r})")
        if not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
            raise FtdError(f"batch size must be a positive integer (got {batch_size!r})")
        for what, value in (("pred_iou_thresh", pred_iou_thresh), ("stability_score_thresh", stability_score_thresh),
                            ("box_nms_thresh", box_nms_thresh)):
            if not 0.0 <= value <= 1.0:
                raise FtdError(f"{what} must be within [0, 1] (got {value})")
        self.checkpoint = resolve_checkpoint(checkpoint)
        self.device, self.half, self.batch_size = dev, bool(half), int(batch_size)
        self.model = load_mobilesam(self.checkpoint, device, image_size)
        self.checkpoint_sha256 = file_sha256(self.checkpoint)
        self.params = dict(image_size=int(image_size), points_per_side=int(points_per_side),
                           pred_iou_thresh=float(pred_iou_thresh), stability_score_thresh=float(stability_score_thresh),
                           box_nms_thresh=float(box_nms_thresh))
        self.generator = SamAutomaticMaskGenerator(
            self.model, points_per_side=int(points_per_side), pred_iou_thresh=float(pred_iou_thresh),
            stability_score_thresh=float(stability_score_thresh), box_nms_thresh=float(box_nms_thresh))
        self.generator.predictor = _EmbeddingPredictor(self.model)

    def fingerprint(self) -> dict:
        # device and batch_size are left out: they change float rounding, not the masks.
        return {"backend": self.name, "model": "vit_t", "checkpoint_sha256": self.checkpoint_sha256,
                **self.params, "half": self.half, "mobile_sam": _mobile_sam_version()}

    def _autocast(self):
        return torch.autocast("cuda", dtype=torch.float16) if self.half else contextlib.nullcontext()

    def _encode(self, frames: np.ndarray) -> torch.Tensor:
        """Image embeddings of a batch of frames, preprocessed exactly as SamPredictor.set_image."""
        transform = self.generator.predictor.transform
        images = [torch.as_tensor(transform.apply_image(f), device=self.device).permute(2, 0, 1) for f in frames]
        return self.model.image_encoder(self.model.preprocess(torch.stack(images)))

    def segment(self, frames: np.ndarray) -> list[Segments]:
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise FtdError(f"MobileSAM expects (B, H, W, 3) uint8 RGB frames, got {frames.dtype} {frames.shape}")
        out = []
        with torch.inference_mode(), self._autocast():
            for start in range(0, len(frames), self.batch_size):
                batch = frames[start : start + self.batch_size]
                embeddings = self._encode(batch) if self.batch_size > 1 else None
                for i, frame in enumerate(batch):
                    if embeddings is not None:
                        self.generator.predictor.pending = embeddings[i : i + 1]
                    out.append(_to_segments(self.generator.generate(frame), frame.shape[:2]))
        return out


def _mobile_sam_version() -> str:
    try:
        return version("mobilesam-mirror")
    except PackageNotFoundError:  # mobile_sam installed some other way
        return "unknown"


def _to_segments(records: list[dict], size: tuple[int, int]) -> Segments:
    """The generator's records, in its order, as one Segments."""
    if not records:
        empty = np.zeros(0, np.float32)
        return Segments(np.zeros((0, *size), bool), empty, empty)
    return Segments(np.stack([r["segmentation"] for r in records]),
                    np.array([r["predicted_iou"] for r in records], np.float32),
                    np.array([r["stability_score"] for r in records], np.float32))


# ----------------------------------------------------------------------------- random weights


def make_random_checkpoint(path: str | Path, seed: int = 0, *, structured: bool = True) -> Path:
    """A state dict with the real vit_t layout and random weights, for tests and benchmarks.

    Plain random weights (structured=False) give speckled logits near 0 all over the frame: at
    the paper's thresholds the generator keeps no mask (at lower ones, one full-frame mask
    survives NMS). With structured=True (the default) the encoder stays random, but a few
    decoder layers are set by hand (see `_structure_decoder`) so that each point prompt yields
    three nested blobs around the point, whose outlines follow the random encoder's features
    of the frame: ~110 masks per 84x84 frame pass the paper's thresholds (the smallest blob
    of each point fails pred_iou_thresh), and they move when the frame changes.
    """
    torch.manual_seed(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = build_sam_vit_t()
    with torch.no_grad():
        for module in model.image_encoder.modules():  # random, not zero, attention biases
            if hasattr(module, "attention_biases"):
                module.attention_biases.normal_(0.0, 0.5)
        if structured:
            _structure_decoder(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), path)
    return path


def _structure_decoder(model: Sam, gamma: float = 30.0, beta: float = 2.2, sharpness: float = 20.0,
                       levels=(0.4, 0.55, 0.7), content: float = 0.5, anchor: float = 40.0) -> None:
    """Hand-set decoder weights so a point prompt p gives masks {x : kernel(x, p) > level}.

    The one place where a pixel's features meet the prompt's position is layer 0's
    image-to-token attention: pixel x (image feature + Fourier PE(x)) attends to the point
    token (its PE(p)). With q/k projections that keep 64 PE frequencies, head h's logit for
    the point token is ~ sum of cos(freq . (x - p)) over its 8 frequencies, a peaked kernel
    (frequencies ~ N(0, 0.8^2), deterministic); the other tokens carry no PE there and get
    logit 0. Only the point token's value is non-zero (~gamma, on channel 0), so image channel
    0 becomes ~gamma * attention(x -> p). The upscaling passes that channel through (plus a
    constant), and mask token i's hypernetwork output is a fixed vector, so its logits are
    `sharpness * (channel 0 - level_i)`: three nested blobs. The random image features leak
    into the attention logits (weight `content`) and bend the outlines with the frame.
    Every other decoder path that could disturb this is zeroed or made the identity. Besides
    the decoder this sets the prompt encoder's embeddings and the encoder neck's last norm.
    """
    pe, dec = model.prompt_encoder, model.mask_decoder
    d, nf = 256, 64
    sel = torch.cat([torch.arange(nf), 128 + torch.arange(nf)])  # sin/cos dims of the kernel's frequencies
    free = torch.cat([torch.arange(nf, 128), 128 + torch.arange(nf, 128)])
    k = torch.arange(nf, dtype=torch.float64)
    radius = 0.8 * torch.sqrt(-2 * torch.log(1 - (k + 0.5) / nf))  # Rayleigh quantiles
    angle = k * math.pi * (3 - math.sqrt(5))  # golden-angle spiral
    pe.pe_layer.positional_encoding_gaussian_matrix[:, :nf] = torch.stack(
        [radius * torch.cos(angle), radius * torch.sin(angle)]).float()

    # Token contents: the foreground-point embedding e1 = +-1 on the free dims; the other tokens
    # zero on the kernel dims, zero-mean and orthogonal to e1 within each attention head.
    e1 = torch.zeros(d)
    e1[free] = 1.0 - 2.0 * (torch.arange(len(free)) % 2)
    pe.point_embeddings[1].weight[0] = e1
    for w in (dec.iou_token.weight, dec.mask_tokens.weight, pe.not_a_point_embed.weight):
        w[:, sel] = 0
        w[:, free] -= w[:, free].mean(dim=1, keepdim=True)
        for head in (2, 3, 6, 7):  # the heads of 32 dims that cover `free`
            part = slice(32 * head, 32 * head + 32)
            w[:, part] -= (w[:, part] @ e1[part] / 32)[:, None] * e1[part]
    pe.no_mask_embed.weight.zero_()
    neck_norm = model.image_encoder.neck[3]
    neck_norm.weight.fill_(content)
    neck_norm.bias.zero_()
    neck_norm.weight[0] = 0  # channel 0 will carry the kernel alone

    first = dec.transformer.layers[0]
    # Layer 0's token self-attention has no residual: make it ~identity (each token attends to
    # itself), passing only the free dims so no PE leaks into the tokens' contents.
    sa = first.self_attn
    for proj, scale in ((sa.q_proj, 1.5), (sa.k_proj, 1.5), (sa.v_proj, 1.0), (sa.out_proj, 1.0)):
        proj.weight.copy_(scale * torch.eye(d))
        proj.bias.zero_()
    sa.v_proj.weight[sel] = 0
    for lin in (first.cross_attn_token_to_image.out_proj, first.mlp.lin2,
                dec.transformer.layers[1].cross_attn_image_to_token.out_proj):
        lin.weight.zero_()
        lin.bias.zero_()
    attn = first.cross_attn_image_to_token  # 8 heads of 16 dims, 8 frequencies (sin, cos) each
    for proj in (attn.q_proj, attn.k_proj, attn.v_proj, attn.out_proj):
        proj.weight.zero_()
        proj.bias.zero_()
    f = torch.arange(nf)
    for proj in (attn.q_proj, attn.k_proj):
        proj.weight[2 * f, f] = beta
        proj.weight[2 * f + 1, 128 + f] = beta
    attn.v_proj.weight[16 * torch.arange(8)] = gamma * e1 / d
    attn.out_proj.weight[0, 16 * torch.arange(8)] = 1 / 8
    # Two large constant channels keep the LayerNorms that follow (close to) linear in channel 0.
    attn.out_proj.bias[1], attn.out_proj.bias[2] = anchor, -anchor
    norm_std = math.sqrt((2 * anchor**2 + content**2 * (d - 1)) / d)

    up = dec.output_upscaling  # ConvT, LayerNorm2d, GELU, ConvT, GELU: pass channel 0 through
    for conv in (up[0], up[3]):
        conv.weight.zero_()
        conv.bias.zero_()
        conv.weight[0, 0] = 1
    up[0].bias[1], up[0].bias[2] = 8.0, -8.0
    up[1].weight.fill_(1)
    up[1].bias.zero_()
    up[1].bias[0] = 3.0  # where GELU is ~ the identity
    up[3].bias[1] = 1.0  # a constant channel: GELU(1)
    gelu = torch.nn.functional.gelu
    for i, mlp in enumerate(dec.output_hypernetworks_mlps):
        src = gamma / math.sqrt(2) * levels[max(i - 1, 0)] / norm_std  # channel 0 at that attention level
        at_level = gelu(gelu(torch.tensor(3 + src / math.sqrt(2 + src**2 / 64)))).item()
        last = mlp.layers[-1]
        last.weight.zero_()
        last.bias.zero_()
        last.bias[0], last.bias[1] = sharpness, -sharpness * at_level / gelu(torch.tensor(1.0)).item()
    iou = dec.iou_prediction_head.layers[-1]
    iou.weight.mul_(0.1)  # predicted IoU ~ constant per output; the smallest blob fails 0.5
    iou.bias.copy_(torch.tensor([0.9, 0.9, 0.75, 0.45]))
