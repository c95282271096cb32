"""Which torch device a command may use: one check, one clear error line."""

from __future__ import annotations

from ftd_pipeline.errors import FtdError


def check_device(device: str):
    """The torch.device for `device` ('cpu', 'cuda', 'cuda:1'), or FtdError if it is not there."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise FtdError(f"unknown device {device!r}; use cpu or cuda") from None
    if dev.type not in ("cpu", "cuda"):
        raise FtdError(f"unknown device {device!r}; use cpu or cuda")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise FtdError(f"device {device!r} was asked for, but no CUDA device is available (use --device cpu)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise FtdError(f"device {device!r} does not exist: {torch.cuda.device_count()} CUDA device(s) here")
    return dev
