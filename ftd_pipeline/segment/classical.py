"""`felzenszwalb`: scikit-image's graph segmentation, a weight-free "segment everything"."""

from __future__ import annotations

import numpy as np

from ftd_pipeline.segment.base import Segments


class FelzenszwalbSegmenter:
    """Partitions the frame into regions; each region is one mask (score and stability 1).

    The defaults are tuned for 84x84 DMC frames: about 60 regions, small enough that agent
    limbs come out as their own regions against textured video backgrounds.
    """

    name = "felzenszwalb"

    def __init__(self, scale: float = 100.0, sigma: float = 0.5, min_size: int = 20):
        self.scale, self.sigma, self.min_size = scale, sigma, min_size

    def fingerprint(self) -> dict:
        from importlib.metadata import version

        return {"backend": self.name, "scale": self.scale, "sigma": self.sigma, "min_size": self.min_size,
                "scikit-image": version("scikit-image")}

    def segment(self, frames: np.ndarray) -> list[Segments]:
        from skimage.segmentation import felzenszwalb

        out = []
        for frame in frames:
            labels = felzenszwalb(frame, scale=self.scale, sigma=self.sigma, min_size=self.min_size)
            masks = labels[None] == np.arange(labels.max() + 1)[:, None, None]
            ones = np.ones(len(masks), dtype=np.float32)
            out.append(Segments(masks, ones, ones))
        return out
