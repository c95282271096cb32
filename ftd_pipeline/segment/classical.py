"""`felzenszwalb`: scikit-image's graph segmentation, a weight-free "segment everything"."""

from __future__ import annotations

import numpy as np

from ftd_pipeline.segment.base import Segments


class FelzenszwalbSegmenter:
    """Partitions the frame into regions; each region is one mask (score and stability 1).

    The defaults are tuned for 84x84 DMC frames with video backgrounds (a grid over scale,
    sigma and min_size on walker, cheetah and finger train-clip frames, scored by segmenter
    success): about 30 regions; scikit-image's example values (scale 100, sigma 0.5) cut the
    textured backgrounds into so many agent-sized pieces that they crowd out the agent.
    """

    name = "felzenszwalb"

    def __init__(self, scale: float = 500.0, sigma: float = 0.3, min_size: int = 10):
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
