"""The transport's grasp-target system: its outputs are functions of its inputs now, whichever are asked for.

The via-poses and the grasp velocities are made only when a port asks (the
carry asks for neither) and memoized on the inputs they depend on: these
tests change one input at a time and check every output against its
definition, so a stale memo would fail them.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_lfd.se3 import compose_pose7

BOX0 = np.array([0.6, 0.0, 0.8, 0.0, 0.0, 0.0, 1.0])


@pytest.fixture()
def targets():
    from drake_lfd.systems.hands import HumanLedGraspTargets

    X_B_hands = np.array([[0.0, 0.2, 0.0, 0, 0, 0, 1.0], [0.0, -0.2, 0.0, 0, 0, 0, 1.0]])
    X_B_leader = np.array([-0.15, 0.05, 0.0, 0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
    T_obj = np.array([0.0, -0.1, 0.0, 0.0, 0.0, 1.0, 0.0])
    via_times = np.array([0.0, 1.0, 2.0])
    starts = np.array([[0.3, 0.3, 0.9, 0, 0, 0, 1.0], [0.3, -0.3, 0.9, 0, 0, 0, 1.0]])
    via_rel = np.array([[[-0.05, 0, 0.02, 0, 0, 0, 1.0], [0, 0, 0, 0, 0, 0, 1.0]]] * 2)
    sys_ = HumanLedGraspTargets(X_B_hands, X_B_leader, T_obj, via_times, starts, via_rel, from_box=True,
                                max_twist=(0.5, 0.8))
    return sys_, sys_.CreateDefaultContext()


def _set(sys_, ctx, box, twist, mode="tracking", valid=True):
    from drake_lfd.perception.fusion import FusedBox
    from drake_lfd.perception.safety import FilterOutput

    sys_.GetInputPort("status").FixValue(ctx, FilterOutput(0.0, box[None].copy(), True, mode, 1.0, 0.0))
    sys_.GetInputPort("fused_box").FixValue(ctx, FusedBox(0.0, box.copy(), np.asarray(twist, float), valid, "both"))


def _out(sys_, ctx, name):
    return sys_.GetOutputPort(name).Eval(ctx)


def _expected_velocity(box, twist, palm, caps=(0.5, 0.8)):
    tw = np.array(twist, float)
    for sl, cap in ((slice(0, 3), caps[0]), (slice(3, 6), caps[1])):
        n = np.linalg.norm(tw[sl])
        if n > cap:
            tw[sl] *= cap / n
    return np.r_[tw[:3] + np.cross(tw[3:], palm[:3] - box[:3]), tw[3:]]


def test_outputs_follow_each_input_change(targets):
    sys_, ctx = targets
    rng = np.random.default_rng(0)
    box, twist = BOX0.copy(), np.zeros(6)
    revision = None
    for step in range(40):
        what = step % 4
        if what == 0:  # the box moves
            box = np.r_[BOX0[:3] + rng.normal(0, 0.05, 3), Rotation.random(random_state=rng).as_quat()]
        elif what == 1:  # only the twist changes (the poses stay bitwise the same)
            twist = rng.normal(0, 0.6, 6)
        elif what == 2:  # only the filter's mode changes
            pass
        mode = "holding" if what == 2 else "tracking"
        _set(sys_, ctx, box, twist, mode)
        leader = compose_pose7(box, sys_._X_B_palms[0])
        follower = compose_pose7(box, sys_._X_B_palms[1])
        np.testing.assert_allclose(_out(sys_, ctx, "leader_target"), leader, atol=1e-15)
        np.testing.assert_allclose(_out(sys_, ctx, "follower_target"), follower, atol=1e-15)
        for k, (name, tg) in enumerate((("leader_via_poses", leader), ("follower_via_poses", follower))):
            vp = _out(sys_, ctx, name)
            np.testing.assert_array_equal(vp.poses, sys_.via_poses(k, _out(sys_, ctx, name.split("_")[0] + "_target")))
            np.testing.assert_allclose(vp.poses[1:], compose_pose7(tg, sys_.via_rel[k]), atol=1e-15)
            np.testing.assert_array_equal(vp.poses[0], sys_.starts[k])
        rev = _out(sys_, ctx, "leader_via_poses").revision
        assert rev == _out(sys_, ctx, "follower_via_poses").revision
        if revision is not None:
            assert rev == revision + (1 if what == 0 else 0)  # a new revision exactly when the box moved
        revision = rev
        for name, palm in (("leader_grasp_velocity", leader), ("follower_grasp_velocity", follower)):
            got = np.asarray(_out(sys_, ctx, name))
            want = _expected_velocity(box, twist, palm) if mode == "tracking" else np.zeros(6)
            np.testing.assert_allclose(got, want, atol=1e-12)
