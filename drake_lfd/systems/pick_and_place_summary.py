"""The pick-and-place run's summary: what the commands, the joints and the box did, against the targets.

:func:`summarize` is the summary of one run (the JSON ``diagrams/pick_and_place.py
--summary`` writes, and its per-tick ``--trace`` series);
:func:`kinematic_summary` and :func:`physical_summary` are its two modes.
"""

from __future__ import annotations

import io

import numpy as np

from drake_lfd.coupling import closed_chain_error, grasp_transform_from_size
from drake_lfd.files import write_atomic
from drake_lfd.se3 import pose7_to_matrix
from drake_lfd.summary_json import mark_undefined
from drake_lfd.systems.clearance import clearance_summary
from drake_lfd.systems.lfd import TICK_HZ, rigid_transform_to_pose7
from drake_lfd.targets import missed_targets

#: the physical run's own figures (printed by the script beside the common ones)
PHYSICAL_KEYS = ("box_slip_max_m", "box_tilt_max_rad", "squeeze_force_n_mean", "squeeze_force_n_max", "box_dropped",
                 "commanded_joint_limit_violations", "joint_velocity_max_fraction_of_limit", "box_touched_while_held")
#: the figures the script prints, in this order (those the run has)
PRINTED_KEYS = ("mode", "goal_changes", "box_final_position_error_m", "closed_chain_command_error_max_m",
                "closed_chain_position_error_max_m", "closed_chain_rotation_error_max_rad", "via_point_error_max_m",
                "joint_limit_violations", "realtime_factor", "realtime_factor_cpu", "tick_latency_ms_p50",
                "tick_latency_ms_p99", *PHYSICAL_KEYS, "clearance_min_m", "clearance_min_unrepaired_m",
                "clearance_margin_m", "clearance_allowance_m", "repairs", "stopped", "stop_time_s", "stop_reason")
#: exit statuses of ``diagrams/pick_and_place.py`` beyond 0 (every target met) and 2 (refused before the run)
EXIT_TARGET_MISSED, EXIT_SAFE_STOP = 3, 4


def exit_status(summary: dict) -> int:
    """The script's exit status for a run's summary: 0 every target met, 4 a safe stop, 3 a target missed."""
    if summary.get("stopped"):
        return EXIT_SAFE_STOP
    return EXIT_TARGET_MISSED if summary.get("targets_missed") else 0


