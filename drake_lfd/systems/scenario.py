"""Scenes as data: the scenario YAML, its dataclasses and :func:`build_scene`.

A scenario says which fixed models to add and where they are welded (table,
shelf: Drake's own model directives, ``directives``), where the robot stands
and its initial arm posture, the carried box (size, mass, contact
parameters), the box's pick pose on the table, the shelf slots it may be
placed in, the grasp (how far the palms press into the box), the carry path
and the simulation settings (Drake's ``MultibodyPlantConfig``: time step,
contact model).  :func:`populate_scene` is the one place a scene is
assembled.  A new scene is a new YAML file, not new code; the default is
``models/scenarios/box_shelf.yaml``.

Conventions: poses are ``xyz`` (m) plus ``rpy_deg`` (fixed-axis roll, pitch,
yaw in degrees); the directives' ``X_PC`` are Drake's (``translation`` in m,
``rotation: !Rpy {deg: [...]}``). The box frame ``O`` is at
the box centre; its ``y`` axis is the *width* across which the palms squeeze
it, so ``size`` is ``[depth_x, width_y, height_z]``. Slot and pick poses are
box-centre poses in the world frame, with the box resting on its support.
"""


import copy
import dataclasses
import typing
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed
from pydrake.geometry import AddCompliantHydroelasticProperties, AddContactMaterial, Box, ProximityProperties
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import ModelDirective, ModelDirectives, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import SpatialInertia

from drake_lfd.errors import DrakeLfdError
from drake_lfd.repair import RepairSettings
from drake_lfd.systems.adam import (
    ADAM_NOMINAL_ARM_Q,
    ARM_SIDES,
    add_adam,
    arm_base_frame_name,
    arm_joint_names,
    make_parser,
    models_dir,
    resolve_model_url,
    tcp_frame_name,
    tool0_frame_name,
)

#: Contact models accepted by MultibodyPlantConfig.contact_model.
CONTACT_MODELS = ("point", "hydroelastic", "hydroelastic_with_fallback")
#: Discrete solvers accepted by MultibodyPlantConfig.
CONTACT_APPROXIMATIONS = ("", "tamsi", "sap", "similar", "lagged")


class ScenarioError(DrakeLfdError):
    """A scenario file or field is missing or wrong (names both)."""


@dataclasses.dataclass
class Pose:
    """A pose: translation ``xyz`` (m), fixed-axis ``rpy_deg`` (degrees)."""

    xyz: list[float] = dataclasses.field(
        default_factory=lambda: [0.0, 0.0, 0.0])
    rpy_deg: list[float] = dataclasses.field(
        default_factory=lambda: [0.0, 0.0, 0.0])

    def to_rigid_transform(self):
        """The pose as a :class:`pydrake.math.RigidTransform`."""
        rpy = RollPitchYaw(np.deg2rad(self.rpy_deg))
        return RigidTransform(rpy, np.asarray(self.xyz, dtype=float))

    def validate(self, where):
        """Raise ScenarioError naming ``where`` unless both are 3-vectors."""
        for name in ("xyz", "rpy_deg"):
            values = getattr(self, name)
            if len(values) != 3 or not np.all(np.isfinite(values)):
                raise ScenarioError(f"{where}.{name} must be 3 finite "
                                    f"numbers, got {values}")


@dataclasses.dataclass
class BoxSpec:
    """The carried box: a uniform solid with compliant hydroelastic contact.

    Attributes
    ----------
    size : list of float
        ``[depth_x, width_y, height_z]`` in m; the palms squeeze across y.
    mass : float
        kg.
    friction : float
        Coulomb friction (static = dynamic).
    hydroelastic_modulus : float
        Pa; the box is the compliant side of palm/box and box/table contact.
    dissipation : float
        Hunt-Crossley dissipation, s/m.
    point_stiffness : float
        Point-contact stiffness, N/m (used where point contact applies).
    resolution_hint : float
        Edge length of the box's hydroelastic mesh, m.
    color : list of float
        RGBA for illustration.
    """

    size: list[float] = dataclasses.field(
        default_factory=lambda: [0.20, 0.20, 0.15])
    mass: float = 1.0
    friction: float = 0.8
    hydroelastic_modulus: float = 1e6
    dissipation: float = 10.0
    point_stiffness: float = 1e5
    resolution_hint: float = 0.02
    color: list[float] = dataclasses.field(
        default_factory=lambda: [0.75, 0.55, 0.3, 1.0])

    @property
    def width(self):
        """Width across which the palms squeeze (size along y), m."""
        return float(self.size[1])


