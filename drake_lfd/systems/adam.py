"""The ADAM dual-arm robot in Drake: where its model is and how to add it.

ADAM (UC3M) is an RB-1 base with a fixed torso and two identical right-handed
UR3 (CB3) arms ending in flat palms. Its URDF, ``models/adam/adam.urdf``, is
generated from primitive shapes by :mod:`drake_lfd.authoring.adam_urdf`
(``models/adam/generate_adam_urdf.py`` runs it).
Models are found through ``package://drake_lfd_models/...`` URIs; this module
registers that package with a :class:`pydrake.multibody.parsing.PackageMap`.

Names other code relies on:

- frames ``left_tool0`` / ``right_tool0``: the DH flange (z out of the flange);
- frames ``left_tcp`` / ``right_tcp``: the palm-face centre, z along the palm
  normal pointing away from the arm (the grasp frame);
- frames ``left_base`` / ``right_base``: DH frame 0 of each arm (the mounting
  link yawed by pi);
- joints ``{side}_{shoulder_pan, shoulder_lift, elbow, wrist_1, wrist_2,
  wrist_3}_joint``, see :func:`arm_joint_names`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from drake_lfd.errors import DrakeLfdError
from drake_lfd.files import MODELS_ENV_VAR, models_dir

#: Name of the models package (``package://drake_lfd_models/...``).
MODELS_PACKAGE = "drake_lfd_models"
#: Environment variable that, if set, points at the models directory.
#: URL of the robot model.
ADAM_URL = f"package://{MODELS_PACKAGE}/adam/adam.urdf"
#: Root link of the robot; welded to the world by :func:`add_adam`.
ADAM_ROOT_LINK = "base_footprint"

ARM_SIDES = ("left", "right")
ARM_JOINT_SUFFIXES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1",
                      "wrist_2", "wrist_3")

#: Nominal posture (radians) of each arm: ready to take a box in front of
#: the body, palms level and facing each other 0.32 m apart at (0.38, +-0.16,
#: 0.82) in base_footprint, elbows out to the sides (the "hugging" elbow
#: family, which keeps the arms clear of the torso). The arms are identical,
#: not mirrored, and their mounts differ by a 180 deg turn about the
#: vertical, so mirror-image poses need different joint vectors. Found by IK
#: from random seeds (the family with the largest distance from singularity
#: for a box held in front of the chest), then placed below the rack and
#: above the table of the shipped scenes, where it is collision-free when the
#: box is elsewhere. It is the IK seed and posture-cost centre of
#: :mod:`drake_lfd.systems.dual_arm_ik`, and the initial posture of a
#: scenario that does not give ``initial_arm_q``.
ADAM_NOMINAL_ARM_Q = {
    "left": np.array([1.77, -1.38, 1.59, -1.97, -0.80, -1.30]),
    "right": np.array([1.37, -1.76, -1.59, -1.17, 0.80, -1.85]),
}
#: Nominal posture of both arms, ``left`` then ``right`` (12,).
ADAM_NOMINAL_Q = np.concatenate([ADAM_NOMINAL_ARM_Q["left"],
                                 ADAM_NOMINAL_ARM_Q["right"]])


def arm_joint_names(side):
    """Joint names of one arm, base to wrist.

    Parameters
    ----------
    side : {"left", "right"}

    Returns
    -------
    tuple of str
        e.g. ``("left_shoulder_pan_joint", ..., "left_wrist_3_joint")``.
    """
    check_side(side)
    return tuple(f"{side}_{suffix}_joint" for suffix in ARM_JOINT_SUFFIXES)


def tool0_frame_name(side):
    """Name of the DH flange frame of one arm (``"{side}_tool0"``)."""
    check_side(side)
    return f"{side}_tool0"


def tcp_frame_name(side):
    """Name of the palm grasp frame of one arm (``"{side}_tcp"``)."""
    check_side(side)
    return f"{side}_tcp"


def arm_base_frame_name(side):
    """Name of DH frame 0 of one arm (``"{side}_base"``)."""
    check_side(side)
    return f"{side}_base"


def check_side(side):
    """Raise DrakeLfdError unless ``side`` is ``"left"`` or ``"right"``."""
    if side not in ARM_SIDES:
        raise DrakeLfdError(f"side must be one of {ARM_SIDES}, got {side!r}")


def register_models_package(package_map):
    """Make ``package://drake_lfd_models/...`` resolvable in ``package_map``.

    Idempotent: a map that already knows the package at the same path is
    left as it is.

    Parameters
    ----------
    package_map : pydrake.multibody.parsing.PackageMap
        Usually ``parser.package_map()``.

    Returns
    -------
    pathlib.Path
        The models directory registered.
    """
    path = models_dir()
    if package_map.Contains(MODELS_PACKAGE):
        if Path(package_map.GetPath(MODELS_PACKAGE)).resolve() == \
                path.resolve():
            return path
        package_map.Remove(MODELS_PACKAGE)
    package_map.Add(MODELS_PACKAGE, str(path))
    return path


def resolve_model_url(url):
    """Local file path of a ``package://drake_lfd_models/...`` URL.

    Parameters
    ----------
    url : str

    Returns
    -------
    pathlib.Path

    Raises
    ------
    DrakeLfdError
        If the URL is not of the models package or the file is missing.
    """
    prefix = f"package://{MODELS_PACKAGE}/"
    if not url.startswith(prefix):
        raise DrakeLfdError(f"model url {url!r} must start with {prefix!r}")
    path = models_dir() / url[len(prefix):]
    if not path.is_file():
        raise DrakeLfdError(f"model url {url!r}: file {str(path)!r} is "
                            "missing")
    return path


def make_parser(plant):
    """A Parser for ``plant`` that knows the models package.

    Parameters
    ----------
    plant : pydrake.multibody.plant.MultibodyPlant

    Returns
    -------
    pydrake.multibody.parsing.Parser
    """
    parser = Parser(plant)
    register_models_package(parser.package_map())
    return parser


def add_adam(plant, parser=None, X_WB=None, name="adam"):
    """Add ADAM to ``plant`` and weld its base_footprint to the world.

    Parameters
    ----------
    plant : pydrake.multibody.plant.MultibodyPlant
        Not finalized.
    parser : pydrake.multibody.parsing.Parser, optional
        Parser of ``plant``; one is made if omitted.
    X_WB : pydrake.math.RigidTransform, optional
        Pose of base_footprint in the world (identity by default).
    name : str
        Model instance name.

    Returns
    -------
    pydrake.multibody.tree.ModelInstanceIndex
    """
    parser = parser or make_parser(plant)
    register_models_package(parser.package_map())
    resolve_model_url(ADAM_URL)
    parser.SetAutoRenaming(False)
    (instance,) = parser.AddModels(url=ADAM_URL)
    plant.RenameModelInstance(instance, name)
    plant.WeldFrames(plant.world_frame(),
                     plant.GetFrameByName(ADAM_ROOT_LINK, instance),
                     X_WB if X_WB is not None else RigidTransform())
    return instance


def arm_joint_indices(plant, instance, side):
    """Position indices (into the plant's q) of one arm's six joints.

    Parameters
    ----------
    plant : MultibodyPlant
        Finalized.
    instance : ModelInstanceIndex
        The ADAM instance.
    side : {"left", "right"}

    Returns
    -------
    numpy.ndarray of int, shape (6,)
    """
    return np.array([plant.GetJointByName(n, instance).position_start()
                     for n in arm_joint_names(side)])


def set_arm_positions(plant, context, instance, side, q_arm):
    """Write one arm's 6 joint angles into a plant context.

    Parameters
    ----------
    plant : MultibodyPlant
    context : Context
        The plant's context.
    instance : ModelInstanceIndex
    side : {"left", "right"}
    q_arm : array_like, shape (6,)
    """
    q_arm = np.asarray(q_arm, dtype=float)
    if q_arm.shape != (6,):
        raise DrakeLfdError(f"q_arm must have shape (6,), got {q_arm.shape}")
    q = plant.GetPositions(context).copy()
    q[arm_joint_indices(plant, instance, side)] = q_arm
    plant.SetPositions(context, q)


def load_adam_plant(time_step=0.0):
    """A finalized plant (no SceneGraph) holding ADAM alone.

    Handy for kinematics; for simulation use
    :func:`drake_lfd.systems.scenario.build_scene`.

    Parameters
    ----------
    time_step : float
        0 for continuous time, > 0 for a discrete plant.

    Returns
    -------
    plant : MultibodyPlant
    instance : ModelInstanceIndex
    """
    plant = MultibodyPlant(time_step)
    instance = add_adam(plant)
    plant.Finalize()
    return plant, instance


@dataclass(frozen=True)
class PalmPads:
    """The contact pads of a palm, as the URDF has them.

    ``span``: the pad centres lie within +-span of the palm centre along both
    palm axes, m; ``radius``: the pads' sphere radius, m; ``count``: pads per palm.
    """

    span: float
    radius: float
    count: int

    @property
    def extent(self) -> float:
        """Side of the square the pads cover, m."""
        return 2.0 * (self.span + self.radius)


def palm_pads(side="left") -> PalmPads:
    """Read one palm's contact pads from ``models/adam/adam.urdf`` (the collision spheres ``*_palm_link_pad_*``).

    The physical station's set-up checks use these, so they always match
    the model the plant is built from.

    Raises
    ------
    DrakeLfdError
        If the URDF has no pads for the palm, or they are not spheres of one size.
    """
    check_side(side)
    path = models_dir() / "adam" / "adam.urdf"
    link = ElementTree.parse(path).getroot().find(f"link[@name='{side}_palm_link']")
    pads = [] if link is None else [c for c in link.findall("collision")
                                    if c.get("name", "").startswith(f"{side}_palm_link_pad_")]
    radii, span = set(), 0.0
    for c in pads:
        sphere = c.find("geometry/sphere")
        if sphere is None:
            raise DrakeLfdError(f"{path}: palm pad {c.get('name')!r} is not a sphere")
        radii.add(float(sphere.get("radius")))
        xyz = [float(v) for v in c.find("origin").get("xyz").split()]
        span = max(span, abs(xyz[0]), abs(xyz[1]))
    if not pads or len(radii) != 1:
        raise DrakeLfdError(f"{path}: expected {side}_palm_link pads as spheres of one radius, got {len(pads)} "
                            f"pads with radii {sorted(radii)}")
    return PalmPads(span, radii.pop(), len(pads))


def control_plant_instance(plant=None):
    """``(plant, adam)`` of a run's ADAM-only control plant; a new one if ``plant`` is None.

    The systems that need ADAM's kinematics or dynamics but not the scene
    (the IK's forward kinematics and limits, the speed governor's Jacobians,
    the gravity compensation and the grasp's feed-forward) share one such
    plant, each with its own Context.

    Raises
    ------
    DrakeLfdError
        If ``plant`` is not finalized or has no model instance called ``adam``.
    """
    if plant is None:
        return load_adam_plant()
    if not isinstance(plant, MultibodyPlant) or not plant.is_finalized() or not plant.HasModelInstanceNamed("adam"):
        raise DrakeLfdError(f"plant: expected a finalized MultibodyPlant with an 'adam' model instance "
                            f"(load_adam_plant()), got {plant!r}")
    return plant, plant.GetModelInstanceByName("adam")


def load_adam_arm_plant(side, time_step=0.0):
    """A finalized plant of ADAM with only one arm's six joints free.

    The other arm's joints are removed and their links welded at zero angle:
    this arm's kinematics are unchanged, and solvers working on the plant
    (differential IK) see six variables instead of twelve.

    Returns
    -------
    plant : MultibodyPlant
    instance : ModelInstanceIndex
    """
    check_side(side)
    other = "right" if side == "left" else "left"
    plant = MultibodyPlant(time_step)
    instance = add_adam(plant)
    names = set(arm_joint_names(other))
    for index in list(plant.GetJointActuatorIndices()):
        actuator = plant.get_joint_actuator(index)
        if actuator.joint().name() in names:
            plant.RemoveJointActuator(actuator)
    for name in arm_joint_names(other):
        joint = plant.GetJointByName(name, instance)
        frame_parent, frame_child = joint.frame_on_parent(), joint.frame_on_child()
        plant.RemoveJoint(joint)
        plant.WeldFrames(frame_parent, frame_child, RigidTransform())
    plant.Finalize()
    return plant, instance


__all__ = [
    "load_adam_arm_plant",
    "ADAM_NOMINAL_ARM_Q", "ADAM_NOMINAL_Q", "ADAM_ROOT_LINK", "ADAM_URL",
    "ARM_JOINT_SUFFIXES", "ARM_SIDES", "MODELS_ENV_VAR", "MODELS_PACKAGE",
    "PalmPads", "add_adam", "arm_base_frame_name", "control_plant_instance", "palm_pads",
    "arm_joint_indices", "arm_joint_names", "check_side", "load_adam_plant",
    "make_parser", "models_dir", "register_models_package",
    "resolve_model_url", "set_arm_positions", "tcp_frame_name",
    "tool0_frame_name",
]