def summarize(task, carry, result) -> tuple[dict, dict | None]:
    """The summary of a run (JSON-ready) and, for a physical run, its per-tick series (else None).

    ``task``: the :class:`~drake_lfd.systems.pick_and_place.PickAndPlaceTask`;
    ``carry``: what :func:`~drake_lfd.systems.pick_and_place.add_pick_and_place` added;
    ``result``: the :class:`~drake_lfd.systems.simulation.SimulationResult`.
    """
    context, duration, planned = result.context, result.duration, result.planned
    # A run stopped early (the browser's stop button) ends where the simulator stopped.
    duration = min(duration, context.get_time())
    messages = list(task.messages)
    rows = carry.telemetry.rows(context)
    leader_history = carry.telemetry.history(context, "leader")
    args = (task.skill, carry.stages, carry.ik)
    # The goals that took effect: a stream may go on past the run's end; live goals are known only now.
    controls = getattr(carry, "controls", None)
    controls_context = controls.GetMyContextFromRoot(context) if controls is not None else None
    events = task.goal_events if controls is None else controls.events(controls_context)
    goal_events = [e for e in events if e[0] <= duration + 1e-9]
    if task.physical:
        summary = physical_summary(*args, rows, carry.measured_log.FindLog(context), carry.station,
                                   goal_events, task.scenario, duration, result.wall, messages, leader_history)
    else:
        summary = kinematic_summary(*args, rows, goal_events, task.scenario, duration, result.wall, messages,
                                    leader_history)
    series = summary.pop("_series", None)
    if controls is not None:
        summary["interactive"] = interactive_summary(controls, controls_context, messages)
    summary["box_width_m"] = task.scenario.box.width
    summary["speed_governor"] = task.governed
    if carry.governor is not None:
        summary.update(governor_summary(carry.governor, duration, planned, messages))
    summary["coupled"] = not task.options.uncoupled
    # The initial adaptation is not a re-adaptation: one per tick whose goal changed.
    summary["leader_readaptations"] = len(leader_history) - 1
    # Late changes whose plan joins the demonstration's path by the next keyframe (systems/late_change.py).
    blends = [(t, traj.meta) for t, traj in leader_history if "late_change_blend_until" in traj.meta]
    summary["late_change_blends"] = len(blends)
    for t, m in blends:
        if m.get("late_change_during_morph"):
            summary["messages"].append(
                f"the goal change at {t:.2f} s (skill time {m['anchor_time']:.2f} s) came while a late change's "
                f"plan was under way, just before its keyframe: the plan in effect morphed into the demonstration's "
                f"path to the new goal by {m['late_change_blend_until']!r}")
            continue
        if "late_change_board_rise_m" in m:
            summary["messages"].append(
                f"the goal change at {t:.2f} s (skill time {m['anchor_time']:.2f} s) is a change of board "
                f"({m['late_change_board_rise_m'] * 100:+.0f} cm) just before the box is due in front of the rack: "
                f"its plan is the plan in effect morphed into the demonstration's path to the other board by "
                f"{m['late_change_blend_until']!r}")
            continue
        summary["messages"].append(
            f"the goal change at {t:.2f} s (skill time {m['anchor_time']:.2f} s) came late: adapted alone it would "
            f"pass a keyframe of the carry {m['late_change_keyframe_speed']:.2f} m/s off the demonstration's "
            f"velocity and swing past it, so its plan joins the demonstration's path by "
            f"{m['late_change_blend_until']!r}")
    if getattr(task, "goal_stream", None) is not None:
        summary["goal_stream"] = task.goal_stream.summary()
    if getattr(carry, "watchdog", None) is not None:
        stop = carry.watchdog.stop_record(context)
        summary.update(stop)
        if stop["stopped"]:
            summary["messages"].append(f"safe stop at {stop['stop_time_s']:.2f} s (skill time "
                                       f"{stop['stop_phase_s']:.2f} s): {stop['stop_reason']}; the arms held "
                                       "where they were and the grasp as it was")
    if summary["box_dropped"]:
        summary["messages"].append(f"the box was dropped: while held it left the palms (up to "
                                   f"{summary['box_palm_midpoint_offset_max_m'] * 100:.1f} cm from their midpoint)")
    elif summary["box_held"] and not summary["box_placed"]:
        summary["messages"].append("the box was not placed: the run ended before the release, or the box did not "
                                   "end at the final slot")
    summary.update(clearance_summary(task, carry, context))
    for why in summary.get("repair_failures", []):
        summary["messages"].append(f"a goal change refused, no free path to it (the plan in effect kept): {why}")
    summary["targets_missed"] = missed_targets(summary)
    for miss in summary["targets_missed"]:
        summary["messages"].append(f"target missed: {miss}")
    # CPU time as well: on a shared machine wall time also measures the neighbours.
    summary["realtime_factor_cpu"] = float(duration / result.cpu) if result.cpu > 0 else None
    for key in ("realtime_factor", "realtime_factor_cpu"):
        if summary.get(key) is None or not np.isfinite(summary[key]):
            mark_undefined(summary, key, "the run took no measurable time")
    summary["recording"] = result.recorded
    return summary, series


