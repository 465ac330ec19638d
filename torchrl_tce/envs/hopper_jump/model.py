"""MuJoCo model of the hopper jump task: gymnasium's Hopper, loaded and edited with MjSpec.

The paper's hopper jump task runs the standard Hopper (the model that ships with gymnasium:
RK4 integrator, 2 ms timestep, joint armature 1 and damping 1, motor gear 200, controls in
[-1, 1]) with three additions, all reproduced here:

* a ``foot_site`` on the foot, 6 cm below the foot capsule's centre, whose position is the
  landing point the reward measures against the goal;
* a ``goal_site`` marking the goal on the floor (visual only, moved at every reset);
* the thigh and leg joint ranges written as ``[-2.61799, 0]`` rad (gymnasium's model states
  -150 degrees, 4e-6 rad wider).

Every other compiled quantity (masses, inertias, joint and geom parameters, actuators, solver
options) equals the original task's model; tests/test_hopper_jump.py checks the site and the
masses against the original's measured values.

Example:
    >>> model = build_hopper_jump_model()
    >>> model.nq, model.nu, round(float(model.opt.timestep), 4)
    (6, 3, 0.002)
"""

from __future__ import annotations

import math
import os

import gymnasium
import mujoco

__all__ = ["JOINT_RANGE_LOW", "build_hopper_jump_model", "hopper_xml_path"]

JOINT_RANGE_LOW = {"thigh_joint": -2.61799, "leg_joint": -2.61799}
# the foot site in the frame of gymnasium's foot body (its origin is 0.13 m along x from the leg
# and 0.1 m above the foot capsule's centre)
FOOT_SITE_POS = (-0.13, 0.0, 0.04)


def hopper_xml_path() -> str:
    """Path of the Hopper model installed with gymnasium."""
    path = os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets",
                        "hopper.xml")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"gymnasium's Hopper model not found at {path}")
    return path


def build_hopper_jump_model(width: int = 480, height: int = 480) -> mujoco.MjModel:
    """Compile the hopper jump model (see the module docstring).

    Args:
        width: offscreen framebuffer width (pixels) for rendering.
        height: offscreen framebuffer height (pixels).
    """
    spec = mujoco.MjSpec.from_file(hopper_xml_path())
    to_spec_units = math.degrees if spec.compiler.degree else float  # gymnasium's file: degrees
    for joint in spec.joints:
        if joint.name in JOINT_RANGE_LOW:
            joint.range = [to_spec_units(JOINT_RANGE_LOW[joint.name]), 0.0]
    foot = spec.body("foot")
    foot.add_site(name="foot_site", pos=list(FOOT_SITE_POS), size=[0.02, 0.02, 0.02],
                  rgba=[1, 0, 0, 1])
    spec.worldbody.add_site(name="goal_site", pos=[0, 0, 0], size=[0.02, 0.02, 0.02],
                            rgba=[0, 1, 0, 1])
    spec.visual.global_.offwidth = max(int(width), 640)
    spec.visual.global_.offheight = max(int(height), 480)
    return spec.compile()