@dataclasses.dataclass
class Slot:
    """A named place for the box: its centre pose in the world, at rest."""

    name: str = ""
    X_WO: Pose = dataclasses.field(default_factory=Pose)


@dataclasses.dataclass
class GraspSpec:
    """How the palms hold the box.

    Attributes
    ----------
    press_depth : float
        How far each palm target lies inside the box face, m (the squeeze).
    palm_roll_deg : float
        Rotation of both palms about their normals, degrees; 0 puts each
        tcp's x axis along the box's x (depth) axis.
    approach_clearance : float
        Gap between each palm and its box face before grasping and after
        releasing, m.
    squeeze_force : float
        Physical runs: the force each palm adds towards the other while the
        box is held, N (a joint-torque feed-forward J^T f on top of the PD's
        press); 0 squeezes by the press depth alone.
    payload_compensation : bool
        Physical runs: while the box is lifted, each arm's feed-forward also
        carries half the box's weight (the box's mass is known).
    carry_speed_limit : float
        Physical runs: the largest palm speed while the box is held, m/s
        (the speed governor slows the motion to it; 0: no limit).  Friction,
        not a latch, holds the box: the faster the carry, the more it slips.
    """

    press_depth: float = 0.004
    palm_roll_deg: float = 0.0
    approach_clearance: float = 0.06
    squeeze_force: float = 0.0
    payload_compensation: bool = False
    carry_speed_limit: float = 0.0


@dataclasses.dataclass
class TransportSpec:
    """The carry path from the pick pose to a slot, as the demo teacher moves.

    The box is lifted ``lift`` off the table while pulled back to x =
    ``carry_x`` (in front of the rack, where the arms clear its boards),
    carried at that x to ``carry_above_slot`` above the slot, slid in and
    set down.
    """

    lift: float = 0.03
    carry_x: float = 0.29
    carry_above_slot: float = 0.015


def default_plant_config():
    """The scenarios' default plant settings (Drake's own :class:`MultibodyPlantConfig`).

    For point contact use ``lagged``, not ``sap`` (SAP's near-rigid
    regularization lets a resting box sink into its support;
    ``docs/physical_station.md``).
    """
    return MultibodyPlantConfig(time_step=0.004, contact_model="hydroelastic_with_fallback",
                                discrete_contact_approximation="sap", penetration_allowance=0.001)


@dataclasses.dataclass
class ArmPosture:
    """Joint angles of both arms, radians, base to wrist.

    An empty list stands for that arm's :data:`ADAM_NOMINAL_ARM_Q`.
    """

    left: list[float] = dataclasses.field(default_factory=list)
    right: list[float] = dataclasses.field(default_factory=list)

    def arm_q(self, side):
        """The 6 angles of one arm as an array."""
        values = getattr(self, side)
        return (np.array(values, dtype=float) if values
                else ADAM_NOMINAL_ARM_Q[side].copy())

    def q(self):
        """Both arms, left then right, shape (12,)."""
        return np.concatenate([self.arm_q(side) for side in ARM_SIDES])


