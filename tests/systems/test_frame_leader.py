"""The pick-and-place leader with the frame-aware prior (PathwiseAdapter(prior="frames"))."""

import numpy as np
import pytest

from drake_lfd.se3 import compose_pose7, relative_pose7, rotation_angle_between
from drake_lfd.systems.lfd import TICK_HZ, PathwiseAdapter, ViaPoses


def _adapt(skill, goal, prior, revision=0):
    tg = np.unique(np.r_[np.arange(0.0, skill.t_end + 1e-9, 1.0 / TICK_HZ), skill.via_times])
    tg = tg[tg <= skill.t_end + 1e-9]
    ad = PathwiseAdapter(skill.leader, skill.via_times, tg, "leader", prior=prior)
    plan = skill.plan(goal.keyframes, skill.leader_demo.values[0], skill.follower_demo.values[0])
    ctx = ad.CreateDefaultContext()
    ad.GetInputPort("via_poses").FixValue(ctx, ViaPoses(revision, plan.times, plan.leader))
    ad.CalcForcedUnrestrictedUpdate(ctx, ctx.get_mutable_state())
    return ad.GetOutputPort("trajectory").Eval(ctx), plan


def test_frames_leader_meets_via_poses(box_skill, goal_factory):
    _, skill = box_skill
    traj, plan = _adapt(skill, goal_factory("low_back+yaw-10"), "frames")
    for tv, pv in zip(plan.times, plan.leader):
        np.testing.assert_allclose(traj.at(tv)[:3], pv[:3], atol=1e-9)
        assert rotation_angle_between(traj.at(tv)[3:], pv[3:]) < 1e-7
    assert np.all(traj.variance >= 0.0)


@pytest.mark.parametrize("prior, carried", [("frames", True), ("additive", False)])
def test_a_turned_slot_turns_the_approach_and_insertion_with_it(box_skill, goal_factory, prior, carried):
    _, skill = box_skill
    plain, plan = _adapt(skill, goal_factory("low_back"), prior)
    turned, _ = _adapt(skill, goal_factory("low_back+yaw-10"), prior)
    # The slot's turn U: the same for every slot-derived via-pose (above the slot, in it, released).
    names = list(plan.names)
    i_above, i_rel = names.index("above_slot"), names.index("released")
    slot = goal_factory("low_back").keyframes[-1]
    U = relative_pose7(slot, goal_factory("low_back+yaw-10").keyframes[-1])
    t = plain.t[(plain.t >= plan.times[i_above]) & (plain.t <= plan.times[i_rel])]
    expect = compose_pose7(np.tile(slot, (t.size, 1)),
                           compose_pose7(np.tile(U, (t.size, 1)),
                                         relative_pose7(np.tile(slot, (t.size, 1)), np.array([plain.at(x) for x in t]))))
    got = np.array([turned.at(x) for x in t])
    err = max(np.abs(got[:, :3] - expect[:, :3]).max(), rotation_angle_between(got[:, 3:], expect[:, 3:]).max())
    if carried:
        assert err < 1e-9  # the whole final approach and insertion, turned with the slot
    else:
        assert err > 1e-4  # additive: only the via-poses themselves are turned


def test_the_pick_and_place_leader_uses_the_frame_aware_prior_by_default_and_refuses_an_unknown_one():
    import inspect

    from drake_lfd.errors import DrakeLfdError
    from drake_lfd.systems.pick_and_place import PickAndPlaceOptions, prepare_task
    from drake_lfd.systems.wiring import add_lfd_stages

    assert inspect.signature(add_lfd_stages).parameters["leader_prior"].default == "frames"
    assert PickAndPlaceOptions().leader_prior == "frames"

    def no_fit(*_args):
        raise AssertionError("the fit must not start for a refused setting")

    with pytest.raises(DrakeLfdError, match="leader-prior"):
        prepare_task(PickAndPlaceOptions(kinematic=True, leader_prior="rigid"), fit=no_fit)
