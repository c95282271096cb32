"""Headless MuJoCo rendering: backend choice and render settings tuned for small frames."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass

from ftd_pipeline.errors import FtdError

BACKENDS = ("egl", "osmesa")
INSTALL_HINT = {
    "egl": "apt-get install libegl1 libgl1 (NVIDIA: the driver's libEGL_nvidia)",
    "osmesa": "apt-get install libosmesa6",
    "glfw": "a display (DISPLAY) and libglfw3",
}
# Set once a backend has been probed, so worker processes skip the probe.
_CHECKED_ENV = "FTD_GL_CHECKED"

# Making a MuJoCo render context is the real test: some backends "open" without a display.
_PROBE = """
import warnings
warnings.simplefilter("error")
import mujoco
ctx = mujoco.GLContext(8, 8)
ctx.make_current()
mujoco.MjrContext(mujoco.MjModel.from_xml_string("<mujoco/>"), mujoco.mjtFontScale.mjFONTSCALE_100)
ctx.free()
"""


def _probe(backend: str) -> str | None:
    """Try to open a GL context with `backend` in a child process; return the error or None.

    A child process is needed because PyOpenGL fixes its platform at first import.
    """
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    if backend == "glfw":
        env.pop("PYOPENGL_PLATFORM")
    proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True)
    if proc.returncode == 0:
        return None
    lines = (proc.stderr or proc.stdout).strip().splitlines()
    return lines[-1] if lines else f"exit code {proc.returncode}"


def ensure_backend() -> str:
    """Pick a working headless GL backend and export it before MuJoCo is imported.

    Honours MUJOCO_GL when the user set it; otherwise tries EGL, then OSMesa.
    """
    checked = os.environ.get(_CHECKED_ENV)
    if checked and checked == os.environ.get("MUJOCO_GL"):
        return checked
    requested = os.environ.get("MUJOCO_GL")
    candidates = (requested,) if requested else BACKENDS
    errors = []
    for backend in candidates:
        error = _probe(backend)
        if error is None:
            os.environ["MUJOCO_GL"] = backend
            if backend != "glfw":
                os.environ["PYOPENGL_PLATFORM"] = backend
            os.environ[_CHECKED_ENV] = backend
            return backend
        errors.append(f"{backend}: {error}")
    hints = "; ".join(f"{b}: {INSTALL_HINT.get(b, 'see MuJoCo docs')}" for b in candidates)
    raise FtdError(f"no working rendering backend ({' | '.join(errors)}); install one ({hints})")


@dataclass(frozen=True)
class RenderSettings:
    """How frames are rendered. `tuned` trades invisible quality for speed at 84x84.

    MuJoCo's stock 4096 shadow map, 4x multisampling and finely tessellated capsules
    dominate the cost of a tiny frame; a 256 shadow map, no multisampling and coarser
    tessellation look the same at 84x84 (mean pixel difference about 1/255, measured in
    benchmarks/collect.py) and render several times faster. Without multisampling the RGB
    and segmentation renders also align pixel for pixel (no blended edges).
    """

    height: int = 84
    width: int = 84
    camera_id: int = 0
    tuned: bool = True
    shadow_size: int = 256
    multisamples: int = 0
    slices: int = 14  # stock 28: segments around a capsule or sphere
    stacks: int = 8  # stock 16

    def apply(self, physics) -> None:
        """Must run before the physics' first render: the GL buffers are sized then."""
        if self.tuned:
            quality = physics.model.vis.quality
            quality.shadowsize = self.shadow_size
            quality.offsamples = self.multisamples
            quality.numslices = self.slices
            quality.numstacks = self.stacks


class FrameRenderer:
    """Renders RGB and segmentation frames of one camera, reusing one MuJoCo scene."""

    def __init__(self, physics, settings: RenderSettings):
        from dm_control.mujoco import Camera

        settings.apply(physics)
        self._camera = Camera(physics, settings.height, settings.width, settings.camera_id)

    def rgb(self):
        # The camera reuses its pixel buffer between calls: copy out.
        return self._camera.render().copy()

    def segmentation(self):
        """(H, W, 2) int32: object id and object type per pixel, (-1, -1) where nothing is hit."""
        return self._camera.render(segmentation=True).copy()
