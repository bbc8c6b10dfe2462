import pytest


@pytest.fixture(scope="session")
def box_skill():
    """The dual-arm skill learned from the shipped demonstration (fit once per session)."""
    from drake_lfd.demos import load_demo
    from drake_lfd.skill import DualArmSkill
    from drake_lfd.systems.adam import models_dir
    from drake_lfd.systems.scenario import load_scenario
    from drake_lfd.systems.wiring import goal_keyframes, slot_pose

    scenario = load_scenario()
    d = models_dir() / "demos"
    left, right = load_demo(d / "box_demo_left.csv"), load_demo(d / "box_demo_right.csv")
    keys = goal_keyframes(scenario, slot_pose(scenario, "low_front"))
    skill = DualArmSkill.fit(left, right, keys, seed=0)
    return scenario, skill


@pytest.fixture(scope="session")
def goal_factory(box_skill):
    from drake_lfd.systems.lfd import GoalCommand
    from drake_lfd.systems.wiring import slot_keyframes

    scenario, _ = box_skill

    def make(spec, revision=0):
        return GoalCommand(revision, spec, slot_keyframes(scenario, spec))

    return make


@pytest.fixture(scope="session")
def run_pick_and_place(box_skill):
    """Runs the pick-and-place diagram through the library, without Meshcat, on the session's fit.

    ``run(**options)`` takes :class:`~drake_lfd.systems.pick_and_place.PickAndPlaceOptions`
    fields and returns the run's summary (the script's ``--summary`` JSON).
    """
    from drake_lfd.systems import pick_and_place as pp

    def reuse_fit(*_args):
        return box_skill[1], "fit reused"

    def run(**options):
        return pp.run_pick_and_place(pp.prepare_task(pp.PickAndPlaceOptions(**options), fit=reuse_fit))[0]

    return run
