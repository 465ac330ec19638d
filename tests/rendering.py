"""Offscreen rendering in a fresh interpreter (MUJOCO_GL is read when mujoco loads).

``gl_backend()`` probes the offscreen GL backends with a bare ``mujoco.Renderer`` on a one-box
model; only when none of them renders does a rendering test skip. Once a backend renders, any
failure of the code under test (a crash, a non-zero exit, a wrong image) fails the test.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys

import pytest

_PROBE = """
import mujoco, numpy as np
model = mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><light pos="0 0 1"/><geom type="box" size=".1 .1 .1" rgba="1 0 0 1"/>'
    '</worldbody></mujoco>')
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
with mujoco.Renderer(model, 16, 16) as renderer:
    renderer.update_scene(data)
    assert renderer.render().std() > 0
print("PROBE_OK")
"""


def backend_env(backend: str) -> dict[str, str]:
    return dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)


@functools.cache
def gl_backend() -> str | None:
    """The first offscreen backend (egl, osmesa) with which a bare MuJoCo renderer draws."""
    for backend in ("egl", "osmesa"):
        proc = subprocess.run([sys.executable, "-c", _PROBE], env=backend_env(backend), capture_output=True,
                              text=True, timeout=120)
        if "PROBE_OK" in proc.stdout:
            return backend
    return None


def require_gl_backend() -> dict[str, str]:
    """The environment variables of a working backend; skips the test when there is none."""
    backend = gl_backend()
    if backend is None:
        pytest.skip("no offscreen GL backend renders a bare MuJoCo scene (egl, osmesa)")
    return backend_env(backend)


def check_offscreen_rendering(script: str) -> None:
    """Runs ``script`` with a working backend; it must print ``RENDER_OK``."""
    env = require_gl_backend()
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=240)
    assert "RENDER_OK" in proc.stdout, (f"rendering with MUJOCO_GL={env['MUJOCO_GL']} failed "
                                        f"(exit {proc.returncode}):\n{proc.stderr[-3000:]}")
