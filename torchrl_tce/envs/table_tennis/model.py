"""MuJoCo model of the table tennis scene, built with :class:`mujoco.MjSpec` from numbers.

A 7-DoF Barrett WAM hangs upside down above the robot's end of a table tennis table and holds a
paddle; the ball flies on three slide joints. Every body frame, inertial, joint, actuator, contact
parameter and solver option below is a measured fact of the original task's compiled model, so
that the same torques give the same motion:

* the arm's links carry explicit inertials; the joints have damping (1.98, 0.55, 1.65, 0.88,
  0.55, 0.11, 0.11 N m s/rad) and no armature; the motors have gears 150, 125, 40, 60, 5, 5, 2
  with controls in [-1, 1] and no force limit; there is no gravity compensation;
* the paddle (two thin cylinders and a handle box, 0.285 kg from their volumes), the table top,
  the net and the ball (0.1 kg, radius 0.025 m, priority 1) share the contact parameters
  condim 4, friction 0.1, solref (0.1, 0.03); the paddle and the table are rigid (solimp 1, 1, 0);
* Euler integration at 2 ms, pyramidal cone, Newton solver (100 iterations, tolerance 1e-8).

The original gives the arm links convex-mesh collision shapes that touch the ball and the table
(never each other). Here each of those meshes is replaced by the box that bounds it in the mesh's
own frame (the numbers in :data:`_LINK_BOXES`, measured from the original's meshes); the paddle,
the ball and the table are the original's primitives. The boxes only matter when the ball or the
table touches an arm link instead of the paddle; the replay test states how often that shows.

Example:
    >>> model = build_table_tennis_model()
    >>> model.nq, model.nu, round(float(model.opt.timestep), 4)
    (10, 7, 0.002)
"""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = [
    "ARM_JOINT_NAMES",
    "INIT_ARM_QPOS",
    "JOINT_POS_HIGH",
    "JOINT_POS_LOW",
    "TABLE_HEIGHT",
    "build_table_tennis_model",
]

ARM_JOINT_NAMES = ("base_yaw", "shoulder_pitch", "shoulder_yaw", "elbow_pitch", "wrist_yaw",
                   "wrist_pitch", "palm_yaw")
JOINT_POS_LOW = np.array([-2.6, -2.0, -2.8, -0.9, -4.8, -1.6, -2.2])
JOINT_POS_HIGH = np.array([2.6, 2.0, 2.8, 3.1, 1.3, 1.6, 2.2])
INIT_ARM_QPOS = np.array([0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 1.5])
TABLE_HEIGHT = 0.77  # the table surface: top body at 0.76 plus the 1 cm half thickness
BALL_BODY_POS = (0.0, 0.0, 0.1)  # the ball's joints measure from here

