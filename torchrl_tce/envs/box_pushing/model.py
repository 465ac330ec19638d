"""MuJoCo model of the box pushing scene, built with :class:`mujoco.MjSpec` from numbers.

The scene reproduces the paper's box pushing task (docs/design.md §9): every body frame,
inertial, joint, collision geom, actuator and solver option below is a measured fact of the
original task's compiled model, so that the same torques give the same motion. Only the
triangle meshes of the Franka links are read from an installed package (the Franka meshes that
ship with ``gymnasium-robotics``, which are the same geometry in the same link frames); they
serve as visuals and, through their convex hulls, as the collision shapes of the links.

Facts worth knowing when reading the dynamics:

* the arm joints have no damping, armature or friction loss; the two finger joints are passive
  slides (damping 10 N s/m, range [0, 0.04] m) that swing with the hand;
* the flange body (``panda_link8``) carries 0.1 kg with a 0.1 kg m^2 diagonal inertia, which
  dominates the wrist's rotational inertia;
* the motors are force limited (87 N m on joints 1-4, 12 N m on 5-7), their controls are not;
* contacts use an elliptic friction cone with impratio 3 and the Newton solver (tolerance
  1e-10); the table is stiff (solref 0.002); the box base's friction (0.3) wins against the
  table by priority, its walls use the default friction 1;
* convex collisions use libccd (MuJoCo 3's native CCD is switched off), as MuJoCo 2.3 did.

Example:
    >>> from torchrl_tce.envs.box_pushing.model import build_box_pushing_model
    >>> model = build_box_pushing_model()
    >>> model.nu, model.nq, model.nv
    (7, 16, 15)
"""

from __future__ import annotations

import importlib.util
import os

import mujoco
import numpy as np

__all__ = [
    "ARM_JOINT_NAMES",
    "BOX_INIT_POS",
    "BOX_INIT_QUAT",
    "FIXED_INIT_QPOS",
    "JOINT_POS_MAX",
    "JOINT_POS_MIN",
    "JOINT_VEL_MAX",
    "TORQUE_LIMITS",
    "build_box_pushing_model",
    "build_box_pushing_spec",
    "franka_assets_dir",
]

ARM_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
# Limits the task's reward penalises and its controller clips to (inside the MuJoCo ranges).
JOINT_POS_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
JOINT_POS_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
JOINT_VEL_MAX = np.array([2.175] * 4 + [2.61] * 3)
# The controller clips the commanded torque to these; the motors' force range (87 / 12) is tighter.
TORQUE_LIMITS = np.array([90.0, 90.0, 90.0, 90.0, 12.0, 12.0, 12.0])
MOTOR_FORCE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
# The arm pose of every fixed-start episode: the original's inverse kinematics for the fixed
# box, as recorded from the original task.
FIXED_INIT_QPOS = np.array(
    [0.3870680569189444, 0.17620841630000122, 0.24989141927811656, -2.3991437723706412,
     -0.0798690477876047, 2.568573673608021, 1.4795169332061961]
)
BOX_INIT_POS = np.array([0.4, 0.3, -0.01])
BOX_INIT_QUAT = np.array([0.0, 0.0, 0.0, 1.0])  # (w, x, y, z): the fixed start's yaw is pi

_KITCHEN_SUBDIR = ("envs", "assets", "kitchen_franka", "franka_assets")