@dataclasses.dataclass
class ClearanceSpec:
    """A scenario's ``clearance`` block: how plans are checked and repaired.

    Attributes
    ----------
    enabled : bool
        Check and repair each adaptation (the run's ``--no-repair`` turns the
        repair off; the check and the summary keys stay).
    margin : float
        Clearance the run must keep, m (the plans are repaired to it plus
        ``tracking_allowance``).
    window : list of str
        The skill's via-points between which the box and both palms are checked
        (the carry: between the support the box leaves and the rack it enters;
        at those the via-points put hands and box next to a support by design).
    grid_spacing : float
        Step of the scene's distance grid, m.
    grid_padding : float
        How far the grid reaches beyond the plans' positions, m.
    tracking_allowance : float
        What execution takes off a plan's clearance (the arms' tracking error
        and the box moving in the palms), m: the plans are repaired to
        ``margin + tracking_allowance`` so that the run itself keeps ``margin``
        (``docs/clearance.md`` has the measured error it is set from).  0 holds
        the plans, not the run, to the margin.
    max_rounds, per_round, min_separation, via_gap, overshoot, max_detour
        :class:`~drake_lfd.repair.RepairSettings`.

    Unset, the repair's fields (and ``margin``, ``tracking_allowance``) are
    :class:`~drake_lfd.repair.RepairSettings`' defaults: one set of numbers.
    """

    enabled: bool = True
    margin: float = RepairSettings.margin
    window: list[str] = dataclasses.field(default_factory=lambda: ["lifted", "in_front"])
    grid_spacing: float = 0.015
    grid_padding: float = 0.1
    # The repair's settings: their defaults are RepairSettings' own (one place), under the block's names.
    max_rounds: int = RepairSettings.max_rounds
    per_round: int = RepairSettings.per_round
    min_separation: float = RepairSettings.min_separation
    via_gap: float = RepairSettings.via_gap
    overshoot: float = RepairSettings.overshoot
    max_detour: float = RepairSettings.max_detour
    tracking_allowance: float = RepairSettings.allowance

    #: RepairSettings' field -> this block's key, where they differ
    _RENAMED = {"allowance": "tracking_allowance"}

    def settings(self) -> RepairSettings:
        """The block's :class:`~drake_lfd.repair.RepairSettings` (every field of it, by name)."""
        return RepairSettings(**{f.name: getattr(self, self._RENAMED.get(f.name, f.name))
                                 for f in dataclasses.fields(RepairSettings)})

    def validate(self, where: str) -> None:
        try:
            self.settings()
        except DrakeLfdError as e:
            raise ScenarioError(f"{where}: {e}") from None
        if not (np.isfinite(self.grid_spacing) and 0.001 <= self.grid_spacing <= 0.1):
            raise ScenarioError(f"{where}: clearance.grid_spacing must be between 0.001 and 0.1 m, got "
                                f"{self.grid_spacing}")
        if not (np.isfinite(self.grid_padding) and self.grid_padding > 0):
            raise ScenarioError(f"{where}: clearance.grid_padding must be > 0 m, got {self.grid_padding}")
        if len(self.window) != 2:
            raise ScenarioError(f"{where}: clearance.window must name two via-points, got {self.window}")


@dataclasses.dataclass
class Scenario:
    """A whole scene: robot, fixed models, box, places, grasp, simulation.

    ``directives`` are Drake's model directives (``add_model``, ``add_weld``,
    ...: which fixed models, welded where) and ``simulation`` Drake's
    ``MultibodyPlantConfig``.  Load with :func:`load_scenario`; see the
    module docstring for the conventions. ``X_WRobot`` is the pose of ADAM's base_footprint and
    ``initial_arm_q`` the arms' posture in the scene's default state (chosen
    clear of the box, the table and the rack).
    """

    X_WRobot: Pose = dataclasses.field(default_factory=Pose)
    initial_arm_q: ArmPosture = dataclasses.field(
        default_factory=ArmPosture)
    directives: list[ModelDirective] = dataclasses.field(default_factory=list)
    box: BoxSpec = dataclasses.field(default_factory=BoxSpec)
    pick: Slot = dataclasses.field(default_factory=lambda: Slot(name="pick"))
    slots: list[Slot] = dataclasses.field(default_factory=list)
    grasp: GraspSpec = dataclasses.field(default_factory=GraspSpec)
    transport: TransportSpec = dataclasses.field(
        default_factory=TransportSpec)
    simulation: MultibodyPlantConfig = dataclasses.field(
        default_factory=default_plant_config)
    #: the goal schedule a run of this scene uses when given none (``SLOT[+mods]@TIME``, comma-separated)
    goals: str = ""
    clearance: ClearanceSpec = dataclasses.field(default_factory=ClearanceSpec)
    source: str = ""

    @property
    def fixed_model_names(self):
        """The model instance names the ``directives`` add (table, shelf, ...)."""
        return [d.add_model.name for d in self.directives if d.add_model is not None]

    def slot(self, name):
        """The slot called ``name`` (the pick place is called ``pick``)."""
        if name == self.pick.name:
            return self.pick
        for slot in self.slots:
            if slot.name == name:
                return slot
        known = [self.pick.name] + [s.name for s in self.slots]
        raise ScenarioError(f"{self.source}: no slot {name!r}; slots are "
                            f"{known}")


