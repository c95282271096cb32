"""Stage parameter files (stages/<stage>.yaml): the same options as the command line."""

from __future__ import annotations

from pathlib import Path

import yaml

from ftd_pipeline.errors import FtdError


def load_stage_config(path: Path | None) -> dict:
    if path is None:
        return {}
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise FtdError(f"--config {path}: cannot read it ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise FtdError(f"--config {path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise FtdError(f"--config {path}: expected a mapping of option names to values")
    return {str(k).replace("-", "_"): v for k, v in data.items()}


def merge_options(ctx, options: dict, config_path: Path | None) -> dict:
    """Options given on the command line win; the config file fills in the rest."""
    from_file = load_stage_config(config_path)
    unknown = sorted(set(from_file) - set(options))
    if unknown:
        raise FtdError(f"--config {config_path}: unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(options))}")
    merged = dict(options)
    for name, value in from_file.items():
        source = ctx.get_parameter_source(name)  # typer's click: compare by name
        if source is None or source.name in ("DEFAULT", "DEFAULT_MAP"):
            merged[name] = value
    return merged