# name, parent, pos, quat, (mass, ipos, iquat, diaginertia), joint range or None, mesh or None
_ARM_BODIES = (
    ("panda_link0", None, (0, 0, 0), (1, 0, 0, 0),
     (3.01399, (-0.0291898, -0.000879465, 0.0566032),
      (0.00411744, 0.564916, 0.0132875, 0.825031), (0.0126801, 0.0117603, 0.00856656)),
     None, "link0"),
    ("panda_link1", "panda_link0", (0, 0, 0.333), (1, 0, 0, 0),
     (2.77281, (1.1399e-05, -0.0312655, -0.0693733),
      (0.98466, 0.174481, -0.000101815, 0.000347662), (0.0164224, 0.0153969, 0.00546286)),
     (-2.9671, 2.9671), "link1"),
    ("panda_link2", "panda_link1", (0, 0, 0), (0.707107, -0.707107, 0, 0),
     (2.7996, (-1.31766e-05, -0.0703216, 0.0311782),
      (0.57484, 0.818266, -6.05764e-05, -6.61626e-05), (0.016787, 0.0157415, 0.00553027)),
     (-1.8326, 1.8326), "link2"),
    ("panda_link3", "panda_link2", (0, -0.316, 0), (0.707107, 0.707107, 0, 0),
     (2.14603, (0.0443483, 0.0249283, -0.03813),
      (0.0615263, 0.349824, 0.234291, 0.904956), (0.00915257, 0.00896477, 0.00384742)),
     (-2.9671, 2.9671), "link3"),
    ("panda_link4", "panda_link3", (0.0825, 0, 0), (0.707107, 0.707107, 0, 0),
     (2.18807, (-0.0385503, 0.0395256, 0.0247162),
      (0.813566, 0.465041, 0.309792, 0.160858), (0.00946899, 0.00928491, 0.00396694)),
     (-3.1416, 0.0873), "link4"),
    ("panda_link5", "panda_link4", (-0.0825, 0.384, 0), (0.707107, -0.707107, 0, 0),
     (3.19545, (-6.36776e-05, 0.0384124, -0.10997),
      (0.990767, -0.135571, 0.000963106, 0.000694406), (0.0278873, 0.0268823, 0.00569569)),
     (-2.9671, 2.9671), "link5"),
    ("panda_link6", "panda_link5", (0, 0, 0), (0.707107, 0.707107, 0, 0),
     (1.35761, (0.0510023, 0.00693267, 0.00616899),
      (-0.0460841, 0.754362, 0.044494, 0.653325), (0.00412168, 0.0033698, 0.00213304)),
     (-0.0873, 3.8223), "link6"),
    ("panda_link7", "panda_link6", (0.088, 0, 0), (0.707107, 0.707107, 0, 0),
     (0.417345, (0.0103614, 0.0103596, 0.0791078),
      (0.63547, 0.278021, -0.670462, 0.263369), (0.000637671, 0.000528056, 0.000279577)),
     (-2.9671, 2.9671), "link7"),
    ("panda_link8", "panda_link7", (0, 0, 0.107), (1, 0, 0, 0),
     (0.1, (0, 0, 0), (1, 0, 0, 0), (0.1, 0.1, 0.1)), None, None),
    ("panda_hand", "panda_link8", (0, 0, 0), (0.92388, 0, 0, -0.382683),
     (0.670782, (-2.76618e-06, -0.00061547, 0.0239295),
      (0.697945, 0.716151, -0.000242485, 8.47563e-05), (0.00227632, 0.00206087, 0.000456542)),
     None, "hand"),
)
# The link 7 and hand collision meshes carry an out-of-range solimp in the original; MuJoCo
# clamps it when it builds each contact, after mixing it with the other geom's.
_WRIST_SOLIMP = (1.998, 1.999, 0.0, 0.5, 2.0)
ROD_RADIUS = 0.01
ROD_HALF_LENGTH = 0.15
ROD_CENTER = 0.075  # the rod spans [-0.075, 0.225] along the hand's z axis
ROD_TIP_OFFSET = 0.2  # rod tip site, along the hand's z axis
TCP_OFFSET = 0.105  # the inverse kinematics' tool point, along the hand's z axis
_GRIPPER_GEOM = dict(condim=4, friction=(1.0, 0.005, 0.0001), margin=0.001,
                     solimp=(0.998, 0.999, 0.001, 0.5, 2.0), solref=(0.02, 1.0))

TABLE_TOP_Z = -0.019
BOX_HALF_BASE = (0.05, 0.05, 0.01)
BOX_BASE_MASS = 2.0
BOX_WALL_MASS = 0.001
BOX_FRICTION = (0.3, 0.001, 0.0001)
# (x offset, y offset, half sizes) of the four walls, centred 0.0485 above the base's centre
_BOX_WALLS = (((0.05, 0.0), (0.005, 0.05, 0.045)), ((0.0, 0.05), (0.05, 0.005, 0.045)),
              ((-0.05, 0.0), (0.005, 0.05, 0.045)), ((0.0, -0.05), (0.05, 0.005, 0.045)))
_BOX_WALL_Z = 0.0485

