"""The `ftd` command: parses and validates options, then calls the library."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from ftd_pipeline.errors import FtdError

app = typer.Typer(
    help="Focus-Then-Decide pipeline: collect, segment, pretrain the selector, fine-tune, publish.",
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.command()
def collect(
    ctx: typer.Context,
    task: str = typer.Option("walker_walk", help="Task name (see `ftd tasks`)."),
    episodes: int = typer.Option(10, help="Episodes the dataset should hold."),
    out: Path = typer.Option(Path("data/walker_walk"), help="Dataset folder (LeRobot v3.0)."),
    seed: int = typer.Option(0, help="Same command and seed give identical frames."),
    steps: Optional[int] = typer.Option(None, help="Agent steps per episode (default: the task's full episode)."),
    policy: str = typer.Option("random", help="'random' or a policy checkpoint."),
    split: str = typer.Option("train", help="Background clips: train (80 clips) or test (20 held out)."),
    backgrounds: str = typer.Option("procedural", help="'procedural' or a folder of videos / JPEG frame folders."),
    workers: int = typer.Option(1, help="Parallel episode workers."),
    video: bool = typer.Option(False, "--video", help="Store frames as (lossy) video instead of PNG images."),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted dataset."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing dataset."),
    stock_render: bool = typer.Option(False, "--stock-render", help="MuJoCo's stock render settings (slower)."),
    replace_floor: bool = typer.Option(True, "--replace-floor/--keep-floor", help="Floor pixels take the background too."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    config: Optional[Path] = typer.Option(None, help="stages/collect.yaml with the same options."),
):
    """Roll out a policy in a distracted task into a LeRobot dataset with ground truth."""
    options = {k: v for k, v in locals().items() if k not in ("ctx", "config")}
    from ftd_pipeline.config import merge_options
    from ftd_pipeline.data.collect import CollectConfig, collect as run_collect

    options = merge_options(ctx, options, config)
    summary = run_collect(CollectConfig(**options))
    typer.echo(json.dumps(summary))


@app.command()
def segment(
    ctx: typer.Context,
    root: Path = typer.Argument(..., help="Dataset folder."),
    backend: str = typer.Option("felzenszwalb", help="felzenszwalb, mobilesam or oracle."),
    workers: int = typer.Option(1, help="Parallel worker processes (one episode each)."),
    checkpoint: Optional[str] = typer.Option(None, help="mobile_sam.pt (or FTD_MOBILESAM_CHECKPOINT)."),
    device: str = typer.Option("cpu", help="cpu or cuda."),
    batch_size: int = typer.Option(8, help="Frames per segmenter call (MobileSAM: through the encoder at once)."),
    sam_image_size: int = typer.Option(1024, help="MobileSAM encoder input side; smaller is faster."),
    points_per_side: int = typer.Option(8, help="MobileSAM prompt grid (the paper: 8)."),
    half: bool = typer.Option(False, "--half", help="MobileSAM in float16 (CUDA only)."),
    force: bool = typer.Option(False, "--force", help="Segment again even what is cached."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    config: Optional[Path] = typer.Option(None, help="stages/segment.yaml with the same options."),
):
    """Segment every frame once into the dataset's Zarr segment cache."""
    options = {k: v for k, v in locals().items() if k not in ("ctx", "config")}
    from ftd_pipeline.config import merge_options
    from ftd_pipeline.segment.stage import SegmenterSpec, segment_dataset

    options = merge_options(ctx, options, config)
    run = {key: options.pop(key) for key in ("root", "workers", "force", "quiet")}
    summary = segment_dataset(run["root"], SegmenterSpec(**options), run["workers"], run["force"], run["quiet"])
    typer.echo(json.dumps(summary))


def _filter_overrides(min_area, max_area, clip_window, k) -> dict:
    window = None
    if clip_window:
        try:
            window = tuple(int(v) for v in clip_window.split(","))
            assert len(window) == 2
        except (ValueError, AssertionError):
            raise FtdError(f"--clip-window must be two integers LO,HI (got {clip_window!r})") from None
    if k is not None and k < 1:
        raise FtdError(f"--k must be at least 1 (got {k})")
    return {"min_area": min_area, "max_area": max_area, "clip_window": window, "k": k}