_HALF_SQRT2 = 0.7071067811865476
# name, body pos, body quat, (inertial pos, quat, mass, diaginertia), damping, gear
_LINKS = (
    ("shoulder_yaw_link", (0, 0, 0.346), (1, 0, 0, 0),
     ((-0.00443422, -0.00066489, -0.128904), (0.69566, 0.716713, -0.0354863, 0.0334839), 5.0,
      (0.135089, 0.113095, 0.0904426)), 1.98, 150.0),
    ("shoulder_pitch_link", (0, 0, 0), (_HALF_SQRT2, -_HALF_SQRT2, 0, 0),
     ((-0.00236981, -0.0154211, 0.0310561), (0.961794, 0.273112, -0.0169316, 0.00866592), 3.87494,
      (0.0214195, 0.0167127, 0.0126452)), 0.55, 125.0),
    ("upper_arm_link", (0, 0, 0), (_HALF_SQRT2, _HALF_SQRT2, 0, 0),
     ((0.00683259, 3.309e-05, 0.392492), (0.647136, 0.0170822, 0.0143038, 0.762049), 2.20228,
      (0.0592718, 0.0592207, 0.00313419)), 1.65, 40.0),
    ("forearm_link", (0.045, 0, 0.55), (_HALF_SQRT2, -_HALF_SQRT2, 0, 0),
     ((-0.0400149, -0.142717, -0.00022942), (0.704281, 0.706326, 0.0180333, 0.0690353), 0.500168,
      (0.0151047, 0.0148285, 0.00275805)), 0.88, 60.0),
    ("wrist_yaw_link", (-0.045, -0.3, 0), (_HALF_SQRT2, _HALF_SQRT2, 0, 0),
     ((8.921e-05, 0.00435824, -0.00511217), (0.630602, 0.776093, 0.00401969, -0.002372), 1.05376,
      (0.000555168, 0.00046317, 0.000234072)), 0.55, 5.0),
    ("wrist_pitch_link", (0, 0, 0), (_HALF_SQRT2, -_HALF_SQRT2, 0, 0),
     ((-0.00012262, -0.0246834, -0.0170319), (0.630602, 0.776093, 0.00401969, -0.002372), 0.517974,
      (0.000555168, 0.00046317, 0.000234072)), 0.11, 5.0),
    ("wrist_palm_link", (0, 0, 0), (_HALF_SQRT2, _HALF_SQRT2, 0, 0),
     ((0, 0, 0.055), (_HALF_SQRT2, 0, 0, _HALF_SQRT2), 0.0828613,
      (0.00020683, 0.00010859, 0.00010851)), 0.11, 2.0),
)
# collision boxes of the links (the original's convex meshes): link, centre, quat, half sizes
_LINK_BOXES = (
    ("base_link", (-0.04002, 0.0, 0.08), (0.0, 0.70703, 0.0, 0.70718), (0.08004, 0.14, 0.18)),
    ("shoulder_yaw_link", (0.0, 0.0, -0.12455), (-0.00104, 0.7071, 0.00104, 0.70711),
     (0.06145, 0.13944, 0.14)),
    ("shoulder_yaw_link", (-0.00003, 0.11777, -0.04358), (0.7062, 0.02908, -0.0283, 0.70685),
     (0.06235, 0.08956, 0.13731)),
    ("shoulder_yaw_link", (-0.00003, -0.11777, -0.04358), (0.70685, -0.02831, 0.02908, 0.7062),
     (0.06235, 0.08956, 0.13731)),
    ("shoulder_pitch_link", (-0.00014, -0.02279, 0.0), (0.70711, 0.70711, 0.00002, 0.00002),
     (0.06336, 0.06, 0.08622)),
    ("upper_arm_link", (0.02234, 0.0, 0.51392), (0.92661, 0.0, 0.37602, 0.00005),
     (0.04999, 0.0481, 0.08166)),
    ("upper_arm_link", (0.0, 0.0, 0.24347), (0.76049, -0.00002, -0.00002, 0.64935),
     (0.0445, 0.04451, 0.24347)),
    ("forearm_link", (-0.02132, -0.02439, 0.0), (0.64434, 0.2913, -0.64431, 0.29125),
     (0.0445, 0.05289, 0.08535)),
    ("forearm_link", (-0.045, -0.1759, 0.00008), (0.70729, 0.70673, -0.01183, 0.01184),
     (0.04448, 0.04448, 0.1029)),
    ("forearm_link", (-0.045, -0.12503, 0.00004), (0.00028, 0.70711, -0.70711, 0.00028),
     (0.02354, 0.02949, 0.05575)),
    ("wrist_yaw_link", (-0.00003, -0.00001, -0.02162), (-0.02733, 0.7071, 0.0277, 0.70604),
     (0.00565, 0.04246, 0.04246)),
    ("wrist_yaw_link", (0.00008, 0.0, -0.00158), (0.49883, 0.50117, 0.50093, 0.49906),
     (0.02, 0.02566, 0.04251)),
    ("wrist_pitch_link", (0.0, -0.01662, -0.03756), (0.66943, 0.74288, 0.00023, -0.00004),
     (0.01951, 0.02333, 0.03333)),
    ("wrist_pitch_link", (0.0, -0.04335, 0.00015), (0.70711, -0.00021, 0.00004, 0.7071),
     (0.01711, 0.04426, 0.0443)),
    ("wrist_pitch_link", (0.0, -0.01159, 0.02922), (0.4999, 0.5004, -0.50022, 0.49948),
     (0.01528, 0.02459, 0.03635)),
    ("wrist_palm_link", (0.0, 0.00007, 0.05643), (0.0, 0.70711, 0.0, 0.70711),
     (0.00848, 0.04443, 0.04446)),
)
_JOINT_RANGES = tuple(zip(JOINT_POS_LOW, JOINT_POS_HIGH))
_BALL_CONTACT = dict(condim=4, friction=[0.1, 0.1, 0.1], solref=[0.1, 0.03])
_RIGID_CONTACT = dict(_BALL_CONTACT, solimp=[1.0, 1.0, 0.0, 0.5, 2.0], margin=0.0)


def _add_box(body, name: str, size, pos, rgba, **contact) -> None:
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(size), pos=list(pos),
                  rgba=list(rgba), **contact)


def _add_table(spec: mujoco.MjSpec) -> None:
    world = spec.worldbody
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[10, 5, 1],
                   rgba=[0.25, 0.3, 0.35, 1])
    world.add_light(pos=[0.1, 0.2, 1.3], dir=[-0.1, -0.2, -1.3], directional=True,
                    diffuse=[1, 1, 1], specular=[0.1, 0.1, 0.1])
    table = world.add_body(name="table")
    for i, (x, y) in enumerate(((1, 0.7), (1, -0.7), (-1, -0.7), (-1, 0.7))):
        _add_box(table, f"table_leg_{i}", (0.05, 0.05, 0.375), (x, y, 0.375), (1, 1, 1, 1),
                 contype=0, conaffinity=0)
    top = table.add_body(name="table_top", pos=[0, 0, 0.76])
    _add_box(top, "table_tennis_table", (1.37, 0.7625, 0.01), (0, 0, 0), (0, 0, 0.5, 1),
             **_RIGID_CONTACT)
    _add_box(top, "net", (0.01, 0.915, 0.07625), (0, 0, 0.08625), (0, 0, 1, 0.5), **_RIGID_CONTACT)
    for name, size, pos in (("left_line", (1.37, 0.02, 0.001), (0, -0.7425, 0.01)),
                            ("centre_line", (1.37, 0.01, 0.001), (0, 0, 0.01)),
                            ("right_line", (1.37, 0.02, 0.001), (0, 0.7425, 0.01)),
                            ("far_end_line", (0.02, 0.7625, 0.001), (1.35, 0, 0.01)),
                            ("near_end_line", (0.02, 0.7625, 0.001), (-1.35, 0, 0.01))):
        _add_box(top, name, size, pos, (1, 1, 1, 1), contype=0, conaffinity=0)
    world.add_site(name="goal", pos=[0, 0, TABLE_HEIGHT], size=[0.02, 0.001, 0],
                   type=mujoco.mjtGeom.mjGEOM_CYLINDER, rgba=[1, 1, 0, 1])