# The lab frame around the table: (pos relative to the table body, half sizes, quat)
_TABLE_POS = (0.2, 0.0, -0.02)
_STIFF = dict(solref=(0.002, 1.0), solimp=(0.999, 0.999, 0.001, 0.5, 2.0))
_FRAME_BARS = (
    ((-0.24, 0, 0.01), (0.18, 0.18, 0.01), None),  # robot base plate
    ((0.49, 0, -0.02), (0.02, 0.96, 0.02), None), ((0.49, 0, -0.445), (0.02, 0.96, 0.02), None),
    ((0.49, 0, -0.87), (0.02, 0.96, 0.02), None), ((-0.49, 0, -0.02), (0.02, 0.96, 0.02), None),
    ((-0.49, 0, -0.445), (0.02, 0.96, 0.02), None), ((-0.49, 0, -0.87), (0.02, 0.96, 0.02), None),
    ((0.49, 0.98, -0.445), (0.02, 0.02, 0.445), None),
    ((0.49, -0.98, -0.445), (0.02, 0.02, 0.445), None),
    ((-0.49, 0.98, -0.445), (0.02, 0.02, 0.445), None),
    ((-0.49, -0.98, -0.445), (0.02, 0.02, 0.445), None),
    ((0, -0.98, -0.02), (0.47, 0.02, 0.02), None), ((0, -0.98, -0.87), (0.47, 0.02, 0.02), None),
    ((0, 0.98, -0.02), (0.47, 0.02, 0.02), None), ((0, 0.98, -0.87), (0.47, 0.02, 0.02), None),
    ((-0.49, 0.98, 0.65), (0.02, 0.02, 0.65), None),
    ((-0.49, -0.98, 0.65), (0.02, 0.02, 0.65), None),
    ((0.49, 0, 1.28), (0.02, 0.96, 0.02), None), ((-0.49, 0, 1.28), (0.02, 0.96, 0.02), None),
    ((0, -0.98, 1.28), (0.51, 0.02, 0.02), None), ((0, 0, 1.28), (0.51, 0.02, 0.02), None),
    ((0, 0.98, 1.28), (0.51, 0.02, 0.02), None),
    ((-0.31, 0.98, 0.22), (0.3, 0.02, 0.02), (0.2, 0, 0.1, 0)),
    ((-0.31, -0.98, 0.22), (0.3, 0.02, 0.02), (0.2, 0, 0.1, 0)),
    ((-0.31, 0.98, 1.04), (0.3, 0.02, 0.02), (0.1, 0, 0.2, 0)),
    ((-0.31, -0.98, 1.04), (0.3, 0.02, 0.02), (0.1, 0, 0.2, 0)),
)
_FRAME_FEET = tuple((x, y, -0.9) for x in (0.49, -0.49) for y in (0.98, 0.0, -0.98))


