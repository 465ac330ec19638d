"""MuJoCo model of the box pushing scene, composed at run time with :class:`mujoco.MjSpec`.

The Franka Panda arm comes from the kitchen assets that ship with ``gymnasium-robotics``
(``gymnasium_robotics/envs/assets/kitchen_franka/franka_assets``); it is read from the installed
package, never copied. On top of it this module

* removes the two fingers (a rod end-effector replaces them),
* re-labels joint 6 to the usual Panda convention (the kitchen model offsets it by -pi/2; the
  kinematics are unchanged, only the zero of the angle moves) and sets the joint limits of the
  task,
* replaces the kitchen's very stiff joint damping (100 N m s/rad, meant for position servos) by a
  light damping plus rotor armature, suitable for torque control,
* adds seven torque motors, a cylindrical rod with a ``rod_tip`` site, a table, the pushable box
  (base plus four thin walls, free joint) and a visual-only mocap target.

Example:
    >>> from torchrl_tce.envs.box_pushing.model import build_box_pushing_model
    >>> model = build_box_pushing_model()
    >>> model.nu, model.nq
    (7, 14)
"""

from __future__ import annotations

import importlib.util
import os

import mujoco
import numpy as np

__all__ = [
    "ARM_JOINT_NAMES",
    "BOX_INIT_POS",
    "JOINT_POS_MAX",
    "JOINT_POS_MIN",
    "JOINT_VEL_MAX",
    "ROD_HALF_LENGTH",
    "ROD_RADIUS",
    "ROD_TIP_OFFSET",
    "TABLE_TOP_Z",
    "TORQUE_LIMITS",
    "build_box_pushing_model",
    "franka_assets_dir",
]

ARM_JOINT_NAMES = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
JOINT_POS_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
JOINT_POS_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
JOINT_VEL_MAX = np.array([2.175] * 4 + [2.61] * 3)
TORQUE_LIMITS = np.array([90.0, 90.0, 90.0, 90.0, 12.0, 12.0, 12.0])

# Light joint damping (N m s/rad) and reflected rotor inertia (kg m^2) for torque control.
# Chosen so the task's PD gains track smooth joint trajectories without ringing.
JOINT_DAMPING = np.array([1.0, 1.0, 1.0, 1.0, 0.2, 0.2, 0.05])
JOINT_ARMATURE = np.array([0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.02])

HAND_OFFSET = 0.107  # the hand frame sits 0.107 m along the flange (link 7) axis
ROD_RADIUS = 0.01
ROD_HALF_LENGTH = 0.15
ROD_TIP_OFFSET = 0.2  # tip distance from the hand frame along the rod axis

TABLE_TOP_Z = -0.02
BOX_HALF_BASE = (0.05, 0.05, 0.01)
BOX_WALL_HEIGHT = 0.09
BOX_WALL_HALF_THICKNESS = 0.005
BOX_BASE_MASS = 2.0
BOX_WALL_MASS = 0.05
BOX_FRICTION = 0.3
BOX_INIT_POS = np.array([0.4, 0.3, TABLE_TOP_Z + BOX_HALF_BASE[2]])

_KITCHEN_SUBDIR = ("envs", "assets", "kitchen_franka", "franka_assets")
_FINGER_BODIES = ("panda0_leftfinger", "panda0_rightfinger")


