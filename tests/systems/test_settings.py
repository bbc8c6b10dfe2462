"""The robot-side tuning is read from models/scenarios/control.yaml; bad files name the field."""

import numpy as np
import pytest
from pydrake.math import RigidTransform

from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK
from drake_lfd.systems.governor import SpeedGovernor
from drake_lfd.systems.scenario import load_scenario
from drake_lfd.systems.settings import SettingsError, load_control_settings


def test_the_systems_take_their_tuning_from_the_yaml(tmp_path):
    text = (load_control_settings.__globals__["default_control_settings_path"]()).read_text()
    changed = tmp_path / "control.yaml"
    changed.write_text(text.replace("horizon: 15", "horizon: 7").replace("elbow_margin: 0.15", "elbow_margin: 0.3"))
    settings = load_control_settings(changed)
    gov = SpeedGovernor(np.full(12, 3.0), settings=settings.speed_governor)
    assert gov.horizon == 7 and SpeedGovernor(np.full(12, 3.0)).horizon == load_control_settings().speed_governor.horizon
    # Reaching for a target far out straightens the elbows as far as the margin lets them.
    q0 = load_scenario().initial_arm_q.q()
    far = {s: RigidTransform([2.0, 0.0, 1.0]) for s in ("left", "right")}
    elbows = []
    for ik in (DualArmDiffIK(q0), DualArmDiffIK(q0, settings=settings.diff_ik)):
        q = q0
        for _ in range(90):
            q, _ = ik.step(q, far)
        elbows.append(abs(q[2]))
    assert elbows[0] == pytest.approx(0.15, abs=1e-9) and elbows[1] == pytest.approx(0.3, abs=1e-9)


@pytest.mark.parametrize("edit, field", [
    (("horizon: 15", "horizont: 15"), "speed_governor.horizont"),
    (("lag_stop: 0.03", "lag_stop: 0.001"), "speed_governor.lag_stop"),
    (("ramp: 0.2", "ramp: fast"), "grasp_feedforward.ramp"),
    (("speed_fraction: 0.8\n", "speed_fraction: 1.8\n"), "execution.physical.speed_fraction"),
    (("level_change_height: 0.05", "level_change_height: 0.0"), "pre_run.level_change_height"),
    (("run_on_after_stop: 1.0", "run_on_after_stop: -1.0"), "watchdog.run_on_after_stop"),
    (("approach_limit_factor: 2.0", "approach_limit_factor: 0.5"), "transport.approach_limit_factor"),
])
def test_a_bad_settings_file_names_the_field(tmp_path, edit, field):
    text = load_control_settings.__globals__["default_control_settings_path"]().read_text()
    assert edit[0] in text
    bad = tmp_path / "control.yaml"
    bad.write_text(text.replace(*edit))
    with pytest.raises(SettingsError, match=field.replace(".", r"\.")):
        load_control_settings(bad)


def test_the_watchdog_takes_its_bounds_from_the_yaml(tmp_path):
    from drake_lfd.systems.watchdog import WatchdogLimits

    text = load_control_settings.__globals__["default_control_settings_path"]().read_text()
    changed = tmp_path / "control.yaml"
    changed.write_text(text.replace("box_slip: 0.015", "box_slip: 0.02").replace("contact_force: 500.0",
                                                                              "contact_force: 800.0"))
    limits = WatchdogLimits.from_settings(load_control_settings(changed))
    assert (limits.box_slip, limits.contact_force) == (0.02, 800.0)
    assert WatchdogLimits.from_settings().box_slip == load_control_settings().watchdog.box_slip
