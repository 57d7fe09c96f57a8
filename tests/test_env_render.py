"""Rendering: headless rgb_array frames (TinyRenderer) and GIF export."""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.envs.rendering import write_video

W, H = 160, 120


def test_rgb_array_frame(make_env):
    env = make_env(scenario="three_triangle", noise="none", render_mode="rgb_array", render_size=(W, H))
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray)
    assert frame.shape == (H, W, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0, f"blank frame (pixel std {frame.std():.2f})"
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20, "frame has almost no distinct colours"
    # the scene changes when the team moves: a frame after a fall differs
    act = {a: np.array([-1, -1, -1, -1, 0, 0], np.float32) for a in env.possible_agents}  # rotors off
    for _ in range(25):
        env.step(act)
        if not env.agents:
            break
    later = env.render()
    assert later.shape == frame.shape and np.abs(later.astype(int) - frame.astype(int)).mean() > 0.5


def test_no_render_mode_renders_nothing(make_env):
    env = make_env(scenario="two_bar", noise="none")
    env.reset(seed=0)
    assert env.render() is None


def test_write_video_gif(make_env, tmp_path):
    pytest.importorskip("imageio")
    env = make_env(scenario="two_bar", noise="none", render_mode="rgb_array", render_size=(W, H))
    env.reset(seed=0)
    act = {a: np.zeros(6, np.float32) for a in env.possible_agents}
    frames = []
    for _ in range(4):
        env.step(act)
        frames.append(env.render())
    path = write_video(frames, tmp_path / "episode.gif", fps=10)
    assert path.is_file() and path.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    from PIL import Image

    with Image.open(path) as img:
        assert img.size == (W, H)
        assert img.n_frames == len(frames)
    with pytest.raises(ValueError, match="avi"):
        write_video(frames, tmp_path / "episode.avi")
    with pytest.raises(ValueError):
        write_video([], tmp_path / "empty.gif")


@pytest.mark.parametrize("grasp", ["tree", "constraint"])
def test_visual_shapes_only_where_something_renders_and_the_same_physics(make_env, grasp):
    """Without a render mode the team loads without visual shapes (two_bar, tree: built in 84 ms
    instead of 107, `coop-aerial bench --sections reset`);
    with one it has them; the flight is the same bit for bit (visual shapes take no part in physics)."""
    import pybullet as p

    flights, shapes = {}, {}
    for mode in (None, "rgb_array"):
        env = make_env(scenario="three_triangle", noise="paper", grasp=grasp, render_mode=mode, render_size=(W, H))
        obs, _ = env.reset(seed=4)
        c = env.world.client
        # PyBullet reports a body's collision shapes where it has no visual ones
        shapes[mode] = sum(len(p.getVisualShapeData(b, physicsClientId=c)) for b in env.world._bodies)
        rng, seq = np.random.default_rng(1), [np.concatenate([obs[a] for a in env.possible_agents])]
        for _ in range(30):
            obs, *_ = env.step({a: rng.uniform(-0.05, 0.05, 6).astype(np.float32) for a in env.possible_agents})
            seq.append(np.concatenate([obs[a] for a in env.possible_agents]))
        flights[mode] = np.array(seq)
    assert shapes[None] < shapes["rgb_array"] / 2, shapes     # measured 4 vs 31 (tree) and (constraint)
    assert np.array_equal(flights[None], flights["rgb_array"])
