"""Shared by the benchmarks: describe the machine and write a section of RESULTS.md."""

from __future__ import annotations

import os
import platform
import re
import subprocess
from datetime import date
from importlib import metadata
from pathlib import Path

RESULTS = Path(__file__).with_name("RESULTS.md")


def _cpu() -> str:
    try:
        text = Path("/proc/cpuinfo").read_text()
        return re.search(r"model name\s*:\s*(.*)", text).group(1).strip()
    except (OSError, AttributeError):
        return platform.processor() or "unknown CPU"


def _gl_renderer() -> str:
    import mujoco  # noqa: F401  (backend already chosen)
    from OpenGL import GL

    ctx = mujoco.GLContext(8, 8)
    ctx.make_current()
    try:
        return GL.glGetString(GL.GL_RENDERER).decode()
    finally:
        ctx.free()


def machine() -> str:
    mem_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    versions = ", ".join(f"{p} {metadata.version(p)}" for p in ("mujoco", "dm-control", "lerobot", "torch", "zarr"))
    return (
        f"{_cpu()}, {os.cpu_count()} cores, {mem_gb:.0f} GiB RAM, no GPU; "
        f"GL {os.environ.get('MUJOCO_GL')} ({_gl_renderer()}); Python {platform.python_version()}; {versions}"
    )


def write_section(name: str, body: str) -> None:
    """Replace (or append) the `## name` section of RESULTS.md."""
    text = RESULTS.read_text() if RESULTS.exists() else "# Benchmark results\n\nEach section is written by its benchmark script; numbers compare within one run.\n"
    section = f"## {name}\n\n_{date.today().isoformat()}, {machine()}_\n\n{body.strip()}\n"
    pattern = re.compile(rf"^## {re.escape(name)}\n.*?(?=^## |\Z)", re.S | re.M)
    text = pattern.sub(lambda _: section + "\n", text) if pattern.search(text) else text.rstrip() + "\n\n" + section
    RESULTS.write_text(text)


def git_revision() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "?"