def carry_waypoints(scenario, slot, in_front=None):
    """Box-centre poses along the carry from the pick pose to a slot.

    The one implementation of the carry path (the goal keyframes of
    :func:`drake_lfd.systems.wiring.goal_keyframes` are these poses).

    Parameters
    ----------
    scenario : Scenario
    slot : str or pydrake.math.RigidTransform
        A slot name, or any slot pose (e.g. a slot turned about the vertical).
    in_front : str or pydrake.math.RigidTransform, optional
        Where the box is carried in front of the rack: its orientation and
        sideways position there (default: the slot's).  For a slot turned or
        shifted from a named one, the box is carried in front of the named
        slot as demonstrated and turned and shifted while it slides in: in
        front of the rack the box passes close to the shoulders, and a turn or
        a sideways shift there swings its corners into an upper arm; sliding
        in, it moves away from them.

    Returns
    -------
    list of pydrake.math.RigidTransform
        ``[pick, lifted, in_front, above_slot, slot]``: lifted off the table
        and pulled back to ``transport.carry_x``; carried at that x to
        ``carry_above_slot`` above the slot; slid in over it; set down. The
        box keeps the pick orientation until ``in_front``, then the slot's.
    """
    def pose(place):
        return place if isinstance(place, RigidTransform) else scenario.slot(place).X_WO.to_rigid_transform()

    X_pick, X_slot = scenario.pick.X_WO.to_rigid_transform(), pose(slot)
    X_front = X_slot if in_front is None else pose(in_front)
    path = scenario.transport
    p_pick, p_slot = X_pick.translation(), X_slot.translation()
    z_carry = p_slot[2] + path.carry_above_slot
    return [
        X_pick,
        RigidTransform(X_pick.rotation(),
                       [path.carry_x, p_pick[1], p_pick[2] + path.lift]),
        RigidTransform(X_front.rotation(), [path.carry_x, X_front.translation()[1], z_carry]),
        RigidTransform(X_slot.rotation(), [p_slot[0], p_slot[1], z_carry]),
        X_slot,
    ]


def default_scenario_path():
    """Path of ``models/scenarios/box_shelf.yaml``."""
    return models_dir() / "scenarios" / "box_shelf.yaml"


def load_scenario(path=None):
    """Load and validate a scenario YAML file.

    Parameters
    ----------
    path : str or pathlib.Path, optional
        The file; ``models/scenarios/box_shelf.yaml`` if omitted. A bare
        name such as ``"box_shelf_wide"`` is looked up in
        ``models/scenarios/``.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        If the file is missing, is not valid YAML for the schema (unknown or
        mistyped field), or a field has a bad value; the message names the
        file and the field.
    """
    path = resolve_scenario_path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ScenarioError(f"scenario file {str(path)!r}: cannot be read "
                            f"({err.strerror})") from err
    except UnicodeDecodeError as err:
        raise ScenarioError(f"scenario file {str(path)!r}: expected YAML text, but byte {err.start} is not "
                            "UTF-8 (a binary file?)") from None
    if "\0" in text:
        raise ScenarioError(f"scenario file {str(path)!r}: expected YAML text, but it contains NUL bytes "
                            "(a binary file?)")
    if not text.strip():
        raise ScenarioError(f"scenario file {str(path)!r}: expected a YAML mapping of the scenario's fields, "
                            "but the file is empty")
    try:
        raw = load_raw_yaml(text)
    except yaml.YAMLError as err:
        raise ScenarioError(f"scenario file {str(path)!r} is not valid "
                            f"YAML: {err}") from err
    if not isinstance(raw, dict):
        raise ScenarioError(f"scenario file {str(path)!r}: expected a YAML mapping of the scenario's fields, "
                            f"got {type(raw).__name__}")
    problem = schema_mismatch(Scenario, raw)
    if problem:
        raise ScenarioError(f"scenario file {str(path)!r}: {problem}")
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text)
    except (RuntimeError, ValueError) as err:
        raise ScenarioError(f"scenario file {str(path)!r}: {err}") from err
    scenario.source = str(path)
    validate_scenario(scenario)
    return scenario


