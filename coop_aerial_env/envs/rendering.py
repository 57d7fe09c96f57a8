"""Rendering: headless frames (PyBullet's TinyRenderer) and episode video/GIF export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p


def render_rgb(world, width: int = 640, height: int = 480, distance: float = 1.9, yaw: float = 45.0,
               pitch: float = -30.0) -> np.ndarray:
    """(height, width, 3) uint8 frame of `world`, the camera aimed at the payload (PyBullet's
    coordinates: the payload's position plus the team's slot origin, `sim/client.py`)."""
    target = world.payload_state().position + world.origin
    view = p.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw, pitch, 0.0, 2,
                                               physicsClientId=world.client)
    proj = p.computeProjectionMatrixFOV(60.0, width / height, 0.05, 30.0, physicsClientId=world.client)
    img = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=world.client)
    rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))
    return np.ascontiguousarray(rgba[:, :, :3])


def write_video(frames, path: str | Path, fps: float = 30.0) -> Path:
    """Write frames ((H, W, 3) uint8) to `path`: `.gif` (Pillow) or `.mp4` (needs imageio-ffmpeg).

    fps: frames per second (> 0). A GIF stores each frame's delay in hundredths of a second, so its
    rate is 100 / round(100 / fps) (10 fps exactly; 30 fps becomes 1/0.03 s = 33.3 fps)."""
    import math
    import numbers

    try:
        import imageio.v2 as imageio
    except ImportError as exc:  # pragma: no cover
        raise ImportError("writing videos needs imageio: pip install 'coop-aerial-env[video]'") from exc
    if isinstance(fps, bool) or not isinstance(fps, numbers.Real) or not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"write_video: fps must be a finite number > 0, currently {fps!r}")
    path = Path(path)
    frames = list(frames)
    if not frames:
        raise ValueError("write_video: no frames given")
    if path.suffix == ".gif":
        # imageio's Pillow plugin (imageio >= 2.28) reads `duration` in milliseconds per frame; the
        # legacy plugin read seconds. Give milliseconds, at least one GIF tick (10 ms).
        imageio.mimsave(path, frames, duration=max(10.0, 1000.0 / fps), loop=0)
    elif path.suffix == ".mp4":
        imageio.mimsave(path, frames, fps=fps)
    else:
        raise ValueError(f"video path must end in .gif or .mp4, currently {path.name!r}")
    return path