def interactive_summary(controls, context, messages: list) -> dict:
    """What the browser's controls did: each goal they passed on, swaps refused, goals held, the stop."""
    log = controls.log(context)
    held = controls.held(context)
    for s in held:
        until = f"to {s['until_s']:.2f} s" if s["until_s"] is not None else "on"
        messages.append(f"browser goal from {s['from_s']:.2f} s {until} out of reach (up to "
                        f"{s['max_distance_m'] * 100:.1f} cm from the goal held; {s['reason']})")
    for r in log.refused:
        messages.append(f"leader swap at {r['time_s']:.2f} s refused: {r['reason']}")
    return {"goals": [{"time": float(t), "goal": g.name, "leader": g.leader,
                       "position": [float(v) for v in g.goal_pose[:3]]} for t, g in log.events],
            "swaps_refused": [dict(r) for r in log.refused], "held_unreachable": held,
            "stopped_at_s": log.stopped_at}


def write_trace(path, series: dict) -> None:
    """The per-tick series of a physical run as CSV (one column per series, a header row), written atomically."""
    cols = list(series)
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack([series[c] for c in cols]), delimiter=",", header=",".join(cols), comments="",
               fmt="%.6g")
    write_atomic(path, buf.getvalue())


def governor_summary(governor, duration: float, planned: float, messages: list) -> dict:
    """How far the speed governor slowed the phase, how much longer the run took, how far the IK lagged."""
    glog = np.asarray(governor.log, float)
    out = {"speed_scale_min": float(glog[:, 2].min()), "time_scaling_extra_s": float(duration - planned),
           "ik_lag_max_m": float(glog[:, 4].max())}
    if out["speed_scale_min"] < 1.0:
        messages.append(f"the speed governor slowed the motion to {out['speed_scale_min']:.2f} of its pace "
                        f"(the adapted plan asked up to {np.nanmax(glog[:, 3]):.2f} of a joint's velocity limit); "
                        f"the run took {duration - planned:.2f} s longer")
    waited = glog[glog[:, 4] > governor.lag_ok]
    if len(waited):
        messages.append(f"the IK fell up to {glog[:, 4].max() * 1e3:.0f} mm behind its target between skill times "
                        f"{waited[0, 1]:.2f} and {waited[-1, 1]:.2f} s (out of reach or at a joint limit): the "
                        "phase waited for it")
    return out


