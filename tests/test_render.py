"""`eflux render` as a real subprocess, on recordings of `eflux run` and `eflux plan`:
pictures that open, show the team's colours, and an animation with frames."""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree

import numpy as np
import pytest
from conftest import run_eflux
from PIL import Image

SCENARIO = "large-obstacle-triangle"


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    folder = tmp_path_factory.mktemp("render")
    run, plan = folder / "run.mcap", folder / "plan.mcap"
    assert run_eflux("-q", "run", SCENARIO, "-o", run, cwd=folder).returncode == 0
    assert run_eflux("-q", "plan", SCENARIO, "-o", plan, cwd=folder).returncode == 0
    return folder, run, plan


def robot_colours_present(path) -> int:
    """How many of the first three tab10 colours (the robots' trajectories) appear."""
    pixels = np.asarray(Image.open(path).convert("RGB")).reshape(-1, 3).astype(int)
    tab10 = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44]])
    near = np.abs(pixels[:, None, :] - tab10[None]).sum(-1) < 30
    return int((near.sum(0) > 50).sum())


def test_a_run_renders_as_png_with_every_robot(recordings):
    folder, run, _ = recordings
    out = run_eflux("render", run, "-o", folder / "run.png")
    assert out.returncode == 0, out.stderr
    image = Image.open(folder / "run.png")
    assert image.format == "PNG" and image.size[0] > 1000
    assert robot_colours_present(folder / "run.png") == 3


def test_a_run_renders_as_svg(recordings):
    folder, run, _ = recordings
    assert run_eflux("render", run, "-o", folder / "run.svg").returncode == 0
    root = ElementTree.parse(folder / "run.svg").getroot()
    assert root.tag.endswith("svg")
    assert SCENARIO in (folder / "run.svg").read_text()  # the title names the scenario


def test_a_run_renders_as_an_animated_gif(recordings):
    folder, run, _ = recordings
    out = run_eflux("render", run, "-o", folder / "run.gif", "--speed", "4", "--fps", "4")
    assert out.returncode == 0, out.stderr
    gif = Image.open(folder / "run.gif")
    assert gif.n_frames >= 10
    first, last = np.asarray(gif.convert("RGB")), None
    gif.seek(gif.n_frames - 1)
    last = np.asarray(gif.convert("RGB"))
    assert (first != last).any()  # the team moved


def test_a_plan_recording_renders_with_the_reference_trajectories(recordings):
    folder, _, plan = recordings
    out = run_eflux("render", plan, "-o", folder / "plan.png")
    assert out.returncode == 0, out.stderr
    assert robot_colours_present(folder / "plan.png") == 3


def test_render_rejects_bad_input(recordings, tmp_path):
    folder, run, _ = recordings
    suffix = run_eflux("render", run, "-o", tmp_path / "run.jpeg")
    assert suffix.returncode == 2 and ".png, .svg, .gif" in suffix.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    broken = run_eflux("render", junk, "-o", tmp_path / "junk.png")
    assert broken.returncode == 2 and "not an MCAP recording" in broken.stderr
    for out in (suffix, broken):
        assert "Traceback" not in out.stderr