def resolve_scenario_path(path):
    """File of a scenario given as a path, a bare name, or None (default)."""
    if path is None:
        return default_scenario_path()
    path = Path(path)
    if not path.suffix and path.parent == Path("."):
        path = models_dir() / "scenarios" / f"{path.name}.yaml"
    if not path.is_file():
        raise ScenarioError(f"scenario file {str(path)!r} does not exist")
    return path


class _TaggedSafeLoader(yaml.SafeLoader):
    """``yaml.safe_load`` that reads Drake's tagged values (``!Rpy {deg: [...]}``) as plain data."""


def _plain(loader, suffix, node):
    if isinstance(node, yaml.MappingNode):
        return loader.construct_mapping(node, deep=True)
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node, deep=True)
    return loader.construct_scalar(node)


_TaggedSafeLoader.add_multi_constructor("!", _plain)


def load_raw_yaml(text):
    """The YAML ``text`` as plain Python data (Drake's ``!Tag`` values read as their contents)."""
    return yaml.load(text, Loader=_TaggedSafeLoader)


def _schema_fields(schema):
    """{name: type} of a dataclass or of one of Drake's config structs (``__fields__``); else None."""
    if dataclasses.is_dataclass(schema):
        return {f.name: f.type for f in dataclasses.fields(schema)}
    fields = getattr(schema, "__fields__", None)
    if isinstance(schema, type) and isinstance(fields, tuple):
        return {f.name: f.type for f in fields}
    return None


def schema_mismatch(schema, value, where=""):
    """First place where YAML data does not fit a dataclass schema.

    Drake's typed loader reports a mistyped value without saying which field
    held it; this walk names the field.

    Parameters
    ----------
    schema : type
        A dataclass or one of Drake's config structs (``MultibodyPlantConfig``,
        ``ModelDirective``, ...), ``float``, ``str``, ``int``, ``bool``,
        ``list[...]`` or ``Optional[...]``; anything else is left to Drake's loader.
    value : object
        Data from ``yaml.safe_load``.
    where : str
        Dotted path of ``value`` (for the message).

    Returns
    -------
    str
        Empty if the data fits, else e.g. ``"field box.mass: expected a
        number, got 'heavy'"``.
    """
    label = where or "<top level>"
    if typing.get_origin(schema) is typing.Union:  # Optional[X], and Drake's variants
        args = [a for a in typing.get_args(schema) if a is not type(None)]
        if np.ndarray in args and isinstance(value, list):  # an untagged vector: the plain-array variant
            return schema_mismatch(list[float], value, where)
        return schema_mismatch(args[0], value, where) if len(args) == 1 and value is not None else ""
    fields = _schema_fields(schema)
    if fields is not None:
        if not isinstance(value, dict):
            return f"field {label}: expected a mapping, got {value!r}"
        for key, item in value.items():
            path = f"{where}.{key}" if where else str(key)
            if key not in fields or key == "source":
                return (f"field {path} is not a known field; expected one "
                        f"of {sorted(k for k in fields if k != 'source')}")
            problem = schema_mismatch(fields[key], item, path)
            if problem:
                return problem
        return ""
    if typing.get_origin(schema) is list:
        if not isinstance(value, list):
            return f"field {label}: expected a list, got {value!r}"
        (item_schema,) = typing.get_args(schema)
        for i, item in enumerate(value):
            problem = schema_mismatch(item_schema, item, f"{label}[{i}]")
            if problem:
                return problem
        return ""
    if schema is float and (isinstance(value, bool)
                            or not isinstance(value, (int, float))):
        return f"field {label}: expected a number, got {value!r}"
    if schema is str and not isinstance(value, str):
        return f"field {label}: expected a string, got {value!r}"
    return ""


