"""Bad input: one clear line on stderr, exit code 2, nothing existing changed."""

import shutil

import pytest
from conftest import run_ftd

from ftd_pipeline.data import dataset as ds


def assert_one_line_error(result, *words):
    assert result.returncode == 2, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ") and "Traceback" not in result.stderr
    for word in words:
        assert word in lines[0], lines[0]


def collect(out, *extra, env=None):
    return run_ftd("collect", "--out", out, "--episodes", 1, "--steps", 5, "--quiet", *extra, env=env)


def test_unknown_task(tmp_path):
    assert_one_line_error(collect(tmp_path / "d", "--task", "walker_fly"), "unknown task", "walker_walk")
    assert not (tmp_path / "d").exists()


def test_bad_split(tmp_path):
    assert_one_line_error(collect(tmp_path / "d", "--split", "validation"), "split", "train")


def test_zero_episodes(tmp_path):
    assert_one_line_error(run_ftd("collect", "--out", tmp_path / "d", "--episodes", 0), "--episodes")


def test_empty_background_folder(tmp_path):
    (tmp_path / "videos").mkdir()
    assert_one_line_error(collect(tmp_path / "d", "--backgrounds", tmp_path / "videos"), "videos")
    assert not (tmp_path / "d").exists()


def test_unreadable_background_video(tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    (videos / "video0.mp4").write_bytes(b"not a video" * 100)
    assert_one_line_error(collect(tmp_path / "d", "--backgrounds", videos), "video0.mp4")


def test_existing_non_dataset_out_is_left_alone(tmp_path):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    for extra in ((), ("--overwrite",), ("--resume",)):
        assert_one_line_error(collect(out, *extra), "not an ftd dataset")
    assert [p.name for p in out.iterdir()] == ["thesis.tex"] and (out / "thesis.tex").read_text() == "precious"


def test_existing_dataset_needs_resume_or_overwrite(walker_dataset, tmp_path):
    out = tmp_path / "walker"
    shutil.copytree(walker_dataset, out)
    before = sorted((p.relative_to(out), p.stat().st_size) for p in out.rglob("*") if p.is_file())
    assert_one_line_error(collect(out, "--seed", 3), "--resume", "--overwrite")
    assert sorted((p.relative_to(out), p.stat().st_size) for p in out.rglob("*") if p.is_file()) == before
    result = collect(out, "--overwrite")
    assert result.returncode == 0, result.stderr
    assert ds.load(out).meta.total_episodes == 1


def test_no_rendering_backend(tmp_path):
    # GLFW needs a display; with none, no backend works and the user is told what to install.
    result = collect(tmp_path / "d", env={"MUJOCO_GL": "glfw", "DISPLAY": "", "FTD_GL_CHECKED": ""})
    assert_one_line_error(result, "no working rendering backend", "glfw")
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("args,words", [
    (("--steps", "0"), ("--steps",)),
    (("--workers", "0"), ("--workers",)),
    (("--policy", "missing.pt"), ("--policy",)),
])
def test_other_bad_options(tmp_path, args, words):
    assert_one_line_error(collect(tmp_path / "d", *args), *words)


def test_bad_config_file(tmp_path):
    config = tmp_path / "c.yaml"
    config.write_text("task: walker_walk\nepisodez: 3\n")
    assert_one_line_error(run_ftd("collect", "--config", config), "episodez")
    assert_one_line_error(run_ftd("collect", "--config", tmp_path / "nope.yaml"), "nope.yaml")


def test_show_on_non_dataset(tmp_path):
    assert_one_line_error(run_ftd("show", tmp_path), "not an ftd dataset")


def test_help_and_import_are_quiet():
    result = run_ftd("--help")
    assert result.returncode == 0 and "collect" in result.stdout and result.stderr == ""
    import subprocess
    import sys

    imported = subprocess.run([sys.executable, "-c", "import ftd_pipeline, ftd_pipeline.cli, ftd_pipeline.data.dataset as d; d.video_backend(); d._lerobot_dataset_class()"],
                              capture_output=True, text=True)
    assert imported.returncode == 0 and imported.stderr == "" and imported.stdout == ""
