"""The physical run's watchdog: each check stops at its bound, the stop latches in the Context and holds.

The checks are exercised one by one on measurements set by hand (each just
under and just over its bound), the latching and the held outputs in a
Simulator, and the whole loop on a physical run whose follower is uncoupled
and whose leader is adapted additively (eq. 7-8 on the unmoved mean): the box
starts slipping out, the watchdog stops the run, and the box stays held instead
of being dropped.
"""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_lfd.errors import DrakeLfdError
from drake_lfd.se3 import pose7_to_matrix
from drake_lfd.systems.lfd import rigid_transform_to_pose7
from drake_lfd.systems.pick_and_place_summary import EXIT_SAFE_STOP, EXIT_TARGET_MISSED, exit_status
from drake_lfd.systems.station import Clock
from drake_lfd.systems.watchdog import Watchdog, WatchdogLimits, WatchState

Q = np.array([2.047, -0.892, 1.262, -2.371, -0.891, -0.94, 1.569, -1.792, -0.892, -2.027, 0.785, -1.573])
LO, HI, VMAX = -2 * np.pi * np.ones(12), 2 * np.pi * np.ones(12), np.full(12, 3.0)
HELD = (3.0, 9.0)


@pytest.fixture(scope="module")
def dog():
    return Watchdog(LO, HI, VMAX, HELD)


def box_between_palms(dog, q):
    """A box pose7 at the palms' midpoint, upright, oriented as the leader palm's frame turned upright."""
    tcp, _ = dog.tcp_positions_and_leader(q)
    return rigid_transform_to_pose7(RigidTransform(0.5 * (tcp[0] + tcp[1])))


def held_ref(dog, q, box):
    _, X_W1 = dog.tcp_positions_and_leader(q)
    return np.linalg.solve(X_W1, pose7_to_matrix(box))


def test_a_run_within_every_bound_passes_and_keeps_the_grasp_reference(dog):
    box = box_between_palms(dog, Q)
    reason, ref = dog.check(1.0, 5.0, Q, Q, np.zeros(12), box, 20.0, WatchState())
    assert reason == ""
    # The first held tick sets the box-in-palm reference: the box where it sits now.
    np.testing.assert_allclose(ref, held_ref(dog, Q, box), atol=1e-12)
    # Before the hold there is no reference and no grasp check.
    reason, ref = dog.check(1.0, 1.0, Q, Q, np.zeros(12), box + [0.5, 0, 0, 0, 0, 0, 0], 20.0, WatchState())
    assert reason == "" and ref is None


def test_slip_is_measured_in_the_leader_palm_and_stops_just_past_its_bound(dog):
    box = box_between_palms(dog, Q)
    ref = held_ref(dog, Q, box)
    bound = dog.limits.box_slip
    _, X_W1 = dog.tcp_positions_and_leader(Q)
    axis = X_W1[:3, 0]  # along the leader palm's x: a slip in the palms, not towards either of them
    under = box.copy()
    under[:3] += 0.99 * bound * axis
    over = box.copy()
    over[:3] += 1.01 * bound * axis
    assert dog.check(1.0, 5.0, Q, Q, np.zeros(12), under, 20.0, WatchState(X_1O_ref=ref))[0] == ""
    reason, kept = dog.check(1.0, 5.0, Q, Q, np.zeros(12), over, 20.0, WatchState(X_1O_ref=ref))
    assert "slipped" in reason and f"{1.01 * bound * 1e3:.1f} mm" in reason
    np.testing.assert_allclose(kept, ref)  # the reference is the grasp's, not moved by the slip


def test_tilt_while_held_stops(dog):
    box = box_between_palms(dog, Q)
    ref = held_ref(dog, Q, box)
    tilt = math.radians(dog.limits.box_tilt_deg + 0.5)
    tilted = box.copy()
    tilted[3:] = [math.sin(tilt / 2), 0.0, 0.0, math.cos(tilt / 2)]
    reason, _ = dog.check(1.0, 5.0, Q, Q, np.zeros(12), tilted, 20.0, WatchState(X_1O_ref=held_ref(dog, Q, tilted)))
    assert "tilted" in reason
    # The same tilt outside the hold (the box on its support, released) is not the watchdog's business.
    assert dog.check(1.0, 9.5, Q, Q, np.zeros(12), tilted, 20.0, WatchState(X_1O_ref=ref))[0] == ""