def validate_scenario(scenario):
    """Check every field's value; raise ScenarioError naming file and field.

    Parameters
    ----------
    scenario : Scenario
    """
    src = f"scenario file {scenario.source or '<in memory>'!r}: field"
    scenario.X_WRobot.validate(f"{src} X_WRobot")
    for side in ARM_SIDES:
        values = getattr(scenario.initial_arm_q, side)
        if len(values) not in (0, 6) or not np.all(np.isfinite(values)):
            raise ScenarioError(f"{src} initial_arm_q.{side} must be 6 "
                                f"angles (or empty for the nominal), got "
                                f"{values}")
    validate_directives(scenario.directives, f"{src} directives")
    validate_box(scenario.box, f"{src} box")
    slot_names = set()
    for where, slot in [(f"{src} pick", scenario.pick)] + [
            (f"{src} slots[{i}]", s) for i, s in enumerate(scenario.slots)]:
        if not slot.name or slot.name in slot_names:
            raise ScenarioError(f"{where}.name must be unique and non-empty, "
                                f"got {slot.name!r}")
        slot_names.add(slot.name)
        slot.X_WO.validate(f"{where}.X_WO")
    grasp = scenario.grasp
    if not 0.0 <= grasp.press_depth < 0.5 * scenario.box.width:
        raise ScenarioError(f"{src} grasp.press_depth must be in [0, half "
                            f"the box width), got {grasp.press_depth}")
    if not (np.isfinite(grasp.squeeze_force) and grasp.squeeze_force >= 0.0):
        raise ScenarioError(f"{src} grasp.squeeze_force must be a force >= 0 N, got {grasp.squeeze_force}")
    if not (np.isfinite(grasp.carry_speed_limit) and grasp.carry_speed_limit >= 0.0):
        raise ScenarioError(f"{src} grasp.carry_speed_limit must be a speed >= 0 m/s (0: none), got "
                            f"{grasp.carry_speed_limit}")
    if grasp.approach_clearance <= 0.0:
        raise ScenarioError(f"{src} grasp.approach_clearance must be > 0, "
                            f"got {grasp.approach_clearance}")
    for name in ("lift", "carry_above_slot"):
        if getattr(scenario.transport, name) < 0.0:
            raise ScenarioError(f"{src} transport.{name} must be >= 0, got "
                                f"{getattr(scenario.transport, name)}")
    validate_simulation(scenario.simulation, f"{src} simulation")
    scenario.clearance.validate(f"{src} clearance")


def validate_directives(directives, where):
    """Raise ScenarioError naming the directive unless the models' names and files are usable.

    Each ``add_model`` needs a unique name other than ``adam`` and ``box``
    and a ``package://drake_lfd_models/...`` file that exists; each
    ``add_weld`` a parent and a child frame (whether the frames exist is
    checked when the scene is built).
    """
    names = set()
    for i, d in enumerate(directives):
        if d.add_model is not None:
            model = d.add_model
            if not model.name or model.name in names or model.name in ("adam", "box"):
                raise ScenarioError(f"{where}[{i}].add_model.name must be a unique, non-empty name other than "
                                    f"adam/box, got {model.name!r}")
            names.add(model.name)
            try:
                resolve_model_url(model.file)
            except DrakeLfdError as err:
                raise ScenarioError(f"{where}[{i}].add_model.file: {err}") from err
        if d.add_weld is not None and not (d.add_weld.parent and d.add_weld.child):
            raise ScenarioError(f"{where}[{i}].add_weld must name a parent and a child frame, got "
                                f"{d.add_weld.parent!r}, {d.add_weld.child!r}")