def kinematic_summary(skill, stages, ik, rows, goal_events, scenario, duration, wall, messages, leader_history):
    t = np.array([r["t"] for r in rows])
    ph = np.array([r.get("phase", r["t"]) for r in rows])  # the skill's time (the governor's phase)
    q = np.array([r["q"] for r in rows])
    t_a, t_b = skill.hold_interval
    transport = (ph >= t_a + 1.0 / 15) & (ph <= t_b - 1.0 / 30)
    T_obj = stages.coupling.T_obj
    # Commanded closed chain: the follower command vs X_W1 * T_obj (eq. 9).
    lc = np.array([r["leader_cmd"] for r in rows])
    fc = np.array([r["follower_cmd"] for r in rows])
    cp, cr = closed_chain_error(lc[transport], fc[transport], T_obj)
    # Executed closed chain: FK of the joint angles the IK produced.
    ex = [ik.tcp_poses(qi) for qi in q]
    # el, er: the leader's and the follower's palms (the order T_obj and the commands are in).
    el = np.array([rigid_transform_to_pose7(e[skill.leader_side]) for e in ex])
    er = np.array([rigid_transform_to_pose7(e[skill.follower_side]) for e in ex])
    ep, erot = closed_chain_error(el[transport], er[transport], T_obj)
    # Via-points of every adaptation that lie ahead of it.
    via_err = 0.0
    for t_adapt, traj in leader_history:
        goal = [g for te, g in goal_events if g.revision == traj.revision][0]
        plan = stages.task.plan(goal)
        anchor = traj.meta.get("anchor_time", t_adapt)  # on the trajectory's own time axis
        for tv, pv in zip(plan.times, plan.leader):
            if tv >= anchor - 1e-9:
                via_err = max(via_err, float(np.linalg.norm(traj.at(tv)[:3] - pv[:3])))
    lo = np.concatenate([ik.limits["left"][0], ik.limits["right"][0]])
    hi = np.concatenate([ik.limits["left"][1], ik.limits["right"][1]])
    vmax = ik.joint_velocity_limits
    dq = np.abs(np.diff(q, axis=0)) / np.maximum(np.diff(t)[:, None], 1e-9)
    violations = int(np.sum(np.any((q < lo - 1e-9) | (q > hi + 1e-9), axis=1)) +
                     np.sum(np.any(dq > vmax * (1 + 1e-6) + 1e-9, axis=1)))
    box_final = rows[-1]["box"]
    goal_final = goal_events[-1][1].goal_pose
    box_err = float(np.linalg.norm(box_final[:3] - goal_final[:3]))
    box = np.array([r["box"] for r in rows])
    outcome = box_outcome(box, el, er, ph, skill.hold_interval, goal_final)
    # Tracking: executed tcp vs the command at the same tick (leader first, as el, er).
    trk_l = np.linalg.norm(el[:, :3] - lc[:, :3], axis=1)
    trk_r = np.linalg.norm(er[:, :3] - fc[:, :3], axis=1)
    track_l_hold = float(trk_l[transport].max()) if transport.any() else 0.0
    track_r_hold = float(trk_r[transport].max()) if transport.any() else 0.0
    track_l, track_r = float(trk_l[1:].max()), float(trk_r[1:].max())
    lat = stages.latency.percentiles_ms((50, 99))
    nonfinite = bool(not np.all(np.isfinite(q)))
    worst_track = max(track_l_hold, track_r_hold)
    if worst_track > 0.005:
        messages.append(f"the IK saturated (tracking error up to {worst_track * 1e3:.1f} mm while holding the box): "
                        "a goal or the motion to it is outside what the arms reach within their joint limits")
    if box_err > 0.02:
        messages.append(f"box ended {box_err * 100:.1f} cm from the goal slot {goal_events[-1][1].name!r}: goal not reached")
    return {
        "mode": "kinematic",
        "duration_s": duration,
        "goal_changes": len(goal_events) - 1,
        "goals": [{"time": te, "slot": g.name} for te, g in goal_events],
        "closed_chain_command_error_max_m": float(cp.max()) if cp.size else 0.0,
        "closed_chain_command_error_max_rad": float(cr.max()) if cr.size else 0.0,
        "closed_chain_position_error_max_m": float(ep.max()) if ep.size else 0.0,
        "closed_chain_rotation_error_max_rad": float(erot.max()) if erot.size else 0.0,
        "via_point_error_max_m": via_err,
        "box_final_position_error_m": box_err,
        **outcome,
        "joint_limit_violations": violations,
        "ik_tracking_error_max_m": float(max(track_l, track_r)),
        "nonfinite_joint_commands": nonfinite,
        "realtime_factor": float(duration / wall) if wall > 0 else None,
        "tick_latency_ms_p50": lat[50],
        "tick_latency_ms_p99": lat[99],
        "ticks": len(rows),
        "messages": messages,
    }


