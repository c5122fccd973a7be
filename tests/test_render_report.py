"""Rendering a few frames, and the results page built from the committed results/."""
import re

import numpy as np
import pytest

import report
from envs import load_layout
from route_following import Route
from policy import Agent
from helpers import ROOT


def test_render_frames_are_images():
    """Frames of an episode, the top view beside the chase camera: images of the scene that change as the ant
    moves, with the route's cell drawn (red).
    Planted bug it catches: blank frames (one colour, or the same picture every frame). Skipped only where
    `mujoco.Renderer` cannot be created (no OpenGL backend)."""
    import mujoco

    import render
    layout = load_layout("ant_trap")
    try:
        mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 72, 96).close()
    except Exception as e:
        pytest.skip(f"mujoco.Renderer cannot be created here ({type(e).__name__}: {e})")
    frames = render.render_route(Agent(), layout, Route((0, 0), np.array([[0.5, 0.25], [1.4, 0.25]])), seconds=0.5,
                                 width=96, height=72, fps=10)
    assert len(frames) >= 3
    for f in frames:
        assert f.shape == (72, 2 * 96, 3) and f.dtype == np.uint8
        for view in (f[:, :96], f[:, 96:]):
            assert len(np.unique(view.reshape(-1, 3), axis=0)) > 10
    assert any(not np.array_equal(a, b) for a, b in zip(frames, frames[1:]))      # the ant moves
    top = frames[-1][:, :96]
    red = (top[..., 0] > 150) & (top[..., 1] < 80) & (top[..., 2] < 80)
    assert red.sum() >= 4                                                          # the route's cell


def test_render_unreached_cell_lists_reachable(tmp_path):
    import json
    import subprocess
    import sys
    plan = {"env": "tiny", "layout": load_layout("ant_trap").to_dict(), "ckpt": "results/policy.safetensors", "cells": [
        {"index": [0, 16], "center": [0.47, 0.25], "reached": True, "dist": 0.0, "parent": None,
         "path": [[0.47, 0.25]]},
        {"index": [3, 3], "center": [3.3, -6.2], "reached": False, "dist": None, "parent": None, "path": []}]}
    p = tmp_path / "plan.json"
    p.write_text(json.dumps(plan))
    r = subprocess.run([sys.executable, "render.py", "--plan", str(p), "--cell", "3", "3"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "was not reached" in r.stderr and "(0, 16)" in r.stderr


def test_report_links_only_existing_files(tmp_path):
    text, linked = report.build_page(ROOT / "results")
    for f in linked:
        assert f.exists(), f
    for target in re.findall(r"\]\(([^)]+)\)", text):
        assert (ROOT / "results" / target).exists(), target
    # on an empty folder every item says it is not generated yet, and nothing is linked
    empty_text, empty_links = report.build_page(tmp_path)
    assert empty_links == [] and "Not generated yet" in empty_text
