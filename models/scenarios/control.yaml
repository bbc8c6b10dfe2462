# Tuning of the robot-side systems: the speed governor, the differential IK,
# the grasp's feed-forward and the two execution modes.  Loaded into
# drake_lfd.systems.settings.ControlSettings (yaml_load_typed); the systems
# read it when no settings are given.  Units are in the comments.

speed_governor:
  # How far ahead the joints' demand is looked at, ticks (1/30 s each): the
  # slowing starts this early, so the brake never has to exceed max_scale_step.
  horizon: 15
  # Largest fall of the speed scale per tick (fraction of full speed): from
  # full speed to the slowest in under half a second, smooth enough for the PD.
  max_scale_step: 0.2
  # Largest rise per tick: back to full speed over ~0.6 s, gentler than the
  # brake, so a released joint does not overshoot its limit on the way up.
  max_scale_rise: 0.05
  # The scale never drops below this (the motion always progresses).
  min_scale: 0.1
  # Ticks between re-evaluations of each arm's Jacobian along the predicted
  # path: near a singularity the Jacobian changes fast enough that the current
  # one alone under-estimates the demand a few ticks ahead.
  jacobian_every: 4
  # Damping of the least-squares joint velocities (m^2, rad^2): near a
  # singularity the demand is large but finite.
  damping: 1.0e-6
  # The demand profile covers this far ahead, s, and is renewed this often,
  # s, from the joint angles of that tick (its joint angles are predicted
  # open loop in between).
  profile_window: 2.0
  profile_every: 1.0
  # A tick at full speed skips the profile until the demand ahead reaches
  # this fraction of speed_fraction (the cheap tick of most of the run).
  busy_fraction: 0.9
  # On the cheap path the IK's tracking lag is checked every this many ticks.
  lag_check_every: 3
  # Tracking lag of either palm, m, up to which the phase runs freely, and at
  # which it stops to wait for the IK (out of reach, or at a joint limit), so
  # that a target coming back into reach is not caught up at full joint speed.
  lag_ok: 0.005
  lag_stop: 0.03

diff_ik:
  # How far from straight each elbow is kept, rad, on the side it starts on:
  # a straight elbow is a singularity, where the IK's joint speeds flip from
  # tick to tick at their limits.
  elbow_margin: 0.15
  # Python IK: linearize-and-solve passes per tick, and the pose error (m and
  # rad) below which another pass is not worth its linearization error.
  iterations: 3
  tolerance: 2.0e-5
  # Passes of the Python IK that bring the arms from the scenario's posture to
  # a run's start posture before the run (human-robot transport): at one tick
  # each within the velocity limits that is about 13 s of motion, enough to
  # converge from anywhere in the workspace.
  start_posture_steps: 400

grasp_feedforward:
  # Ramp time of the squeeze around the grasp and of the weight as the box is
  # set on the slot, s: a step in joint torque would jolt the box in the palms.
  ramp: 0.2

transport:
  # Human-robot transport: how far in from the box's near end (the robot's)
  # the palms press its sides, m.
  palm_inset: 0.07
  # The approach's last-resort command limits, as a multiple of the carry's:
  # before the grasp the palm moves with the box *and* along the demonstrated
  # approach, which turns it on its own.
  approach_limit_factor: 2.0

pre_run:
  # Clearance the box and the robot keep along a goal's carry in the pre-run
  # check, m: a few mm of the controller's tracking error (the slot's own hold
  # keeps the solver's full margin).
  carry_clearance: 0.003
  # A change to a slot on another board must come this long before the box is
  # due in front of the rack, s (on the schedule's clock; the phase is never
  # ahead of it): later, too little of the phase is left to change board before
  # the slide-in, whatever the governor does (measured up a board, the hardest
  # way: kinematic runs placed with the change 0.23 s before, 1 of 4 missed the
  # chain at 0.20 s; physical runs placed at 0.21 s, stopped at 0.15 s).
  level_change_lead: 0.25
  # Goals further apart in height than this are on different boards, m.
  level_change_height: 0.05
  # A change down a board may come as late as the box being due in front (on
  # the clock) when the upper board has been the goal at least this long, s: the
  # governor slows a carry to the upper board, so by then the phase is 0.36 s
  # (0.7 s of that carry) to 0.74 s (all of it) behind the clock, measured, and
  # the change has that much more of the phase than of the clock.
  down_board_carry: 0.7

late_change:
  # A re-adaptation that would pass one of the carry's keyframes ahead (lifted, in
  # front of the rack, above the slot, the slot) more than this far off the
  # demonstration's velocity there, m/s, is joined to the demonstration's carried
  # path by the first of them (drake_lfd/systems/late_change.py): a late change of
  # board otherwise passes the in-front keyframe at 0.08-0.5 m/s and the plan
  # swings past the slide-in.  The default schedule's changes pass within 0.007 m/s.
  keyframe_speed: 0.03
  # A keyframe closer than this after the anchor, s, is not the one joined at (the
  # plan could not turn its velocity round in less): the next one is.
  min_lead: 0.2
  # A change of board less than this before the box is due in front of the rack
  # (on the schedule's clock), s: its plan is the plan in effect morphed into the
  # demonstration carried to the new board by the in-front keyframe (a quintic),
  # not the anchored adaptation (which, this late, asks the joints for several
  # times their limits from the first tick and swings out of the arms' reach).
  board_window: 0.3
  # The morph starts this long after the anchor, s of phase: the plan in effect
  # goes on meanwhile, and the speed governor brakes before the steep stretch.
  board_delay: 0.067

watchdog:
  # Bounds whose first excess latches the physical run's safe stop (the
  # targets are tighter: a miss below these is reported, not stopped).
  # The box's centre in the leader palm's frame from where it sat at the
  # grasp, while held, m.
  box_slip: 0.015
  # The box's vertical axis from the world's while held, deg.
  box_tilt_deg: 10.0
  # The box's centre from the palms' midpoint while held, m: it left the palms.
  box_palm_gap: 0.03
  # The box's speed between ticks, m/s: thrown or falling.
  box_speed: 1.5
  # A palm's measured position from its command, m: the arm cannot follow.
  palm_tracking: 0.04
  # Of a joint's velocity limit, between ticks.
  joint_velocity_fraction: 1.0
  # Beyond a joint's position limit, rad.
  joint_position_margin: 0.0
  # The largest contact force on the box, N: the simulation diverges or crushes it.
  contact_force: 500.0
  # After a safe stop the run goes on this long, s, to show what the stop left.
  run_on_after_stop: 1.0

execution:
  kinematic:
    # Governed too: where a late goal change asks a joint for more than it has,
    # each arm's IK would saturate on its own and the chain through the box open
    # (the IK's clamp keeps each joint within its limit, not the two arms together).
    governor: true
    # Of each joint's velocity limit: the IK may use all of it, but the
    # governor's demand (Jacobians at predicted joint angles) runs behind the
    # IK's near the elbow's limit, and this leaves the two arms that margin.
    speed_fraction: 0.7
    ik_velocity_scale: 1.0    # fraction of the velocity limits the IK may command
  physical:
    # The PD overshoots a commanded joint speed by a few per cent, so the IK
    # commands at most 92 % of a joint's limit and the governor plans for 80 %.
    governor: true
    speed_fraction: 0.8
    ik_velocity_scale: 0.92
