"""Generate ``adam.urdf``: the ADAM dual-arm robot in primitive geometry.

ADAM is a Robotnik RB-1 base with a fixed torso and two identical right-handed
UR3 (CB3) arms, each ending in a flat palm for squeezing a box between the
arms. All numbers come from ``ADAM_MODEL.md`` (shared design notes); the
inertia of every link is computed from its primitive shapes (uniform density
per link, total mass from the UR3 datasheet), so geometry and dynamics agree.

Kinematic convention of the arms. Link ``i`` of an arm has the frame
``L_i = F_{i-1} * Rz(q_i)``, where ``F_k`` is the standard-DH frame ``k``.
Joint ``i`` therefore rotates about its own z axis, and its fixed origin is
the constant part of DH row ``i-1``: ``Tz(d) * Tx(a) * Rx(alpha)``. Joint 1's
origin is the yaw of pi between the mounting link and DH frame 0 (the
ROS-style UR description's convention). With this choice the URDF's forward
kinematics is the DH product exactly, not an approximation of it.

Run ``python models/adam/generate_adam_urdf.py`` (which calls :func:`main`) to rewrite
``models/adam/adam.urdf``; ``--check`` exits non-zero if the committed file is stale.
This module depends on numpy only.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from drake_lfd.authoring import write_or_check
from drake_lfd.files import models_dir

PI = math.pi

#: Standard DH table of the UR3 (CB3): rows (d, a, alpha), metres / radians.
UR3_DH = (
    (0.1519, 0.0, PI / 2),
    (0.0, -0.24365, 0.0),
    (0.0, -0.21325, 0.0),
    (0.11235, 0.0, PI / 2),
    (0.08535, 0.0, -PI / 2),
    (0.0819, 0.0, 0.0),
)

#: Arm joints: (name, position limit, velocity limit, effort, KP, KD).
UR3_JOINTS = (
    ("shoulder_pan", 2 * PI, 2.16, 330.0, 1600.0, 80.0),
    ("shoulder_lift", 2 * PI, 2.16, 330.0, 1600.0, 80.0),
    ("elbow", PI, 3.15, 150.0, 800.0, 40.0),
    ("wrist_1", 2 * PI, 3.2, 54.0, 200.0, 10.0),
    ("wrist_2", 2 * PI, 3.2, 54.0, 200.0, 10.0),
    ("wrist_3", 2 * PI, 3.2, 54.0, 80.0, 4.0),
)

#: Torso origin in base_footprint.
TORSO_XYZ = (-0.10, 0.0, 0.248)

#: Arm mounts in the torso frame: side -> (xyz, rpy).
ARM_MOUNTS = {
    "left": ((0.17, 0.1655, 0.954), (0.0, -3 * PI / 4, -PI / 2)),
    "right": ((0.17, -0.1655, 0.954), (0.0, -3 * PI / 4, PI / 2)),
}

#: Palm: plate 12 x 12 x 2 cm whose face is PALM_FACE_Z from the flange,
#: carrying a 3 x 3 grid of 1 cm (diameter) spheres whose tips are the tcp.
PALM_SIZE = (0.12, 0.12, 0.02)
PALM_PAD_RADIUS = 0.005
PALM_PAD_PITCH = 0.045
PALM_FACE_Z = 0.055
TCP_Z = PALM_FACE_Z + PALM_PAD_RADIUS
PALM_MASS = 0.4

#: Head camera (RealSense D435i): tilt-joint origin in base_footprint, the
#: downward tilt (fixed here at its default), optical-centre offset in the
#: tilted head frame.
HEAD_XYZ = (0.007, 0.0, 1.254)
HEAD_TILT = PI / 4
HEAD_OPTICAL_OFFSET = (0.115, 0.0, 0.03)

#: Contact parameters for the palms (the only robot geometry meant to touch
#: the carried object); the other robot geometry uses Drake's defaults.
PALM_FRICTION = 0.8
PALM_DISSIPATION = 10.0
#: Point-contact stiffness of palm shapes, N/m (used by point contact; the
#: default derived from the plant's penetration allowance is far softer).
PALM_POINT_STIFFNESS = 1e5
#: Whether the palm shapes are rigid-hydroelastic.  They are not: with
#: ``hydroelastic_with_fallback`` the nine pads then make nine point contacts
#: with the compliant box (nine SAP constraints instead of nine meshed contact
#: patches of tens of polygons each), which ran the physical carry 3.3x faster
#: at the same 1/60 s step, and with the squeeze as a force feed-forward and a
#: 1 mm press (not a deep press) slip and closed chain stayed close (default
#: run: 6.0 vs 6.2 mm, 3.0 vs 2.3 mm; benchmarks/bench_physical.py).  The box
#: stays compliant-hydroelastic against the table and shelf.
PALM_HYDROELASTIC = False

ALONG_X = (0.0, PI / 2, 0.0)
ALONG_Y = (PI / 2, 0.0, 0.0)
ZERO = (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------
# Primitive shapes and their inertias
# --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Shape:
    """A primitive shape placed in a link frame.

    Parameters
    ----------
    kind : {"box", "cylinder", "sphere"}
        Cylinders have their axis along the shape's local z.
    dims : tuple of float
        Box (size_x, size_y, size_z); cylinder (radius, length); sphere
        (radius,).
    xyz, rpy : tuple of float
        Pose of the shape in the link frame (URDF fixed-axis rpy).
    name : str
        Geometry name (prefixed by the link name in the URDF).
    collision, visual : bool
        Whether the shape is emitted as collision / visual geometry.
    massive : bool
        Whether the shape carries part of the link's mass.
    palm : bool
        Whether the collision gets the palm's contact properties.
    """

    kind: str
    dims: tuple
    xyz: tuple = ZERO
    rpy: tuple = ZERO
    name: str = "body"
    collision: bool = True
    visual: bool = True
    massive: bool = True
    palm: bool = False


def rpy_to_matrix(rpy):
    """Rotation matrix of URDF fixed-axis roll-pitch-yaw: Rz(y) Ry(p) Rx(r).

    Parameters
    ----------
    rpy : sequence of 3 floats
        Roll, pitch, yaw in radians.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
    """
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p),
                              math.sin(p), math.cos(y), math.sin(y))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def shape_volume(shape):
    """Volume of a primitive shape in m^3."""
    if shape.kind == "box":
        return float(np.prod(shape.dims))
    if shape.kind == "cylinder":
        radius, length = shape.dims
        return PI * radius**2 * length
    if shape.kind == "sphere":
        return 4.0 / 3.0 * PI * shape.dims[0] ** 3
    raise ValueError(f"shape {shape.name!r}: unknown kind {shape.kind!r}")


def shape_unit_inertia(shape):
    """Rotational inertia per unit mass about the shape's centre, own axes.

    Parameters
    ----------
    shape : Shape

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        Diagonal inertia divided by mass (m^2).
    """
    if shape.kind == "box":
        a, b, c = shape.dims
        return np.diag([b * b + c * c, a * a + c * c, a * a + b * b]) / 12.0
    if shape.kind == "cylinder":
        radius, length = shape.dims
        ixx = (3 * radius**2 + length**2) / 12.0
        return np.diag([ixx, ixx, radius**2 / 2.0])
    if shape.kind == "sphere":
        return np.eye(3) * 0.4 * shape.dims[0] ** 2
    raise ValueError(f"shape {shape.name!r}: unknown kind {shape.kind!r}")


def composite_inertia(shapes, mass):
    """Mass properties of a rigid union of primitives of uniform density.

    The mass is shared among the massive shapes in proportion to their
    volume; overlaps are counted twice (a small, conservative error for the
    nearly disjoint links here).

    Parameters
    ----------
    shapes : sequence of Shape
    mass : float
        Total mass of the link, kg.

    Returns
    -------
    com : numpy.ndarray, shape (3,)
        Centre of mass in the link frame.
    inertia : numpy.ndarray, shape (3, 3)
        Rotational inertia about the centre of mass, link axes (kg m^2).
    """
    massive = [s for s in shapes if s.massive]
    if not massive or mass <= 0:
        raise ValueError("a link needs positive mass and a massive shape")
    volumes = np.array([shape_volume(s) for s in massive])
    masses = mass * volumes / volumes.sum()
    centres = np.array([s.xyz for s in massive], dtype=float)
    com = masses @ centres / mass
    inertia = np.zeros((3, 3))
    for shape, m, centre in zip(massive, masses, centres):
        rot = rpy_to_matrix(shape.rpy)
        inertia += m * rot @ shape_unit_inertia(shape) @ rot.T
        r = centre - com
        inertia += m * (r @ r * np.eye(3) - np.outer(r, r))  # parallel axis
    return com, inertia


# --------------------------------------------------------------------------
# The robot's parts
# --------------------------------------------------------------------------


@dataclasses.dataclass
class Link:
    """A URDF link: name, mass (kg), shapes and material name."""

    name: str
    mass: float
    shapes: list
    material: str


@dataclasses.dataclass
class Joint:
    """A URDF joint; ``limits`` is (lower, upper, velocity, effort) or None."""

    name: str
    kind: str
    parent: str
    child: str
    xyz: tuple = ZERO
    rpy: tuple = ZERO
    limits: tuple | None = None
    gains: tuple | None = None


@dataclasses.dataclass
class Frame:
    """A Drake ``<frame>`` fixed to a link."""

    name: str
    link: str
    xyz: tuple = ZERO
    rpy: tuple = ZERO


def base_and_torso():
    """Links and joints of the RB-1 base and the fixed torso.

    Returns
    -------
    links : list of Link
    joints : list of Joint
    """
    wheel = 0.0762
    base = Link("base_footprint", 60.0, [
        Shape("box", (0.50, 0.50, 0.22), (0.0, 0.0, 0.133), name="body"),
        Shape("cylinder", (wheel, 0.04), (0.0, 0.218, wheel), ALONG_Y,
              name="left_wheel"),
        Shape("cylinder", (wheel, 0.04), (0.0, -0.218, wheel), ALONG_Y,
              name="right_wheel"),
    ], "rb1_grey")
    torso = Link("torso_link", 25.0, [
        Shape("box", (0.26, 0.38, 0.574), (0.0, 0.0, 0.292), name="base"),
        Shape("box", (0.335, 0.19, 0.332), (0.0485, 0.0, 0.745),
              name="chest"),
        Shape("box", (0.103, 0.19, 0.103), (0.1645, 0.0, 0.9495),
              name="shoulders"),
    ], "torso_white")
    head_in_torso = tuple(h - t for h, t in zip(HEAD_XYZ, TORSO_XYZ))
    head = Link("head_camera_link", 0.3, [
        Shape("box", (0.025, 0.09, 0.025), HEAD_OPTICAL_OFFSET,
              name="d435i", collision=False),
    ], "camera_black")
    joints = [
        Joint("torso_joint", "fixed", "base_footprint", "torso_link",
              TORSO_XYZ),
        # The real head has a tilt joint (0..pi/2, pitching the camera
        # down); here it is fixed at its default so the robot has exactly the
        # 12 arm degrees of freedom. With x forward and z up, pitching the
        # view (x) down by theta is Ry(+theta); models/cameras' YAML agrees.
        Joint("head_tilt_joint", "fixed", "torso_link", "head_camera_link",
              head_in_torso, (0.0, HEAD_TILT, 0.0)),
    ]
    return [base, torso, head], joints


def arm_link_shapes():
    """Primitive shapes of the mounting link and the six UR3 links.

    Returns
    -------
    list of (str, float, list of Shape)
        (link suffix, mass, shapes), in chain order from the mounting link.
    """
    d1, a2, a3, d4 = UR3_DH[0][0], UR3_DH[1][1], UR3_DH[2][1], UR3_DH[3][0]
    d5, d6 = UR3_DH[4][0], UR3_DH[5][0]
    # Lateral offsets of the physical UR3 tubes along the parallel joint
    # axes (shoulder offset 0.1198, elbow offset -0.0925); only geometry.
    upper_arm_z, forearm_z = 0.1198, 0.1198 - 0.0925
    return [
        ("base_link", 2.0, [
            Shape("cylinder", (0.06, 0.086), (0.0, 0.0, 0.043))]),
        ("shoulder_link", 2.0, [
            Shape("cylinder", (0.06, 0.066), (0.0, 0.0, 0.119)),
            Shape("cylinder", (0.06, 0.14), (0.0, -0.05, d1), ALONG_Y,
                  name="lift_housing")]),
        ("upper_arm_link", 3.42, [
            Shape("cylinder", (0.045, abs(a2)), (a2 / 2, 0.0, upper_arm_z),
                  ALONG_X)]),
        ("forearm_link", 1.26, [
            Shape("cylinder", (0.05, 0.11), (0.0, 0.0, 0.075),
                  name="elbow_housing"),
            Shape("cylinder", (0.04, abs(a3)), (a3 / 2, 0.0, forearm_z),
                  ALONG_X)]),
        ("wrist_1_link", 0.8, [
            Shape("cylinder", (0.045, 0.10), (0.0, 0.0, d4 - 0.05))]),
        ("wrist_2_link", 0.8, [
            Shape("cylinder", (0.04, 0.09), (0.0, 0.0, d5 / 2 + 0.0027))]),
        ("wrist_3_link", 0.35, [
            Shape("cylinder", (0.04, d6 - 0.04), (0.0, 0.0,
                                                   (d6 + 0.04) / 2))]),
    ]


def palm_shapes():
    """Shapes of a palm, in the palm link frame (= tool0)."""
    sx, sy, sz = PALM_SIZE
    shapes = [
        Shape("cylinder", (0.03, PALM_FACE_Z - sz), (0.0, 0.0,
              (PALM_FACE_Z - sz) / 2), name="stem"),
        Shape("box", PALM_SIZE, (0.0, 0.0, PALM_FACE_Z - sz / 2),
              name="plate", palm=True),
    ]
    for i in (-1, 0, 1):
        for j in (-1, 0, 1):
            shapes.append(Shape(
                "sphere", (PALM_PAD_RADIUS,),
                (i * PALM_PAD_PITCH, j * PALM_PAD_PITCH, PALM_FACE_Z),
                name=f"pad_{i + 1}{j + 1}", massive=False, palm=True))
    return shapes


def arm(side):
    """Links, joints and frames of one UR3 arm with its palm.

    Parameters
    ----------
    side : {"left", "right"}

    Returns
    -------
    links : list of Link
    joints : list of Joint
    frames : list of Frame
    """
    mount_xyz, mount_rpy = ARM_MOUNTS[side]
    parts = arm_link_shapes()
    links = [Link(f"{side}_{suffix}", mass, shapes, "ur_blue")
             for suffix, mass, shapes in parts]
    joints = [Joint(f"{side}_arm_mount_joint", "fixed", "torso_link",
                    links[0].name, mount_xyz, mount_rpy)]
    # Joint i's origin is the fixed part of DH row i-1 (see module doc);
    # joint 1's is the yaw of pi from the mounting link to DH frame 0.
    origins = [((0.0, 0.0, 0.0), (0.0, 0.0, PI))]
    for d, a, alpha in UR3_DH[:-1]:
        origins.append(((a, 0.0, d), (alpha, 0.0, 0.0)))
    for k, (name, qmax, vmax, effort, kp, kd) in enumerate(UR3_JOINTS):
        xyz, rpy = origins[k]
        joints.append(Joint(
            f"{side}_{name}_joint", "revolute", links[k].name,
            links[k + 1].name, xyz, rpy, (-qmax, qmax, vmax, effort),
            (kp, kd)))
    d6 = UR3_DH[5][0]
    palm = Link(f"{side}_palm_link", PALM_MASS, palm_shapes(), "palm_grey")
    joints.append(Joint(f"{side}_palm_joint", "fixed", links[-1].name,
                        palm.name, (0.0, 0.0, d6)))
    frames = [Frame(f"{side}_base", links[0].name, (0.0, 0.0, 0.0),
                    (0.0, 0.0, PI)),
              Frame(f"{side}_tool0", links[-1].name, (0.0, 0.0, d6)),
              Frame(f"{side}_tcp", palm.name, (0.0, 0.0, TCP_Z))]
    return links + [palm], joints, frames


# --------------------------------------------------------------------------
# URDF text
# --------------------------------------------------------------------------

MATERIALS = {
    "rb1_grey": (0.35, 0.35, 0.38, 1.0),
    "torso_white": (0.85, 0.85, 0.85, 1.0),
    "camera_black": (0.1, 0.1, 0.1, 1.0),
    "ur_blue": (0.55, 0.68, 0.80, 1.0),
    "palm_grey": (0.25, 0.25, 0.25, 1.0),
}


def fmt(values):
    """Space-separated floats, shortest round-trip form (exact, stable)."""
    return " ".join(repr(round(float(v), 15) + 0.0) for v in values)


def geometry_xml(shape):
    """The ``<geometry>`` element of a shape."""
    if shape.kind == "box":
        return f'<geometry><box size="{fmt(shape.dims)}"/></geometry>'
    if shape.kind == "cylinder":
        r, length = shape.dims
        return (f'<geometry><cylinder radius="{fmt([r])}" '
                f'length="{fmt([length])}"/></geometry>')
    return f'<geometry><sphere radius="{fmt(shape.dims)}"/></geometry>'


def palm_proximity_xml(shape):
    """Drake contact properties for a palm collision shape."""
    hint = ""
    if PALM_HYDROELASTIC and shape.kind == "sphere":
        # Rigid hydroelastic spheres are meshed; the hint sets the edge size.
        hint = f'<drake:mesh_resolution_hint value="{PALM_PAD_RADIUS}"/>'
    hydro = "<drake:rigid_hydroelastic/>" if PALM_HYDROELASTIC else ""
    return (f"<drake:proximity_properties>{hydro}"
            f"{hint}<drake:mu_dynamic value=\"{PALM_FRICTION}\"/>"
            f"<drake:mu_static value=\"{PALM_FRICTION}\"/>"
            "<drake:point_contact_stiffness "
            f"value=\"{PALM_POINT_STIFFNESS:g}\"/>"
            "<drake:hunt_crossley_dissipation "
            f"value=\"{PALM_DISSIPATION}\"/></drake:proximity_properties>")


def link_xml(link):
    """The ``<link>`` element: inertial, visuals and collisions."""
    com, inertia = composite_inertia(link.shapes, link.mass)
    i = inertia
    lines = [f'  <link name="{link.name}">',
             "    <inertial>",
             f'      <origin xyz="{fmt(com)}" rpy="0 0 0"/>',
             f'      <mass value="{fmt([link.mass])}"/>',
             f'      <inertia ixx="{i[0, 0]:.9g}" ixy="{i[0, 1]:.9g}" '
             f'ixz="{i[0, 2]:.9g}" iyy="{i[1, 1]:.9g}" iyz="{i[1, 2]:.9g}" '
             f'izz="{i[2, 2]:.9g}"/>',
             "    </inertial>"]
    for s in link.shapes:
        origin = f'<origin xyz="{fmt(s.xyz)}" rpy="{fmt(s.rpy)}"/>'
        if s.visual:
            lines.append(f'    <visual name="{link.name}_{s.name}">{origin}'
                         f'{geometry_xml(s)}<material name="{link.material}"'
                         "/></visual>")
        if s.collision:
            props = palm_proximity_xml(s) if s.palm else ""
            lines.append(f'    <collision name="{link.name}_{s.name}">'
                         f"{origin}{geometry_xml(s)}{props}</collision>")
    lines.append("  </link>")
    return "\n".join(lines)


def joint_xml(joint):
    """The ``<joint>`` element (and its ``<transmission>`` if actuated)."""
    lines = [f'  <joint name="{joint.name}" type="{joint.kind}">',
             f'    <parent link="{joint.parent}"/>',
             f'    <child link="{joint.child}"/>',
             f'    <origin xyz="{fmt(joint.xyz)}" rpy="{fmt(joint.rpy)}"/>']
    if joint.limits is not None:
        lo, hi, vel, eff = joint.limits
        lines.append('    <axis xyz="0 0 1"/>')
        lines.append(f'    <limit lower="{fmt([lo])}" upper="{fmt([hi])}" '
                     f'velocity="{fmt([vel])}" effort="{fmt([eff])}"/>')
    lines.append("  </joint>")
    if joint.gains is not None:
        kp, kd = joint.gains
        base = joint.name.removesuffix("_joint")
        lines += [
            f'  <transmission name="{base}_transmission">',
            "    <type>transmission_interface/SimpleTransmission</type>",
            f'    <joint name="{joint.name}">',
            "      <hardwareInterface>hardware_interface/EffortJointInterface"
            "</hardwareInterface>",
            "    </joint>",
            f'    <actuator name="{base}_motor">',
            f'      <drake:controller_gains p="{fmt([kp])}" d="{fmt([kd])}"/>',
            "    </actuator>",
            "  </transmission>"]
    return "\n".join(lines)


def filter_group_xml(name, link_names):
    """A Drake collision filter group whose members ignore each other."""
    members = "\n".join(f'    <drake:member link="{n}"/>' for n in link_names)
    return (f'  <drake:collision_filter_group name="{name}">\n{members}\n'
            f'    <drake:ignored_collision_filter_group name="{name}"/>\n'
            "  </drake:collision_filter_group>")


def collision_filters_xml(links):
    """Collision filters: what the primitive model may overlap by design.

    Links of one arm (and its palm) overlap at the joints, and the body, the
    mounting links and the shoulders overlap at the mounts; those pairs are
    filtered. The two arms against each other, and the upper arms, forearms,
    wrists and palms against the body, stay checked, so dual-arm poses that
    cross the arms or pass through the torso are seen as collisions.
    """
    names = [link.name for link in links]
    body = [n for n in names if not n.startswith(("left_", "right_"))]
    body += [f"{side}_{suffix}" for side in ("left", "right")
             for suffix in ("base_link", "shoulder_link")]
    groups = [filter_group_xml("body", body)]
    for side in ("left", "right"):
        groups.append(filter_group_xml(
            f"{side}_arm", [n for n in names if n.startswith(f"{side}_")]))
    return "\n".join(groups)


def build_urdf():
    """The full text of ``adam.urdf``."""
    links, joints = base_and_torso()
    frames = [Frame("head_camera_optical", "head_camera_link",
                    HEAD_OPTICAL_OFFSET, (-PI / 2, 0.0, -PI / 2))]
    for side in ("left", "right"):
        arm_links, arm_joints, arm_frames = arm(side)
        links += arm_links
        joints += arm_joints
        frames += arm_frames
    out = ['<?xml version="1.0"?>',
           "<!-- Generated by generate_adam_urdf.py; do not edit by hand. -->",
           '<robot name="adam" xmlns:drake="http://drake.mit.edu">']
    for name, rgba in MATERIALS.items():
        out.append(f'  <material name="{name}"><color rgba="{fmt(rgba)}"/>'
                   "</material>")
    out += [link_xml(link) for link in links]
    out += [joint_xml(joint) for joint in joints]
    out += [f'  <frame name="{f.name}" link="{f.link}" xyz="{fmt(f.xyz)}" '
            f'rpy="{fmt(f.rpy)}"/>' for f in frames]
    out.append(collision_filters_xml(links))
    out.append("</robot>")
    return "\n".join(out) + "\n"


def main(argv=None):
    """Write (or, with ``--check``, verify) ``adam.urdf``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path,
                        default=models_dir() / "adam" / "adam.urdf")
    parser.add_argument("--check", action="store_true",
                        help="fail if the output file differs from the model")
    args = parser.parse_args(argv)
    return write_or_check(args.output, build_urdf(), args.check, "models/adam/generate_adam_urdf.py")


if __name__ == "__main__":
    sys.exit(main())