def physical_summary(skill, stages, ik, rows, measured, station, goal_events, scenario, duration, wall,
                     messages, leader_history):
    """The kinematic summary, executed figures from the *measured* joints, and what only contact shows.

    Commanded figures (IK tracking, commanded closed chain, via-points) come
    from the IK's joint angles as in kinematic mode; the executed closed
    chain (``closed_chain_position_error_max_m`` / ``_rotation_error_max_rad``,
    during transport, vs the same ``T_obj``) and ``joint_limit_violations``
    from the plant's joint angles.  ``box_slip_max_m``: largest motion of the
    box's centre in the leader palm's measured frame while held, from where it
    sat at the grasp; ``box_tilt_max_rad``: largest angle of the box's z axis
    from the vertical while held and at the end; ``squeeze_force_n_*``: per
    tick the mean of the two palms' contact forces along the box's y axis,
    over the held ticks; ``box_dropped`` / ``box_placed``: :func:`box_outcome`
    (the same as in kinematic mode).  A metric of the hold is ``None`` (with the
    reason under ``undefined``) when the run ended before the grasp.
    """
    t_meas, q_meas = measured.sample_times(), measured.data().T
    n = min(len(rows), len(t_meas))
    rows, t_meas, q_meas = rows[:n], t_meas[:n], q_meas[:n]
    summary = kinematic_summary(skill, stages, ik, rows, goal_events, scenario, duration, wall, messages,
                                leader_history)
    executed = kinematic_summary(skill, stages, ik, [dict(r, q=q_meas[k]) for k, r in enumerate(rows)],
                                 goal_events, scenario, duration, wall, [], leader_history)
    summary["mode"] = "physical"
    summary["commanded_joint_limit_violations"] = summary["joint_limit_violations"]
    summary["joint_limit_violations"] = executed["joint_limit_violations"]
    summary["palm_tracking_error_max_m"] = executed["ik_tracking_error_max_m"]
    q_cmd = np.array([r["q"] for r in rows])
    limits, vfrac, cmd_frac = _joint_limit_figures(ik, t_meas, q_meas, q_cmd)
    summary.update(limits)
    t = np.array([r["t"] for r in rows])
    ph = np.array([r.get("phase", r["t"]) for r in rows])
    box = np.array([r["box"] for r in rows])
    box[:, 3:] /= np.linalg.norm(box[:, 3:], axis=1, keepdims=True)  # the plant's quaternion drifts ~1e-6
    t_a, t_b = skill.hold_interval
    held = (ph >= t_a) & (ph <= t_b - 1.0 / TICK_HZ)
    transport = (ph >= t_a + 2.0 / TICK_HZ) & (ph <= t_b - 1.0 / TICK_HZ)
    ex = [ik.tcp_poses(qi) for qi in q_meas]
    # el, er: the leader's and the follower's palms (the order T_obj and the commands are in).
    el = np.array([rigid_transform_to_pose7(e[skill.leader_side]) for e in ex])
    er = np.array([rigid_transform_to_pose7(e[skill.follower_side]) for e in ex])
    grip = _box_in_palms(el, er, box, held)
    tilts = [_tilt(b) for b in box[held]] + [_tilt(box[-1])]
    ep, erot = closed_chain_error(el[transport], er[transport], stages.coupling.T_obj)
    # The palms stop at the faces where the box resists the squeeze: the chain closed through the faces.
    T_faces = grasp_transform_from_size(scenario.box.width, skill.leader_side, 0.0,
                                        np.deg2rad(scenario.grasp.palm_roll_deg))
    ep_faces, _ = closed_chain_error(el[transport], er[transport], T_faces)
    per_tick, touched = _squeeze(station.systems["squeeze_monitor"].log, scenario, t, ph, t_a, t_b)
    goal_final = goal_events[-1][1].goal_pose
    box_err = float(np.linalg.norm(box[-1, :3] - goal_final[:3]))
    slip_t, turn = grip["slip"], grip["turn"]
    outcome = box_outcome(box, el, er, ph, (t_a, t_b), goal_final)
    tt = t[transport]
    summary.update({
        "box_final_position_error_m": box_err,
        "box_slip_max_m": float(slip_t.max()) if slip_t.size else None,
        "box_slip_max_at_s": float(t[held][np.argmax(slip_t)]) if slip_t.size else None,
        "box_tilt_max_rad": float(max(tilts)),
        "box_turn_in_palms_max_rad": float(turn.max()) if turn.size else None,
        "box_touched_while_held": touched,
        "squeeze_force_n_mean": float(per_tick.mean()) if held.any() else None,
        "squeeze_force_n_max": float(per_tick.max()) if held.any() else None,
        "squeeze_force_n_min": float(per_tick.min()) if held.any() else None,
        **outcome,
        "closed_chain_position_error_max_m": float(ep.max()) if ep.size else 0.0,
        "closed_chain_rotation_error_max_rad": float(erot.max()) if erot.size else 0.0,
        "closed_chain_error_max_at_s": float(tt[np.argmax(ep)]) if ep.size else 0.0,
        "closed_chain_position_error_vs_faces_max_m": float(ep_faces.max()) if ep.size else 0.0,
        "contact_model": scenario.simulation.contact_model,
        "discrete_contact_approximation": scenario.simulation.discrete_contact_approximation,
        "time_step_s": scenario.simulation.time_step,
    })
    ep_all, er_all = closed_chain_error(el, er, stages.coupling.T_obj)
    summary["_series"] = _physical_series(t, ph, held, transport, box, ep_all, er_all, grip, vfrac, cmd_frac)
    if touched:
        messages.append(f"while held the box touched {', '.join(touched)}: the arms' path to the goal runs "
                        "into the box")
    if not held.any():
        why = (f"the box was never held: the run ended at skill time {ph[-1]:.2f} s, before the grasp at "
               f"{t_a:.2f} s")
        for key in ("box_slip_max_m", "box_slip_max_at_s", "box_turn_in_palms_max_rad", "squeeze_force_n_mean",
                    "squeeze_force_n_max", "squeeze_force_n_min"):
            mark_undefined(summary, key, why)
    return summary