@pytest.mark.parametrize("joint", [0, 7, 11])
def test_a_joint_past_its_position_limit_stops_and_is_named(dog, joint):
    q = Q.copy()
    q[joint] = HI[joint] + 1e-6
    reason, _ = dog.check(1.0, 1.0, q, q, np.zeros(12), box_between_palms(dog, Q), 0.0, WatchState())
    assert f"joint {joint} " in reason and "outside its limits" in reason
    q[joint] = HI[joint] - 1e-6
    assert dog.check(1.0, 1.0, q, q, np.zeros(12), box_between_palms(dog, q), 0.0, WatchState())[0] == ""


def test_joint_speed_between_ticks_stops_past_the_limit(dog):
    dt = 1.0 / 30
    prev = WatchState(q_prev=Q.copy(), box_prev=box_between_palms(dog, Q), t_prev=1.0)
    for frac, stops in ((0.99, False), (1.01, True)):
        q = Q.copy()
        q[3] += frac * VMAX[3] * dt
        reason, _ = dog.check(1.0 + dt, 1.0, q, q, np.zeros(12), prev.box_prev, 0.0, prev)
        assert bool(reason) == stops and (not stops or "velocity limit" in reason)


def test_box_speed_and_contact_force_and_divergence_stop(dog):
    dt = 1.0 / 30
    box = box_between_palms(dog, Q)
    prev = WatchState(q_prev=Q.copy(), box_prev=box, t_prev=1.0)
    fast = box.copy()
    fast[2] -= 1.01 * dog.limits.box_speed * dt
    assert "m/s" in dog.check(1.0 + dt, 1.0, Q, Q, np.zeros(12), fast, 0.0, prev)[0]
    assert "contact force" in dog.check(1.0, 1.0, Q, Q, np.zeros(12), box, 1.01 * dog.limits.contact_force,
                                        WatchState())[0]
    v = np.zeros(12)
    v[2] = np.nan
    assert "diverged" in dog.check(1.0, 1.0, Q, Q, v, box, 0.0, WatchState())[0]


def test_a_palm_far_from_its_command_stops(dog):
    q_cmd = Q.copy()
    tcp, _ = dog.tcp_positions_and_leader(Q)
    for dq, stops in ((0.005, False), (0.2, True)):
        q_cmd[6] = Q[6] + dq  # the right shoulder: its palm moves by about its reach times dq
        lag = np.linalg.norm(dog.tcp_positions_and_leader(q_cmd)[0][1] - tcp[1])
        reason, _ = dog.check(1.0, 1.0, q_cmd, Q, np.zeros(12), box_between_palms(dog, Q), 0.0, WatchState())
        assert bool(reason) == (lag > dog.limits.palm_tracking) == stops
        assert not stops or "right palm" in reason


def test_bad_settings_are_refused():
    with pytest.raises(DrakeLfdError, match="box_slip"):
        WatchdogLimits(box_slip=0.0)
    with pytest.raises(DrakeLfdError, match="joint_position_margin"):
        WatchdogLimits(joint_position_margin=-1.0)
    with pytest.raises(DrakeLfdError, match="held_interval"):
        Watchdog(LO, HI, VMAX, (5.0, 5.0))
    with pytest.raises(DrakeLfdError, match="velocity_limits"):
        Watchdog(LO, HI, -VMAX, HELD)


def _watched_diagram(q_measured, q_command):
    builder = DiagramBuilder()
    dog = builder.AddNamedSystem("watchdog", Watchdog(LO, HI, VMAX, HELD))
    clock = builder.AddSystem(Clock())
    builder.Connect(clock.GetOutputPort("phase"), dog.GetInputPort("phase"))
    cmd = builder.AddSystem(ConstantVectorSource(q_command))
    builder.Connect(cmd.get_output_port(), dog.GetInputPort("adam_position_command"))
    meas = builder.AddSystem(ConstantVectorSource(np.r_[q_measured, np.zeros(12)]))
    builder.Connect(meas.get_output_port(), dog.GetInputPort("adam_state_estimated"))
    box = builder.AddSystem(ConstantVectorSource(box_between_palms(dog, q_measured)))
    builder.Connect(box.get_output_port(), dog.GetInputPort("box_pose"))
    return builder.Build(), dog


