"""Figures and videos: GIF frame delays, circular means of headings, estimates plotted from when
they are valid, titles naming scenario / policy / noise / seed, labelled phase lines, equal 3-D axes,
and the two named tracking RMSEs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("fps,delay_ms", [(10.0, 100), (4, 250), (50.0, 20)])
def test_gif_frame_delays_follow_fps(tmp_path, fps, delay_ms):
    """imageio reads `duration` in milliseconds: 1/fps seconds gave every frame a delay of 0."""
    pytest.importorskip("imageio")
    from PIL import Image

    from coop_aerial_env.envs.rendering import write_video

    frames = [np.full((6, 8, 3), 40 * k, np.uint8) for k in range(4)]
    path = write_video(frames, tmp_path / "v.gif", fps=fps)
    with Image.open(path) as im:
        delays = []
        for k in range(im.n_frames):
            im.seek(k)
            delays.append(im.info["duration"])
    assert delays == [delay_ms] * 4


@pytest.mark.parametrize("fps", [0, -1.0, float("nan"), float("inf"), True])
def test_write_video_refuses_a_bad_fps(tmp_path, fps):
    pytest.importorskip("imageio")
    from coop_aerial_env.envs.rendering import write_video

    with pytest.raises(ValueError, match="fps must be a finite number > 0"):
        write_video([np.zeros((4, 4, 3), np.uint8)], tmp_path / "v.gif", fps=fps)