def franka_assets_dir() -> str:
    """Directory of the Franka MJCF assets shipped with the installed ``gymnasium-robotics``.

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
    if not os.path.isfile(os.path.join(path, "meshes", "visual", "link0.stl")):
        raise FileNotFoundError(f"Franka meshes not found under {path}")
    return path


def _add_meshes(spec: mujoco.MjSpec) -> None:
    folder = os.path.join(franka_assets_dir(), "meshes", "visual")
    for name in (*(f"link{i}" for i in range(8)), "hand", "finger"):
        mesh = spec.add_mesh()
        mesh.name = name
        mesh.file = os.path.join(folder, f"{name}.stl")


def _set_inertial(body: mujoco.MjsBody, inertial) -> None:
    mass, ipos, iquat, diag = inertial
    body.mass = mass
    body.ipos = list(ipos)
    body.iquat = list(iquat)
    body.inertia = list(diag)
    body.explicitinertial = True


def _add_mesh_geom(body: mujoco.MjsBody, mesh: str, **attrs) -> mujoco.MjsGeom:
    geom = body.add_geom()
    geom.name = f"{body.name}_collision"
    geom.type = mujoco.mjtGeom.mjGEOM_MESH
    geom.meshname = mesh
    geom.rgba = [0.95, 0.95, 0.95, 1.0]
    for key, value in attrs.items():
        setattr(geom, key, list(value) if isinstance(value, tuple) else value)
    return geom


def _add_arm(spec: mujoco.MjSpec) -> None:
    bodies = {}
    for name, parent, pos, quat, inertial, joint_range, mesh in _ARM_BODIES:
        body = (bodies[parent] if parent else spec.worldbody).add_body()
        body.name = name
        body.pos = list(pos)
        body.quat = list(quat)
        _set_inertial(body, inertial)
        bodies[name] = body
        if joint_range is not None:
            joint = body.add_joint()
            joint.name = name.replace("link", "joint")
            joint.type = mujoco.mjtJoint.mjJNT_HINGE
            joint.axis = [0.0, 0.0, 1.0]
            joint.range = list(joint_range)
            joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        if mesh is not None:
            wrist = mesh in ("link7", "hand")
            _add_mesh_geom(body, mesh, **({"solimp": _WRIST_SOLIMP} if wrist else {}))
    hand = bodies["panda_hand"]
    tcp = hand.add_body()
    tcp.name = "tcp"
    tcp.pos = [0.0, 0.0, TCP_OFFSET]
    rod = hand.add_body()
    rod.name = "push_rod"
    geom = rod.add_geom()
    geom.name = "rod"
    geom.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    geom.size = [ROD_RADIUS, ROD_HALF_LENGTH, 0.0]
    geom.pos = [0.0, 0.0, ROD_CENTER]
    geom.rgba = [0.2, 0.2, 0.2, 1.0]  # density 1000: 0.094 kg
    tip = rod.add_site()
    tip.name = "rod_tip"
    tip.type = mujoco.mjtGeom.mjGEOM_BOX
    tip.size = [0.01, 0.01, 0.01]
    tip.pos = [0.0, 0.0, ROD_TIP_OFFSET]
    tip.rgba = [0.0, 0.0, 1.0, 1.0]
    for side in (1.0, -1.0):
        _add_finger(hand, side)
    for i, limit in enumerate(MOTOR_FORCE_LIMITS):
        motor = spec.add_actuator()
        motor.name = f"torque{i + 1}"
        motor.target = ARM_JOINT_NAMES[i]
        motor.trntype = mujoco.mjtTrn.mjTRN_JOINT
        motor.gainprm[0] = 1.0
        motor.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        motor.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        motor.forcerange = [-limit, limit]


def _add_finger(hand: mujoco.MjsBody, side: float) -> None:
    label = "left" if side > 0 else "right"
    finger = hand.add_body()
    finger.name = f"panda_{label}finger"
    finger.pos = [0.0, 0.0, 0.0584]
    _set_inertial(finger, (0.0218754, (side * -2.42335e-05, side * 0.0119585, 0.0237816),
                           (0.996177, side * 0.0868631, side * -2.79377e-05, -0.00926642),
                           (5.69661e-06, 5.56035e-06, 1.55183e-06)))
    joint = finger.add_joint()
    joint.name = f"panda_finger_joint{1 if side > 0 else 2}"
    joint.type = mujoco.mjtJoint.mjJNT_SLIDE
    joint.axis = [0.0, side, 0.0]
    joint.range = [0.0, 0.04]
    joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    joint.damping = 10.0
    geom = _add_mesh_geom(finger, "finger", **_GRIPPER_GEOM)
    if side < 0:
        geom.quat = [0.0, 0.0, 0.0, 1.0]
    tip = finger.add_body()
    tip.name = f"{finger.name}_tip"
    tip.pos = [0.0, side * 0.0085, 0.056]
    _set_inertial(tip, (0.01, (0, 0, 0), (0, 0, 0, 1), (0.01, 0.01, 0.01)))
    pad = tip.add_geom()
    pad.name = f"{finger.name}_pad"
    pad.type = mujoco.mjtGeom.mjGEOM_BOX
    pad.size = [0.008, 0.004, 0.008]
    pad.pos = [0.0, -side * 0.005, -0.012]
    pad.quat = [0.0, 0.0, 0.0, 1.0]
    pad.rgba = [1.0, 0.0, 0.0, 1.0]
    for key, value in {**_GRIPPER_GEOM, "friction": (2.0, 0.05, 0.0001),
                       "solref": (0.01, 0.5)}.items():
        setattr(pad, key, list(value) if isinstance(value, tuple) else value)


def _add_box_geoms(body: mujoco.MjsBody, rgba: list[float], visual_only: bool) -> None:
    parts = [("base", (0.0, 0.0, 0.0), BOX_HALF_BASE, BOX_BASE_MASS)]
    parts += [(f"wall{i}", (x, y, _BOX_WALL_Z), size, BOX_WALL_MASS)
              for i, ((x, y), size) in enumerate(_BOX_WALLS)]
    for suffix, pos, size, mass in parts:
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
    if not visual_only:
        base = body.geoms[0]
        base.friction = list(BOX_FRICTION)
        base.priority = 1  # its friction, not the table's, governs the sliding


def _add_scene(spec: mujoco.MjSpec) -> None:
    world = spec.worldbody
    light = world.add_light()
    light.pos = [0.0, 0.0, 1.3]
    light.dir = [0.0, 0.0, -1.0]
    light.diffuse = [1.0, 1.0, 1.0]
    light.directional = True
    camera = world.add_camera()
    camera.name = "overview"
    camera.pos = [1.7, 0.0, 1.2]
    # Fixed camera in front of the robot looking back at the table centre, tilted down.
    camera.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    camera.alt.xyaxes = [0.0, 1.0, 0.0, -0.646, 0.0, 0.763]
    ground = world.add_geom()
    ground.name = "ground"
    ground.type = mujoco.mjtGeom.mjGEOM_PLANE
    ground.size = [0.0, 0.0, 1.0]
    ground.pos = [0.0, 0.0, -0.94]
    ground.rgba = [0.26, 0.58, 0.51, 1.0]
    table = world.add_body()
    table.name = "table"
    table.pos = list(_TABLE_POS)
    for name, pos, size in (("table_top", (0, 0, 0), (0.49, 0.98, 0.001)),
                            ("table_support", (0, 0, -0.4), (0.49, 0.98, 0.4))):
        geom = table.add_geom()
        geom.name = name
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = list(size)
        geom.pos = list(pos)
        geom.solref = list(_STIFF["solref"])
        geom.solimp = list(_STIFF["solimp"])
        geom.rgba = [0.8, 0.655, 0.45, 1.0] if name == "table_top" else [0, 0, 0, 0]
    for pos, size, quat in _FRAME_BARS:
        geom = table.add_geom()
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = list(size)
        geom.pos = list(pos)
        if quat is not None:
            geom.quat = list(np.asarray(quat) / np.linalg.norm(quat))
        geom.rgba = [0.9, 0.9, 0.9, 1.0]
    for pos in _FRAME_FEET:
        geom = table.add_geom()
        geom.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        geom.size = [0.02, 0.02, 0.0]
        geom.pos = list(pos)
        geom.rgba = [0.0, 0.0, 0.0, 1.0]


def _add_box_and_target(spec: mujoco.MjSpec) -> None:
    world = spec.worldbody
    box = world.add_body()
    box.name = "box"
    box.pos = BOX_INIT_POS.tolist()
    box.quat = BOX_INIT_QUAT.tolist()
    joint = box.add_freejoint()
    joint.name = "box_joint"
    _add_box_geoms(box, [0.8, 0.1, 0.1, 1.0], visual_only=False)

    target = world.add_body()
    target.name = "target"
    target.mocap = True
    target.pos = [0.5, -0.2, BOX_INIT_POS[2]]
    _add_box_geoms(target, [0.1, 0.8, 0.2, 0.35], visual_only=True)


def _set_options(spec: mujoco.MjSpec) -> None:
    opt = spec.option
    opt.timestep = 0.002
    opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    opt.impratio = 3.0
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    opt.tolerance = 1e-10
    opt.iterations = 100
    # The original ran on MuJoCo 2.3, whose convex collisions (the link meshes, the rod against
    # the box walls) use libccd; MuJoCo 3's native CCD finds slightly different contacts, and
    # replayed episodes then drift apart by up to 0.4 rad where the rod touches the box.
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_NATIVECCD


def build_box_pushing_spec() -> mujoco.MjSpec:
    """Return the uncompiled :class:`mujoco.MjSpec` of the scene (see the module docstring)."""
    spec = mujoco.MjSpec()
    spec.modelname = "box_pushing"
    spec.compiler.degree = False
    _set_options(spec)
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    _add_meshes(spec)
    _add_scene(spec)
    _add_arm(spec)  # first, so the arm joints are qpos[0:7] and the fingers qpos[7:9]
    _add_box_and_target(spec)
    return spec


def build_box_pushing_model(width: int = 640, height: int = 480) -> mujoco.MjModel:
    """Compile the box pushing model.

    Args:
        width: minimal offscreen framebuffer width (pixels) for rendering.
        height: minimal offscreen framebuffer height (pixels).

    Returns:
        The compiled model: 16 position coordinates (7 arm joints, 2 passive finger slides, the
        box's free joint), 7 torque motors, sites ``rod_tip``, bodies ``box``, ``push_rod``,
        ``tcp`` and ``target`` (mocap).
    """
    spec = build_box_pushing_spec()
    spec.visual.global_.offwidth = max(640, int(width))
    spec.visual.global_.offheight = max(480, int(height))
    return spec.compile()
