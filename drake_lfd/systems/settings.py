"""Tuning of the robot-side systems, as data: ``models/scenarios/control.yaml``.

:func:`load_control_settings` reads the file into :class:`ControlSettings`
(Drake's ``yaml_load_typed``); the speed governor, the differential IK and
the grasp's feed-forward read it when they are given no settings.  The
file's comments give each value's unit and why it is what it is; the
dataclass defaults here only give the schema its types.
"""

import dataclasses
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import models_dir
from drake_lfd.systems.scenario import schema_mismatch


class SettingsError(DrakeLfdError):
    """A control settings file or field is missing or wrong (names both)."""


@dataclasses.dataclass
class GovernorSettings:
    """:class:`~drake_lfd.systems.governor.SpeedGovernor` tuning (see control.yaml)."""

    horizon: int = 15
    max_scale_step: float = 0.2
    max_scale_rise: float = 0.05
    min_scale: float = 0.1
    jacobian_every: int = 4
    damping: float = 1e-6
    profile_window: float = 2.0
    profile_every: float = 1.0
    busy_fraction: float = 0.9
    lag_check_every: int = 3
    lag_ok: float = 0.005
    lag_stop: float = 0.03


@dataclasses.dataclass
class DiffIkSettings:
    """Differential IK tuning (see control.yaml)."""

    elbow_margin: float = 0.15
    iterations: int = 3
    tolerance: float = 2e-5
    start_posture_steps: int = 400


@dataclasses.dataclass
class GraspFeedforwardSettings:
    """:class:`~drake_lfd.systems.physical_station.GraspFeedforward` tuning (see control.yaml)."""

    ramp: float = 0.2


@dataclasses.dataclass
class TransportSettings:
    """Human-robot transport grasp (see control.yaml)."""

    palm_inset: float = 0.07
    approach_limit_factor: float = 2.0


@dataclasses.dataclass
class PreRunSettings:
    """The pick-and-place's checks of a goal schedule before the run (see control.yaml)."""

    carry_clearance: float = 0.003
    level_change_lead: float = 0.3
    level_change_height: float = 0.05
    down_board_carry: float = 0.7


@dataclasses.dataclass
class LateChangeSettings:
    """:class:`~drake_lfd.systems.keyframe_rates.KeyframeRates`: a late change's plan through the keyframes."""

    keyframe_speed: float = 0.03
    min_lead: float = 0.2
    board_window: float = 0.3
    board_delay: float = 0.0


@dataclasses.dataclass
class WatchdogSettings:
    """:class:`~drake_lfd.systems.watchdog.Watchdog` bounds and what follows a stop (see control.yaml)."""

    box_slip: float = 0.015
    box_tilt_deg: float = 10.0
    box_palm_gap: float = 0.03
    box_speed: float = 1.5
    palm_tracking: float = 0.04
    joint_velocity_fraction: float = 1.0
    joint_position_margin: float = 0.0
    contact_force: float = 500.0
    run_on_after_stop: float = 1.0


@dataclasses.dataclass
class ModeSettings:
    """How one execution mode runs: with the governor or not, at which fractions of the limits."""

    governor: bool = False
    speed_fraction: float = 0.85
    ik_velocity_scale: float = 1.0


@dataclasses.dataclass
class ExecutionSettings:
    kinematic: ModeSettings = dataclasses.field(default_factory=ModeSettings)
    physical: ModeSettings = dataclasses.field(default_factory=ModeSettings)


@dataclasses.dataclass
class ControlSettings:
    """The whole of control.yaml."""

    speed_governor: GovernorSettings = dataclasses.field(default_factory=GovernorSettings)
    diff_ik: DiffIkSettings = dataclasses.field(default_factory=DiffIkSettings)
    grasp_feedforward: GraspFeedforwardSettings = dataclasses.field(default_factory=GraspFeedforwardSettings)
    transport: TransportSettings = dataclasses.field(default_factory=TransportSettings)
    pre_run: PreRunSettings = dataclasses.field(default_factory=PreRunSettings)
    late_change: LateChangeSettings = dataclasses.field(default_factory=LateChangeSettings)
    watchdog: WatchdogSettings = dataclasses.field(default_factory=WatchdogSettings)
    execution: ExecutionSettings = dataclasses.field(default_factory=ExecutionSettings)


def default_control_settings_path() -> Path:
    """``models/scenarios/control.yaml``."""
    return models_dir() / "scenarios" / "control.yaml"