def franka_assets_dir() -> str:
    """Directory of the Franka MJCF files shipped with the installed ``gymnasium-robotics``.

    The package is located without importing it (its import prints deprecation notices).

    Raises:
        ModuleNotFoundError: if ``gymnasium-robotics`` is not installed.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(
            "gymnasium-robotics is required for the box pushing model (pip install gymnasium-robotics)"
        )
    path = os.path.join(spec.submodule_search_locations[0], *_KITCHEN_SUBDIR)
    if not os.path.isfile(os.path.join(path, "chain.xml")):
        raise FileNotFoundError(f"Franka assets not found under {path}")
    return path


def _quat_axis_angle(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    axis_arr = np.asarray(axis, dtype=np.float64)
    axis_arr = axis_arr / np.linalg.norm(axis_arr)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis_arr])


def _load_franka_spec() -> mujoco.MjSpec:
    assets = franka_assets_dir()
    wrapper = (
        '<mujoco model="box_pushing">'
        f'<include file="{assets}/assets.xml"/>'
        f'<worldbody><include file="{assets}/chain.xml"/></worldbody>'
        "</mujoco>"
    )
    spec = mujoco.MjSpec.from_string(wrapper)
    # Included mesh paths are resolved against the include's folder, not its meshdir.
    for mesh in spec.meshes:
        rel = os.path.relpath(mesh.file, assets)
        if not rel.startswith("meshes"):
            mesh.file = os.path.join(assets, "meshes", rel)
    return spec


def _edit_arm(spec: mujoco.MjSpec) -> None:
    for name in _FINGER_BODIES:
        spec.detach_body(spec.body(name))
    for mesh in [m for m in spec.meshes if m.name.startswith("finger")]:
        mesh.delete()
    # Kitchen link 6 carries an extra Rz(pi/2); folding it into the joint angle gives the
    # standard Panda convention q6_standard = q6_kitchen + pi/2 with identical geometry.
    link6 = spec.body("panda0_link6")
    link6.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
    link6.quat = _quat_axis_angle((1.0, 0.0, 0.0), np.pi / 2)
    for i, name in enumerate(ARM_JOINT_NAMES):
        joint = spec.joint(name)
        joint.range = [JOINT_POS_MIN[i], JOINT_POS_MAX[i]]
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.damping = float(JOINT_DAMPING[i])
        joint.armature = float(JOINT_ARMATURE[i])
        joint.frictionloss = 0.0
        motor = spec.add_actuator()
        motor.name = f"torque{i + 1}"
        motor.target = name
        motor.trntype = mujoco.mjtTrn.mjTRN_JOINT
        motor.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        motor.biastype = mujoco.mjtBias.mjBIAS_NONE
        motor.gainprm[0] = 1.0
        motor.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        motor.ctrlrange = [-TORQUE_LIMITS[i], TORQUE_LIMITS[i]]
    # The kitchen end-effector site points between the fingers; the rod tip replaces it.
    site = spec.site("end_effector")
    if site is not None:
        site.delete()

    link7 = spec.body("panda0_link7")
    rod = link7.add_geom()
    rod.name = "rod"
    rod.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    rod.size = [ROD_RADIUS, ROD_HALF_LENGTH, 0.0]
    rod.pos = [0.0, 0.0, HAND_OFFSET + ROD_TIP_OFFSET - ROD_HALF_LENGTH]
    rod.rgba = [0.2, 0.2, 0.2, 1.0]
    rod.mass = 0.1
    rod.contype = 1
    rod.conaffinity = 1
    rod.group = 0
    tip = link7.add_site()
    tip.name = "rod_tip"
    tip.pos = [0.0, 0.0, HAND_OFFSET + ROD_TIP_OFFSET]
    tip.size = [0.012, 0.0, 0.0]
    tip.rgba = [0.9, 0.1, 0.1, 1.0]
    for body_a, body_b in (("panda0_link5", "panda0_link7"), ("panda0_link4", "panda0_link7")):
        exclude = spec.add_exclude()
        exclude.bodyname1 = body_a
        exclude.bodyname2 = body_b


def _add_box_geoms(body: mujoco.MjsBody, rgba: list[float], visual_only: bool) -> None:
    hx, hy, hz = BOX_HALF_BASE
    t = BOX_WALL_HALF_THICKNESS
    wall_z = hz + BOX_WALL_HEIGHT / 2
    parts = [
        ("base", (hx, hy, hz), (0.0, 0.0, 0.0), BOX_BASE_MASS),
        ("wall_px", (t, hy, BOX_WALL_HEIGHT / 2), (hx - t, 0.0, wall_z), BOX_WALL_MASS),
        ("wall_nx", (t, hy, BOX_WALL_HEIGHT / 2), (-hx + t, 0.0, wall_z), BOX_WALL_MASS),
        ("wall_py", (hx - 2 * t, t, BOX_WALL_HEIGHT / 2), (0.0, hy - t, wall_z), BOX_WALL_MASS),
        ("wall_ny", (hx - 2 * t, t, BOX_WALL_HEIGHT / 2), (0.0, -hy + t, wall_z), BOX_WALL_MASS),
    ]
    for suffix, size, pos, mass in parts:
        geom = body.add_geom()
        geom.name = f"{body.name}_{suffix}"
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = list(size)
        geom.pos = list(pos)
        geom.rgba = rgba
        if visual_only:
            geom.contype = 0
            geom.conaffinity = 0
            geom.group = 1
        else:
            geom.mass = mass
            geom.friction = [BOX_FRICTION, 0.005, 0.0001]
            geom.priority = 1  # the box's friction wins against table and rod
            geom.contype = 1
            geom.conaffinity = 1


def _add_scene(spec: mujoco.MjSpec) -> None:
    world = spec.worldbody
    light = world.add_light()
    light.pos = [0.5, 0.0, 2.0]
    light.dir = [0.0, 0.0, -1.0]
    light.diffuse = [0.8, 0.8, 0.8]
    light.directional = True
    table = world.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.size = [0.4, 0.7, 0.02]
    table.pos = [0.5, 0.0, TABLE_TOP_Z - 0.02]
    table.rgba = [0.75, 0.65, 0.5, 1.0]
    table.friction = [1.0, 0.005, 0.0001]

    box = world.add_body()
    box.name = "box"
    box.pos = BOX_INIT_POS.tolist()
    joint = box.add_freejoint()
    joint.name = "box_joint"
    _add_box_geoms(box, [0.2, 0.3, 0.8, 1.0], visual_only=False)

    target = world.add_body()
    target.name = "target"
    target.mocap = True
    target.pos = [0.5, -0.2, BOX_INIT_POS[2]]
    _add_box_geoms(target, [0.1, 0.8, 0.2, 0.35], visual_only=True)

    camera = world.add_camera()
    camera.name = "overview"
    camera.pos = [1.7, 0.0, 1.2]
    # Fixed camera in front of the robot looking back at the table centre, tilted down.
    camera.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    camera.alt.xyaxes = [0.0, 1.0, 0.0, -0.646, 0.0, 0.763]


def build_box_pushing_spec() -> mujoco.MjSpec:
    """Return the uncompiled :class:`mujoco.MjSpec` of the scene (see the module docstring)."""
    spec = _load_franka_spec()
    spec.modelname = "box_pushing"
    spec.option.timestep = 0.002
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    _edit_arm(spec)
    _add_scene(spec)
    return spec


def build_box_pushing_model(width: int = 640, height: int = 480) -> mujoco.MjModel:
    """Compile the box pushing model.

    Args:
        width: minimal offscreen framebuffer width (pixels) for rendering.
        height: minimal offscreen framebuffer height (pixels).

    Returns:
        The compiled model: 14 position coordinates (7 arm joints, box free joint), 7 torque
        motors, sites ``rod_tip``, bodies ``box`` and ``target`` (mocap).
    """
    spec = build_box_pushing_spec()
    spec.visual.global_.offwidth = max(640, int(width))
    spec.visual.global_.offheight = max(480, int(height))
    return spec.compile()