#: the box is dropped when it is this far (m) from the palms' midpoint while held
DROP_GAP_M = 0.03
#: the box is placed when, after the release, it ends this close (m) to the final slot and not this far below it
PLACE_RADIUS_M, PLACE_BELOW_M = 0.05, 0.02


def box_outcome(box, el, er, ph, hold_interval, goal_final) -> dict:
    """``box_dropped``, ``box_placed`` and the grip's worst gap -- one meaning in both modes.

    ``box`` (T, 7): the box per tick; ``el``, ``er`` (T, 7): the palms executed
    (forward kinematics of the joints the station has: the IK's in kinematic
    mode, the measured in physical); ``ph`` (T,): the skill's time;
    ``hold_interval``: the skill's ``(grasp, release)`` times.

    * ``box_dropped``: while held (skill time in the hold interval) the box's
      centre left the palms: more than :data:`DROP_GAP_M` from their midpoint.
    * ``box_placed``: the run reached the release, the box was not dropped, and
      it ended within :data:`PLACE_RADIUS_M` of the final goal slot and no
      more than :data:`PLACE_BELOW_M` below it.
    * ``box_held``: the run reached the grasp at all.
    """
    t_a, t_b = hold_interval
    held = (ph >= t_a) & (ph <= t_b - 1.0 / TICK_HZ)
    gap = np.linalg.norm(box[held, :3] - 0.5 * (el[held, :3] + er[held, :3]), axis=1)
    dropped = bool(gap.size and gap.max() > DROP_GAP_M)
    released = bool(ph[-1] >= t_b - 1.0 / TICK_HZ)
    err = float(np.linalg.norm(box[-1, :3] - goal_final[:3]))
    placed = bool(released and not dropped and err <= PLACE_RADIUS_M and box[-1, 2] >= goal_final[2] - PLACE_BELOW_M)
    return {"box_held": bool(held.any()), "box_dropped": dropped, "box_placed": placed,
            "box_palm_midpoint_offset_max_m": float(gap.max()) if gap.size else None}


def _tilt(p) -> float:
    """Angle of the box's z axis from the vertical, rad (pose7 ``p``)."""
    return float(np.arccos(np.clip(1 - 2 * (p[3] ** 2 + p[4] ** 2), -1, 1)))