def load_control_settings(path=None) -> ControlSettings:
    """Read and check a control settings YAML (default: ``models/scenarios/control.yaml``).

    Raises
    ------
    SettingsError
        If the file cannot be read, a field is unknown or mistyped, or a
        value is out of range; the message names the file and the field.
    """
    path = default_control_settings_path() if path is None else Path(path)
    try:
        text = path.read_text()
        raw = yaml.safe_load(text)
    except (OSError, yaml.YAMLError) as err:
        raise SettingsError(f"control settings {str(path)!r}: {err}") from err
    problem = schema_mismatch(ControlSettings, {} if raw is None else raw)
    if problem:
        raise SettingsError(f"control settings {str(path)!r}: {problem}")
    try:
        settings = yaml_load_typed(schema=ControlSettings, data=text)
    except (RuntimeError, ValueError) as err:
        raise SettingsError(f"control settings {str(path)!r}: {err}") from err
    validate_control_settings(settings, f"control settings {str(path)!r}: field")
    return settings


def validate_control_settings(settings: ControlSettings, where: str = "control settings: field") -> None:
    """Raise SettingsError naming the field unless every value is in range."""
    g = settings.speed_governor
    checks = [
        ("speed_governor.horizon", g.horizon >= 1, "at least 1 tick"),
        ("speed_governor.max_scale_step", 0.0 < g.max_scale_step <= 1.0, "in (0, 1]"),
        ("speed_governor.max_scale_rise", 0.0 < g.max_scale_rise <= 1.0, "in (0, 1]"),
        ("speed_governor.min_scale", 0.0 < g.min_scale <= 1.0, "in (0, 1]"),
        ("speed_governor.jacobian_every", g.jacobian_every >= 1, "at least 1 tick"),
        ("speed_governor.damping", g.damping >= 0.0, ">= 0"),
        ("speed_governor.profile_window", g.profile_window > 0.0, "> 0 s"),
        ("speed_governor.profile_every", g.profile_every > 0.0, "> 0 s"),
        ("speed_governor.busy_fraction", 0.0 < g.busy_fraction <= 1.0, "in (0, 1]"),
        ("speed_governor.lag_check_every", g.lag_check_every >= 1, "at least 1 tick"),
        ("speed_governor.lag_ok", g.lag_ok > 0.0, "> 0 m"),
        ("speed_governor.lag_stop", g.lag_stop > g.lag_ok, "> lag_ok"),
        ("diff_ik.elbow_margin", settings.diff_ik.elbow_margin >= 0.0, ">= 0 rad"),
        ("diff_ik.iterations", settings.diff_ik.iterations >= 1, "at least 1"),
        ("diff_ik.tolerance", settings.diff_ik.tolerance > 0.0, "> 0"),
        ("diff_ik.start_posture_steps", settings.diff_ik.start_posture_steps >= 1, "at least 1"),
        ("transport.palm_inset", settings.transport.palm_inset >= 0.0, ">= 0 m"),
        ("transport.approach_limit_factor", settings.transport.approach_limit_factor >= 1.0, ">= 1"),
        ("pre_run.carry_clearance", settings.pre_run.carry_clearance >= 0.0, ">= 0 m"),
        ("pre_run.level_change_lead", settings.pre_run.level_change_lead >= 0.0, ">= 0 s"),
        ("pre_run.level_change_height", settings.pre_run.level_change_height > 0.0, "> 0 m"),
        ("pre_run.down_board_carry", settings.pre_run.down_board_carry >= 0.0, ">= 0 s"),
        ("late_change.keyframe_speed", settings.late_change.keyframe_speed > 0.0, "> 0 m/s"),
        ("late_change.min_lead", settings.late_change.min_lead >= 0.0, ">= 0 s"),
        ("late_change.board_window", settings.late_change.board_window >= 0.0, ">= 0 s"),
        ("late_change.board_delay", settings.late_change.board_delay >= 0.0, ">= 0 s"),
        ("watchdog.run_on_after_stop", settings.watchdog.run_on_after_stop >= 0.0, ">= 0 s"),
        ("grasp_feedforward.ramp", settings.grasp_feedforward.ramp > 0.0, "> 0 s"),
    ]
    for mode in ("kinematic", "physical"):
        m = getattr(settings.execution, mode)
        checks += [(f"execution.{mode}.speed_fraction", 0.0 < m.speed_fraction <= 1.0, "in (0, 1]"),
                   (f"execution.{mode}.ik_velocity_scale", 0.0 < m.ik_velocity_scale <= 1.0, "in (0, 1]")]
    for name, ok, expected in checks:
        if not ok:
            value = settings
            for part in name.split("."):
                value = getattr(value, part)
            raise SettingsError(f"{where} {name} must be {expected}, got {value!r}")