def _add_arm(spec: mujoco.MjSpec) -> None:
    base = spec.worldbody.add_body(name="base_link", pos=[2.1, 0, 2.0], quat=[0, 0, 1, 0],
                                   mass=1.0, ipos=[0, 0, 0], inertia=[0.1, 0.1, 0.1])
    bodies = {"base_link": base}
    parent = base
    for (name, pos, quat, (ipos, iquat, mass, inertia), damping, _), joint_name, joint_range in zip(
            _LINKS, ARM_JOINT_NAMES, _JOINT_RANGES):
        body = parent.add_body(name=name, pos=list(pos), quat=list(quat), mass=mass,
                               ipos=list(ipos), iquat=list(iquat), inertia=list(inertia))
        body.add_joint(name=joint_name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
                       range=list(joint_range), limited=True, damping=damping)
        bodies[name] = body
        parent = body
    for index, (link, centre, quat, half) in enumerate(_LINK_BOXES):
        bodies[link].add_geom(name=f"{link}_collision_{index}", type=mujoco.mjtGeom.mjGEOM_BOX,
                              size=list(half), pos=list(centre), quat=list(quat), contype=0,
                              conaffinity=1, rgba=[0.75, 0.75, 0.78, 1])
    paddle = parent.add_body(name="paddle", pos=[0, 0, 0.26])
    rotate = [_HALF_SQRT2, 0, _HALF_SQRT2, 0]
    paddle.add_geom(name="bat", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.075, 0.005, 0],
                    quat=rotate, rgba=[1, 0, 0, 1], **_RIGID_CONTACT)
    paddle.add_geom(name="bat_back", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.0749, 0.0025, 0],
                    pos=[-0.0026, 0, 0], quat=rotate, rgba=[0, 1, 0, 1], **_RIGID_CONTACT)
    _add_box(paddle, "paddle_handle", (0.005, 0.01, 0.05), (0, 0, -0.08), (1, 1, 1, 1),
             **_RIGID_CONTACT)
    paddle.add_site(name="paddle_center", size=[0.005, 0.005, 0.005])
    for joint_name, (_, _, _, _, _, gear) in zip(ARM_JOINT_NAMES, _LINKS):
        spec.add_actuator(name=f"{joint_name}_motor", target=joint_name,
                          trntype=mujoco.mjtTrn.mjTRN_JOINT, gear=[gear, 0, 0, 0, 0, 0],
                          ctrlrange=[-1.0, 1.0], ctrllimited=True)


def _add_ball(spec: mujoco.MjSpec) -> None:
    ball = spec.worldbody.add_body(name="ball", pos=list(BALL_BODY_POS))
    for axis_name, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0]), ("z", [0, 0, 1])):
        ball.add_joint(name=f"ball_{axis_name}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
    ball.add_geom(name="ball", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.025, 0, 0], mass=0.1,
                  priority=1, solimp=[0.9, 0.95, 0.001, 0.5, 2.0], rgba=[1, 1, 0, 1],
                  **_BALL_CONTACT)


def build_table_tennis_model(width: int = 480, height: int = 480) -> mujoco.MjModel:
    """Compile the table tennis model: 10 position coordinates (7 arm joints, the ball's x, y, z),
    7 motors, geoms ``bat``, ``bat_back``, ``ball``, ``table_tennis_table``, ``floor``.

    Args:
        width: minimal offscreen framebuffer width (pixels) for rendering.
        height: minimal offscreen framebuffer height (pixels).
    """
    spec = mujoco.MjSpec()
    spec.modelname = "table_tennis"
    spec.compiler.degree = False
    spec.option.timestep = 0.002
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.iterations = 100
    spec.option.tolerance = 1e-8
    # the original's sphere-cylinder (ball-paddle) contacts came from libccd
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_NATIVECCD
    spec.visual.global_.offwidth = max(640, int(width))
    spec.visual.global_.offheight = max(480, int(height))
    _add_table(spec)
    _add_arm(spec)
    _add_ball(spec)
    spec.worldbody.add_camera(name="side", pos=[0.4, -3.2, 1.9], xyaxes=[1, 0, 0, 0, 0.45, 0.9])
    return spec.compile()