def _joint_limit_figures(ik, t_meas, q_meas, q_cmd):
    """Which limit the measured joints broke: positions, or velocities (30 Hz differences) and by how much.

    Returns the summary's figures, and per tick (from the second) the fastest
    joint's fraction of its velocity limit, measured and commanded.
    """
    lo = np.concatenate([ik.limits["left"][0], ik.limits["right"][0]])
    hi = np.concatenate([ik.limits["left"][1], ik.limits["right"][1]])
    vmax = ik.joint_velocity_limits
    dt = np.maximum(np.diff(t_meas), 1e-9)[:, None]
    vfrac = (np.abs(np.diff(q_meas, axis=0)) / dt / vmax).max(axis=1)
    cmd_frac = (np.abs(np.diff(q_cmd, axis=0)) / dt / vmax).max(axis=1)
    figures = {
        "joint_position_limit_violations": int(np.sum(np.any((q_meas < lo - 1e-9) | (q_meas > hi + 1e-9), axis=1))),
        "joint_velocity_max_fraction_of_limit": float(vfrac.max()),
        "joint_velocity_max_at_s": float(t_meas[1:][np.argmax(vfrac)]),
        "commanded_joint_velocity_max_fraction_of_limit": float(cmd_frac.max()),
    }
    return figures, vfrac, cmd_frac


def _box_in_palms(el, er, box, held) -> dict:
    """While held: the box in the leader palm's measured frame, its slip and turn since the grasp, its
    distance from the palms' midpoint (``X_1O`` (H, 3), ``slip``, ``turn``, ``mid_gap`` (H,))."""
    X_1O_all = np.array([np.linalg.solve(pose7_to_matrix(el[k]), pose7_to_matrix(box[k]))
                         for k in np.flatnonzero(held)]).reshape(-1, 4, 4)
    X_1O = X_1O_all[:, :3, 3]
    # How far the box turned in the leader palm's frame since the grasp (pivoting in the grip).
    turn = (np.array([np.arccos(np.clip((np.trace(X_1O_all[0, :3, :3].T @ X[:3, :3]) - 1) / 2, -1, 1))
                      for X in X_1O_all]) if len(X_1O_all) else np.zeros(0))
    return {"X_1O": X_1O, "turn": turn,
            "mid_gap": np.linalg.norm(box[held, :3] - 0.5 * (el[held, :3] + er[held, :3]), axis=1),
            "slip": np.linalg.norm(X_1O - X_1O[0], axis=1) if len(X_1O) else np.zeros(0)}


def _squeeze(log, scenario, t, ph, t_a, t_b):
    """Per held tick the mean of the two palms' squeeze forces, N; what else touched the box while held."""
    ts, sq, _ = log.arrays()
    ph_s = np.interp(ts, t, ph)
    in_hold = (ph_s >= t_a) & (ph_s <= t_b - 1.0 / TICK_HZ)
    per_tick = sq[in_hold].mean(axis=1) if in_hold.any() else np.zeros(1)
    touched = sorted({name for k in np.flatnonzero(in_hold) for name in log.touching[k]
                      if name not in scenario.fixed_model_names})
    return per_tick, touched


def _physical_series(t, ph, held, transport, box, ep_all, er_all, grip, vfrac, cmd_frac) -> dict:
    """Per-tick series of a physical run, for ``--trace`` (plots and diagnosis); NaN where not held."""
    def over_hold(values):
        out = np.where(held, 0.0, np.nan)
        out[held] = values
        return out

    series = {"t": t, "phase": ph, "held": held.astype(float), "transport": transport.astype(float),
              "closed_chain_m": ep_all, "closed_chain_rad": er_all, "slip_m": over_hold(grip["slip"]),
              "tilt_rad": np.array([_tilt(b) for b in box]),
              "box_x": box[:, 0], "box_y": box[:, 1], "box_z": box[:, 2],
              "joint_speed_fraction": np.r_[0.0, vfrac][:len(t)],
              "commanded_joint_speed_fraction": np.r_[0.0, cmd_frac][:len(t)],
              "turn_in_palm_rad": over_hold(grip["turn"])}
    X_1O = grip["X_1O"]
    for i, axis in enumerate("xyz"):  # the slip's components in the leader palm's frame
        series[f"slip_{axis}_m"] = np.full(len(t), np.nan)
        if len(X_1O):
            series[f"slip_{axis}_m"][held] = X_1O[:, i] - X_1O[0, i]
    return series