def validate_box(box, where):
    """Raise ScenarioError unless the box's numbers are physical."""
    if len(box.size) != 3 or min(box.size) <= 0.0:
        raise ScenarioError(f"{where}.size must be 3 positive lengths "
                            f"[depth_x, width_y, height_z], got {box.size}")
    for name in ("mass", "hydroelastic_modulus", "resolution_hint",
                 "point_stiffness"):
        if not getattr(box, name) > 0.0:
            raise ScenarioError(f"{where}.{name} must be > 0, got "
                                f"{getattr(box, name)}")
    for name in ("friction", "dissipation"):
        if getattr(box, name) < 0.0:
            raise ScenarioError(f"{where}.{name} must be >= 0, got "
                                f"{getattr(box, name)}")
    if len(box.color) != 4:
        raise ScenarioError(f"{where}.color must be RGBA, got {box.color}")


#: the plant must step at least once per controller tick (30 Hz), or the controller's commands are lost between steps
MAX_TIME_STEP = 1.0 / 30.0


def validate_simulation(sim, where):
    """Raise ScenarioError unless the plant settings are usable."""
    if not 0.0 <= sim.time_step <= MAX_TIME_STEP:
        raise ScenarioError(f"{where}.time_step must be >= 0 (0: continuous) and <= {MAX_TIME_STEP:.4g} s (one "
                            f"step of the plant at least every 30 Hz controller tick), got {sim.time_step}")
    if not (np.isfinite(sim.sap_near_rigid_threshold) and sim.sap_near_rigid_threshold >= 0.0):
        raise ScenarioError(f"{where}.sap_near_rigid_threshold must be >= 0, got {sim.sap_near_rigid_threshold}")
    if sim.contact_model not in CONTACT_MODELS:
        raise ScenarioError(f"{where}.contact_model must be one of "
                            f"{CONTACT_MODELS}, got {sim.contact_model!r}")
    if sim.discrete_contact_approximation not in CONTACT_APPROXIMATIONS:
        raise ScenarioError(
            f"{where}.discrete_contact_approximation must be one of "
            f"{CONTACT_APPROXIMATIONS}, got "
            f"{sim.discrete_contact_approximation!r}")


@dataclasses.dataclass
class SceneHandles:
    """What :func:`build_scene` added.

    Attributes
    ----------
    plant : MultibodyPlant
        Finalized.
    scene_graph : SceneGraph
    adam : ModelInstanceIndex
    box : ModelInstanceIndex
    box_body : RigidBody
        The free box body (its default pose is the pick pose).
    fixed : dict of str to ModelInstanceIndex
        The scenario's fixed models by name.
    tcp : dict of str to Frame
        ``{"left": left_tcp, "right": right_tcp}``.
    tool0 : dict of str to Frame
    arm_base : dict of str to Frame
        DH frame 0 of each arm.
    scenario : Scenario
    """

    plant: object
    scene_graph: object
    adam: object
    box: object
    box_body: object
    fixed: dict
    tcp: dict
    tool0: dict
    arm_base: dict
    scenario: Scenario


def plant_config(simulation, time_step=None):
    """The scenario's MultibodyPlantConfig, with ``time_step`` overridden if given.

    Parameters
    ----------
    simulation : MultibodyPlantConfig
    time_step : float, optional
        Overrides ``simulation.time_step`` (0 gives a continuous plant, with no
        discrete contact approximation).
    """
    step = simulation.time_step if time_step is None else float(time_step)
    if step < 0.0:
        raise DrakeLfdError(f"time_step must be >= 0, got {step}")
    config = copy.deepcopy(simulation)
    config.time_step = step
    if step == 0:
        config.discrete_contact_approximation = ""
    return config


def add_box(plant, box, name="box"):
    """Add the carried box as a free body with collision and visual shapes.

    Parameters
    ----------
    plant : MultibodyPlant
        Registered with a SceneGraph, not finalized.
    box : BoxSpec
    name : str
        Model instance and body name.

    Returns
    -------
    instance : ModelInstanceIndex
    body : RigidBody
    """
    instance = plant.AddModelInstance(name)
    lx, ly, lz = (float(v) for v in box.size)
    body = plant.AddRigidBody(
        name, instance, SpatialInertia.SolidBoxWithMass(box.mass, lx, ly, lz))
    shape = Box(lx, ly, lz)
    props = ProximityProperties()
    AddCompliantHydroelasticProperties(box.resolution_hint,
                                       box.hydroelastic_modulus, props)
    AddContactMaterial(dissipation=box.dissipation,
                       point_stiffness=box.point_stiffness,
                       friction=CoulombFriction(box.friction, box.friction),
                       properties=props)
    plant.RegisterCollisionGeometry(body, RigidTransform(), shape,
                                    f"{name}_collision", props)
    plant.RegisterVisualGeometry(body, RigidTransform(), shape,
                                 f"{name}_visual", np.asarray(box.color))
    return instance, body


