"""The PyBullet GUI (`render_mode="human"`) for real, on a virtual X display (Xvfb; skipped where it
is not installed). Each check runs in a child process: PyBullet allows one GUI per process."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

_SCRIPT = r"""
import copy
import numpy as np
import coop_aerial_env

act = {a: np.full(6, 0.1, np.float32) for a in ("drone_0", "drone_1")}
gui = coop_aerial_env.parallel_env(scenario="two_bar", render_mode="human")
ref = coop_aerial_env.parallel_env(scenario="two_bar")
o_gui, o_ref = gui.reset(seed=3)[0], ref.reset(seed=3)[0]
for _ in range(10):
    o_gui, o_ref = gui.step(act)[0], ref.step(act)[0]
    assert gui.render() is None
same = all(np.array_equal(o_gui[a], o_ref[a]) for a in o_gui)
try:
    copy.deepcopy(gui)  # a second GUI in this process
    second = "no error"
except RuntimeError as exc:
    second = str(exc)
gui.close()
gui.close()
print("SAME", same)
print("SECOND", second)
"""


@pytest.mark.slow
def test_human_render_flies_like_direct_under_xvfb(xvfb_display):
    env = dict(os.environ, DISPLAY=xvfb_display)
    out = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "SAME True" in out.stdout  # the GUI client's physics is the headless client's, bit for bit
    assert "SECOND could not connect to PyBullet in GUI mode" in out.stdout