def test_the_stop_latches_in_the_context_and_holds_the_joints_and_the_phase():
    q_meas = Q.copy()
    q_meas[1] = HI[1] + 0.01  # past its limit from the start
    diagram, dog = _watched_diagram(q_meas, Q)
    sim = Simulator(diagram)
    sim.AdvanceTo(0.5)
    ctx = dog.GetMyContextFromRoot(sim.get_context())
    rec = dog.stop_record(sim.get_context())
    assert rec["stopped"] and rec["stop_time_s"] == 0.0 and "joint 1 " in rec["stop_reason"]
    # Held: the measured joints of the stop's tick (not the command), the phase frozen at the stop.
    np.testing.assert_array_equal(dog.GetOutputPort("adam_position_command").Eval(ctx), q_meas)
    assert dog.GetOutputPort("phase").Eval(ctx)[0] == 0.0
    assert dog.GetOutputPort("stopped").Eval(ctx)[0] == 1.0
    # The state is the Context's: a fresh context of the same diagram is running again.
    fresh = dog.GetMyContextFromRoot(diagram.CreateDefaultContext())
    assert not dog.state(fresh).stopped
    np.testing.assert_array_equal(dog.GetOutputPort("adam_position_command").Eval(fresh), Q)


def test_a_clean_run_passes_the_command_and_the_phase_through():
    diagram, dog = _watched_diagram(Q, Q)
    sim = Simulator(diagram)
    sim.AdvanceTo(0.5)
    ctx = dog.GetMyContextFromRoot(sim.get_context())
    assert not dog.stop_record(sim.get_context())["stopped"]
    assert dog.GetOutputPort("phase").Eval(ctx)[0] == pytest.approx(0.5)
    np.testing.assert_array_equal(dog.GetOutputPort("adam_position_command").Eval(ctx), Q)


def test_exit_status_says_stop_or_miss():
    assert exit_status({"stopped": False, "targets_missed": []}) == 0
    assert exit_status({"stopped": False, "targets_missed": ["slip"]}) == EXIT_TARGET_MISSED
    assert exit_status({"stopped": True, "targets_missed": ["slip"]}) == EXIT_SAFE_STOP


@pytest.fixture(scope="module")
def uncoupled_watched(run_pick_and_place):
    # The additive leader: uncoupled from it, the follower pulls the box straight out of the palms (a
    # slip past the bound, the box still upright), the case this test is about. With the default
    # frame-aware leader the uncoupled follower tilts the box 7.9 deg and slips it 13 mm, under the
    # watchdog's bounds and out of the targets (test_physical.py); with a wider box it slips out
    # faster than a stop can hold it.
    return run_pick_and_place(uncoupled=True, leader_prior="additive")


def test_a_box_slipping_out_is_stopped_safely_and_stays_held(uncoupled_watched):
    s = uncoupled_watched
    # Uncoupled, the follower leaves the chain and the box slips out of the palms (unwatched it is dropped,
    # test_physical.py): the watchdog stops the run as it slips, during the carry.
    assert s["stopped"] and "slipped" in s["stop_reason"]
    t_a, t_b = 3.0, 9.0
    assert t_a < s["stop_phase_s"] < t_b
    # Stopped safely: the box still between the palms, upright, no joint past a limit.
    assert s["box_palm_midpoint_offset_max_m"] < 0.03
    assert s["box_tilt_max_rad"] < np.deg2rad(3.0)
    assert s["joint_limit_violations"] == 0
    # ... and never reported as a success.
    assert s["targets_missed"] and exit_status(s) == EXIT_SAFE_STOP
    assert any(m.startswith("safe stop at") for m in s["messages"])