def build_scene(builder, scenario=None, time_step=None):
    """Add ADAM, the fixed models and the box to a new, simulated plant in ``builder``.

    Parameters
    ----------
    builder : pydrake.systems.framework.DiagramBuilder
    scenario : Scenario or str or pathlib.Path, optional
        A loaded scenario, or a file/name for :func:`load_scenario`
        (default scenario if omitted).
    time_step : float, optional
        Overrides the scenario's ``simulation.time_step``; 0 builds a
        continuous-time plant.

    Returns
    -------
    SceneHandles
        As :func:`populate_scene`.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    plant, scene_graph = AddMultibodyPlant(
        plant_config(scenario.simulation, time_step), builder)
    return populate_scene(plant, scenario, scene_graph)


def populate_scene(plant, scenario, scene_graph=None):
    """Add ADAM, the fixed models and the box to ``plant`` and finalize it.

    The one place a scene is assembled: :func:`build_scene` (a simulated
    plant) and the kinematic stations (a plant only posed from joint angles)
    both call it.

    Parameters
    ----------
    plant : MultibodyPlant
        Empty, registered with ``scene_graph`` if it has one.
    scenario : Scenario
    scene_graph : SceneGraph, optional
        Recorded in the handles.

    Returns
    -------
    SceneHandles
        The plant is finalized; the box's default pose is the pick pose and
        the arms' default positions are the scenario's ``initial_arm_q``.
    """
    parser = make_parser(plant)
    adam = add_adam(plant, parser, scenario.X_WRobot.to_rigid_transform())
    fixed = add_directives(plant, parser, scenario.directives, scenario.source)
    box, box_body = add_box(plant, scenario.box)
    plant.SetDefaultFloatingBaseBodyPose(box_body,
                                         scenario.pick.X_WO.to_rigid_transform())
    plant.Finalize()
    set_default_arm_positions(plant, adam, scenario.initial_arm_q)
    return SceneHandles(
        plant=plant, scene_graph=scene_graph, adam=adam, box=box,
        box_body=box_body, fixed=fixed,
        tcp={s: plant.GetFrameByName(tcp_frame_name(s), adam)
             for s in ARM_SIDES},
        tool0={s: plant.GetFrameByName(tool0_frame_name(s), adam)
               for s in ARM_SIDES},
        arm_base={s: plant.GetFrameByName(arm_base_frame_name(s), adam)
                  for s in ARM_SIDES},
        scenario=scenario)


def add_directives(plant, parser, directives, source=""):
    """Add the scenario's model directives (Drake's ``ProcessModelDirectives``) to ``plant``.

    Returns
    -------
    dict of str to ModelInstanceIndex
        The models the directives added, by name.

    Raises
    ------
    ScenarioError
        If Drake refuses a directive (e.g. a weld to a frame the model does not have).
    """
    if not directives:
        return {}
    try:
        infos = ProcessModelDirectives(ModelDirectives(directives=list(directives)), plant, parser)
    except RuntimeError as err:
        raise ScenarioError(f"{source}: model directives: {err}") from err
    return {info.model_name: info.model_instance for info in infos}


def set_default_arm_positions(plant, adam, posture=None):
    """Set both arms' default joint angles.

    Parameters
    ----------
    plant : MultibodyPlant
    adam : ModelInstanceIndex
    posture : ArmPosture, optional
        The nominal posture if omitted.
    """
    posture = posture or ArmPosture()
    for side in ARM_SIDES:
        for name, q in zip(arm_joint_names(side), posture.arm_q(side)):
            plant.GetJointByName(name, adam).set_default_angle(q)
