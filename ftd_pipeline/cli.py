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
def show(
    root: Path = typer.Argument(..., help="Dataset folder."),
    episode: int = typer.Option(0, help="Episode index."),
    frames: int = typer.Option(8, help="Frames across the sheet."),
    out: Path = typer.Option(Path("show.png"), help="PNG to write."),
):
    """Write a PNG contact sheet of an episode: frames, clean frames, ground-truth masks."""
    from ftd_pipeline.viz.contact_sheet import episode_sheet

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