@app.command("focus-report")
def focus_report(
    roots: list[Path] = typer.Argument(..., help="Dataset folders (one per task)."),
    backend: str = typer.Option("felzenszwalb", help="Which cached segmenter to score."),
    cache: Optional[str] = typer.Option(None, help="Cache id, when a backend has several."),
    min_area: Optional[int] = typer.Option(None, help="Mask filter override (default: the task's)."),
    max_area: Optional[int] = typer.Option(None, help="Mask filter override."),
    clip_window: Optional[str] = typer.Option(None, help="Mask filter override, LO,HI in pixels."),
    k: Optional[int] = typer.Option(None, help="Segments kept per frame (the paper: 9)."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the report as JSON here."),
):
    """Segmenter success, purity and coverage against ground truth, per task."""
    from ftd_pipeline.segment.report import focus_report as report, format_table

    overrides = _filter_overrides(min_area, max_area, clip_window, k)
    reports = [report(root, backend, cache, **overrides) for root in roots]
    typer.echo(format_table(reports))
    if json_out:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(reports, indent=2))
        typer.echo(f"wrote {json_out}")


@app.command("pretrain-selector")
def pretrain_selector(
    ctx: typer.Context,
    root: Path = typer.Argument(..., help="Segmented dataset folder."),
    out: Path = typer.Option(Path("data/selector.pt"), help="Checkpoint; metrics.json and PNGs go to its stem folder."),
    steps: int = typer.Option(1000, help="Total optimisation steps (a resumed run continues to this)."),
    backend: str = typer.Option("felzenszwalb", help="Whose cached segments to train on."),
    checkpoint: Optional[str] = typer.Option(None, help="MobileSAM weights, for --backend mobilesam."),
    preset: str = typer.Option("paper", help="paper (batch 128, faithful token CNN) or cpu (batch 32, pooled tokens)."),
    batch_size: Optional[int] = typer.Option(None, help="Overrides the preset."),
    token_encoder: Optional[str] = typer.Option(None, help="faithful or pooled; overrides the preset."),
    device: str = typer.Option("cpu", help="cpu or cuda."),
    lr: float = typer.Option(3e-4, help="Adam learning rate."),
    eta2: float = typer.Option(1.0, help="Weight of the reward loss."),
    eta3: float = typer.Option(1.0, help="Weight of the inverse-dynamics loss."),
    eval_every: int = typer.Option(250, help="Validation every N steps."),
    seed: int = typer.Option(0),
    resume: bool = typer.Option(False, "--resume", help="Continue the checkpoint at --out."),
    quiet: bool = typer.Option(False, "--quiet"),
    config: Optional[Path] = typer.Option(None, help="stages/pretrain.yaml with the same options."),
):
    """Train the attention selector offline from reward and inverse-dynamics objectives."""
    options = {k: v for k, v in locals().items() if k not in ("ctx", "config")}
    from ftd_pipeline.config import merge_options
    from ftd_pipeline.train.pretrain import PretrainConfig, pretrain

    options = merge_options(ctx, options, config)
    metrics = pretrain(PretrainConfig(**{k: (str(v) if isinstance(v, Path) else v) for k, v in options.items()}))
    metrics.pop("history")
    typer.echo(json.dumps(metrics, default=float))


@app.command()
def show(
    root: Path = typer.Argument(..., help="Dataset folder."),
    episode: int = typer.Option(0, help="Episode index."),
    frames: int = typer.Option(8, help="Frames across the sheet."),
    out: Path = typer.Option(Path("show.png"), help="PNG to write."),
    segments: Optional[str] = typer.Option(None, help="Show this backend's filtered segments instead (one row per frame)."),
    checkpoint: Optional[Path] = typer.Option(None, help="Show a selector's attention (default episode: held out)."),
):
    """Write a PNG contact sheet: frames and ground truth, or segments, or a selector's attention."""
    from ftd_pipeline.viz.contact_sheet import attention_sheet, episode_sheet, segments_sheet

    if checkpoint:
        path = attention_sheet(root, checkpoint, frames, out, episode if episode else None)
    elif segments:
        path = segments_sheet(root, episode, frames, segments, out)
    else:
        path = episode_sheet(root, episode, frames, out)
    typer.echo(f"wrote {path}")


@app.command()
def tasks():
    """List the tasks and their defaults."""
    from dataclasses import asdict

    from ftd_pipeline.envs.tasks import TASKS

    for spec in TASKS.values():
        typer.echo(json.dumps({**asdict(spec), "episode_steps": spec.episode_steps}))


def main() -> None:
    if len(sys.argv) == 1:
        sys.argv.append("--help")
    try:
        app(standalone_mode=False)
    except FtdError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except (KeyboardInterrupt, typer.Abort):
        typer.echo("interrupted; committed work is kept (collect: use --resume to continue)", err=True)
        sys.exit(130)
    except typer.TyperException as exc:  # usage errors: unknown option, value of the wrong type
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        typer.echo(f"error: {message} (see ftd --help)", err=True)
        sys.exit(getattr(exc, "exit_code", 2) or 2)
