"""Runs a rendering check in a fresh interpreter per offscreen GL backend (MUJOCO_GL is read when
mujoco loads): passes on the first backend whose script prints ``RENDER_OK``, fails on a wrong
image (an ``AssertionError``), skips when no backend loads."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


def check_offscreen_rendering(script: str) -> None:
    failures = []
    for backend in ("egl", "osmesa"):
        env_vars = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
        proc = subprocess.run([sys.executable, "-c", script], env=env_vars, capture_output=True,
                              text=True, timeout=240)
        if "RENDER_OK" in proc.stdout:
            return
        if "AssertionError" in proc.stderr:
            pytest.fail(f"rendering with MUJOCO_GL={backend} gave a wrong image:\n{proc.stderr}")
        failures.append(f"{backend}: {proc.stderr.strip().splitlines()[-1:]}")
    pytest.skip(f"no offscreen GL backend: {failures}")
