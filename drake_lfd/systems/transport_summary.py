"""The human-robot transport run's summary: tracking, the filter, the followers, the closed chain, timing.

:func:`summarize` is the JSON ``diagrams/human_robot_transport.py --summary``
writes; :func:`plot_run` draws the run's figure.

Summary keys (SI units): ``hand_tracking_error_m`` (mean, also ``_p95``/``_max``,
position of valid tracked hands vs truth), ``via_point_vs_truth_error_*`` (the
filtered via-points vs truth, including the holds: the fused box pose vs the true box,
or with ``--per-hand`` each filtered hand vs its true hand), ``follower_error_max_m``
(palms, by forward kinematics of the joint angles, vs the coupled target they
were commanded towards, on ticks after the grasp with valid tracking; ``_any``
over every tick), ``closed_chain_position_error_max_m`` (follower palm vs
leader palm * T_obj after the grasp), ``frames_lost`` (frames with a hand
invalid), ``holds`` / ``stops`` / ``resumes`` (entries into those filter
modes), ``via_point_speed_max_m_s`` and the limit, ``realtime_factor``,
``tick_latency_ms_p50/p99`` (wall time per 30 Hz step of the whole diagram),
``vision_ms_p99``, ``lfd_latency_ms_p99``, ``stopped`` (no hand ever seen);
per follower ``*_adaptations_approach/_carry`` (adaptations, one a tick),
``*_adapter_via_error_max_m/_rad`` (each adaptation's trajectory at its via
times vs the via-points it was conditioned on), ``*_rate_limited_ticks``;
``command_speed_max_m_s`` / ``command_angular_speed_max_rad_s`` (palm
commands, tick to tick) and their limits, ``command_step_while_stopped_max_m``,
``follower_to_coupled_via_point_max_m`` (palms vs the coupled via-point of the
carry adaptation), ``stage_ms`` (p50/p99 per stage of the tick, wall; and
``tick_cpu``); ``commanded_chain_position_error_max_m`` / ``_rotation_..._rad``
(the commands' closed chain after the grasp), ``command_speed_max_approach_m_s``
/ ``_carry_`` and the approach's limits; with the fusion: ``fusion_modes``
(ticks per mode), ``fusion_gated_hand_ticks``, ``fusion_disagreement_max_m`` /
``_rad``, ``fusion_disagreement_stop_ticks``, ``fusion_never_started``,
``fusion_ms_p50/p99``, ``grasp_velocity_mismatch_m_s`` / ``_rad_s`` (the palms'
last full approach tick vs the grasp targets' velocity).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from drake_lfd.coupling import closed_chain_error
from drake_lfd.demos import load_demo
from drake_lfd.files import write_atomic
from drake_lfd.se3 import log_map, quat_rotate, rotation_angle_between
from drake_lfd.summary_json import mark_undefined
from drake_lfd.systems.lfd import TICK_HZ, rigid_transform_to_pose7


def truth_beside(path: Path):
    """``(t, poses (T, 2, 7))`` of the true hands from truth_left/right.csv beside the input, or ``(None, None)``."""
    tl, tr = path.parent / "truth_left.csv", path.parent / "truth_right.csv"
    if tl.exists() and tr.exists():
        a, b = load_demo(tl), load_demo(tr)
        return a.t, np.stack([a.values, b.values], axis=1)
    return None, None


def truth_box_beside(path: Path):
    """``(t, poses (T, 1, 7))`` of the true box from truth_box.csv beside the input, or ``(None, None)``."""
    tb = path.parent / "truth_box.csv"
    if tb.exists():
        b = load_demo(tb)
        return b.t, b.values[:, None, :]
    return None, None


def summarize(task, stages, result) -> dict:
    """The summary of a transport run (JSON-ready).

    ``task``: the :class:`~drake_lfd.systems.transport.TransportTask`;
    ``stages``: what :func:`~drake_lfd.systems.transport.add_transport_stages` added;
    ``result``: the :class:`~drake_lfd.systems.simulation.SimulationResult` (with per-step times).
    """
    s = stages
    summary = transport_summary(task.options, s.hand_source, s.safety, s.command, s.ik, s.q_log.FindLog(result.context),
                                task.T_obj, result.duration, result.wall, result.step_wall_ms, s.latency,
                                list(task.messages), task.filter, s.followers, task.limits)
    if task.fusion is not None:
        summary.update(fusion_metrics(s.safety, s.command, s.followers, task.T_obj, summary["messages"]))
        if summary["fusion_never_started"] and not summary["stopped"]:
            summary["stopped"] = True
    summary.update(commanded_chain(s.command, task.T_obj))
    approach = s.followers["leader"].max_step
    summary["command_speed_limit_approach_m_s"] = float(approach[0] * TICK_HZ)
    summary["command_angular_speed_limit_approach_rad_s"] = float(approach[1] * TICK_HZ)
    summary["stage_ms"] = stage_times(task.source, s.hand_source, s.safety, s.latency, result.step_wall_ms)
    sc = np.array(result.step_cpu_ms[1:] or [0.0])
    summary["stage_ms"]["tick_cpu"] = {"p50": float(np.percentile(sc, 50)), "p99": float(np.percentile(sc, 99)),
                                       "n": int(sc.size)}
    return summary


def commanded_chain(command, T_obj) -> dict:
    """The closed chain of the *commands* after the grasp (follower command vs leader command * T_obj), and
    the commands' fastest step before and after the grasp (m/s, rad/s; the largest of both palms)."""
    ticks = sorted(command.log)
    rows = [command.log[k] for k in ticks if command.log[k][2] >= command.t_grasp - 1e-9]
    out = {"commanded_chain_position_error_max_m": None, "commanded_chain_rotation_error_max_rad": None}
    if rows:
        cp, cr = closed_chain_error(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), T_obj)
        out = {"commanded_chain_position_error_max_m": float(cp.max()),
               "commanded_chain_rotation_error_max_rad": float(cr.max())}
    for phase in ("approach", "carry"):
        v = w = 0.0
        for a, b in zip(ticks[:-1], ticks[1:]):
            grasped = command.log[b][2] >= command.t_grasp - 1e-9
            if grasped != (phase == "carry"):
                continue
            dt = (b - a) / TICK_HZ
            for col in (0, 1):
                c0, c1 = command.log[a][col], command.log[b][col]
                v = max(v, float(np.linalg.norm(c1[:3] - c0[:3])) / dt)
                w = max(w, float(rotation_angle_between(c1[3:], c0[3:])) / dt)
        out[f"command_speed_max_{phase}_m_s"], out[f"command_angular_speed_max_{phase}_rad_s"] = v, w
    return out


def fusion_metrics(safety, command, followers, T_obj, messages) -> dict:
    """What the fusion of both hands did: modes, dropped hands, stops, and the grasp's velocity match."""
    hist = safety.fused_history
    out = {"fusion_modes": {}}
    for h in hist:
        out["fusion_modes"][h.mode] = out["fusion_modes"].get(h.mode, 0) + 1
    # A hand seen but not used: the gate dropped it (against the other hand or the prediction).
    dropped = [h for h in hist if h.mode in ("left only", "right only") and np.isfinite(h.disagreement[0])]
    out["fusion_gated_hand_ticks"] = len(dropped)
    out["fusion_disagreement_max_m"] = float(np.nanmax([h.disagreement[0] for h in hist] + [0.0]))
    out["fusion_disagreement_max_rad"] = float(np.nanmax([h.disagreement[1] for h in hist] + [0.0]))
    stops = [h for h in hist if h.mode == "disagree"]
    out["fusion_disagreement_stop_ticks"] = len(stops)
    if stops:
        messages.append(f"a reported stop: {stops[0].reason} (from {stops[0].time:.2f} s, {len(stops)} ticks)")
    out["fusion_never_started"] = bool(hist) and not any(h.valid for h in hist)
    if out["fusion_never_started"]:
        reasons = {h.reason for h in hist if h.reason}
        why = max(reasons, key=lambda r: sum(h.reason == r for h in hist)) if reasons else "no hand seen"
        messages.append(f"the box estimate never started, the robot stayed where it started (a reported stop): {why}")
    if dropped:
        messages.append(f"the gate dropped a hand on {len(dropped)} ticks, e.g. at {dropped[0].time:.2f} s: "
                        f"{dropped[0].reason}")
    out["fusion_ms_p50"] = float(np.percentile(safety.fusion_ms, 50)) if safety.fusion_ms else None
    out["fusion_ms_p99"] = float(np.percentile(safety.fusion_ms, 99)) if safety.fusion_ms else None
    # The palms' velocity over the last full tick before the grasp vs the grasp targets' (the velocity via-point).
    out["grasp_velocity_mismatch_m_s"] = out["grasp_velocity_mismatch_rad_s"] = None
    ticks = sorted(command.log)
    g = next((j for j, k in enumerate(ticks) if command.log[k][2] >= command.t_grasp - 1e-9), None)
    if g is not None and g >= 2:
        worst = [0.0, 0.0]
        for r, col in (("leader", 0), ("follower", 1)):
            by_tick = {a.tick: a for a in followers[r].history if a.mode == "approach"}
            j = g - 1 if command.log[ticks[g - 1]][2] - command.log[ticks[g - 2]][2] > 0.5 / TICK_HZ else g - 2
            a = by_tick.get(ticks[j])
            if a is None or a.grasp_velocity is None or j < 1:
                continue
            c1, c0 = command.log[ticks[j]][col], command.log[ticks[j - 1]][col]
            dt = (ticks[j] - ticks[j - 1]) / TICK_HZ
            v = (c1[:3] - c0[:3]) / dt
            w = quat_rotate(c0[3:], log_map(c1[3:], c0[3:])) / dt  # world frame
            worst[0] = max(worst[0], float(np.linalg.norm(v - a.grasp_velocity[:3])))
            worst[1] = max(worst[1], float(np.linalg.norm(w - a.grasp_velocity[3:])))
        out["grasp_velocity_mismatch_m_s"], out["grasp_velocity_mismatch_rad_s"] = worst
    return out


def plot_run(path: Path, safety, command, ik, q_log, limits, summary):
    """Three panels over time: palm error vs the commanded coupled via-point, via-point and command
    speeds vs their limits, the filter's mode and speed scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_q, q = q_log.sample_times(), q_log.data().T
    ticks = np.round(t_q * TICK_HZ).astype(int)
    fk = [ik.tcp_poses(qi) for qi in q]
    palms = np.array([[rigid_transform_to_pose7(f["left"]), rigid_transform_to_pose7(f["right"])] for f in fk])
    err_t, err = [], []
    for j in range(1, len(ticks)):
        cmd = command.log.get(int(ticks[j - 1]))
        if cmd is not None:
            err_t.append(t_q[j])
            err.append([np.linalg.norm(palms[j, 0, :3] - cmd[0][:3]), np.linalg.norm(palms[j, 1, :3] - cmd[1][:3])])
    err = np.array(err) * 1e3
    hist = safety.history
    ft = np.array([h.time for h in hist])
    fp = np.array([h.poses for h in hist])
    vs = np.linalg.norm(np.diff(fp[..., :3], axis=0), axis=2).max(axis=1) * TICK_HZ
    ct = sorted(command.log)
    cp = np.array([[command.log[k][0][:3], command.log[k][1][:3]] for k in ct])
    cs = np.linalg.norm(np.diff(cp, axis=0), axis=2).max(axis=1) * TICK_HZ
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    grasp = summary.get("grasp_time_s")
    ax[0].plot(err_t, err[:, 0], label="left palm (leader)")
    ax[0].plot(err_t, err[:, 1], label="right palm (follower)")
    ax[0].axhline(10.0, color="r", ls="--", lw=1, label="1 cm")
    ax[0].set_ylabel("palm vs command, mm")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].plot(ft[1:], vs, label="filtered via-points (box, or hands --per-hand)")
    ax[1].plot(np.array(ct[1:]) / TICK_HZ, cs, label="palm commands")
    ax[1].axhline(safety.filter.max_speed, color="C0", ls="--", lw=1, label="via-point limit")
    ax[1].axhline(limits[0], color="C1", ls="--", lw=1, label="palm limit")
    ax[1].set_ylabel("speed, m/s")
    ax[1].legend(loc="upper right", fontsize=8)
    modes = ["waiting", "tracking", "holding", "stopping", "stopped"]
    ax[2].step(ft, [modes.index(h.mode) for h in hist], where="post", label="filter mode")
    ax2 = ax[2].twinx()
    ax2.plot(ft, [h.speed_scale for h in hist], color="C2", label="speed scale")
    ax2.set_ylabel("speed scale")
    ax[2].set_yticks(range(len(modes)), modes)
    ax[2].set_xlabel("time, s")
    for a in ax:
        if grasp is not None:
            a.axvline(grasp, color="k", lw=0.8, ls=":")
    ax[0].set_title(f"human-robot transport, {summary['source']}: {summary['frames_lost']} of {summary['frames']} "
                    f"frames lost; grasp at {grasp} s (dotted)", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_atomic(path, buf.getvalue())
    plt.close(fig)


def stage_times(source, src, safety, latency, step_wall) -> dict:
    """p50 / p99 wall time (ms) per stage of the tick; ``ik_station_rest`` is the tick minus the Python stages
    (the C++ differential IK, the kinematic station, the framework's own work)."""
    per = {}
    if hasattr(source, "decode_ms"):
        per["decode"] = np.array(source.decode_ms[:len(source.track_ms)])
        per["track"] = np.array(source.track_ms)
    else:
        per["keypoint_row"] = np.array(src.frame_ms[1:])
    per["filter"] = np.array(safety.step_ms)
    if getattr(safety, "fusion_ms", None):
        per["fusion"] = np.array(safety.fusion_ms)
    for stage in ("leader_adapter", "follower_adapter"):
        per[stage] = np.array(list(latency.per_stage.get(stage, {}).values())) * 1e3
    per["tick"] = np.array(step_wall[1:])
    n = min(v.size for v in per.values())
    if n:
        per["ik_station_rest"] = per["tick"][:n] - sum(v[:n] for k, v in per.items() if k != "tick")
    return {k: {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "n": int(v.size)}
            for k, v in per.items() if v.size}


def _transitions(modes, into):
    return int(sum(1 for a, b in zip(modes[:-1], modes[1:]) if b == into and a != into))


def adapter_metrics(followers, command, hist, limits) -> dict:
    """How exactly each tick's adaptation met its via-points, and how far the command moved per tick."""
    out = {}
    for r, f in followers.items():
        ep, ea, n = 0.0, 0.0, {"approach": 0, "carry": 0}
        for a in f.history:
            idx = [int(np.argmin(np.abs(a.times - t))) for t in a.via_times]
            P = a.trajectory[idx]
            ep = max(ep, float(np.abs(P[:, :3] - a.via_poses[:, :3]).max(initial=0.0)))
            ea = max(ea, float(rotation_angle_between(P[:, 3:], a.via_poses[:, 3:]).max(initial=0.0)))
            n[a.mode] += 1
        out[f"{r}_adaptations_approach"] = n["approach"]
        out[f"{r}_adaptations_carry"] = n["carry"]
        out[f"{r}_rate_limited_ticks"] = int(sum(a.limited for a in f.history))
        out[f"{r}_adapter_via_error_max_m"] = ep
        out[f"{r}_adapter_via_error_max_rad"] = ea
    out["adaptations_per_tick"] = float(np.mean([len(f.history) for f in followers.values()]) /
                                        max(len(command.log), 1))
    ticks = sorted(command.log)
    cmd = np.array([[command.log[k][0], command.log[k][1]] for k in ticks]) if ticks else np.zeros((0, 2, 7))
    if len(ticks) > 1:
        dt = np.diff(np.array(ticks)) / TICK_HZ
        sp = np.linalg.norm(np.diff(cmd[..., :3], axis=0), axis=2) / dt[:, None]
        an = rotation_angle_between(cmd[1:, :, 3:], cmd[:-1, :, 3:]) / dt[:, None]
        out["command_speed_max_m_s"] = float(sp.max())
        out["command_angular_speed_max_rad_s"] = float(an.max())
        modes = {int(round(h.time * TICK_HZ)): h.mode for h in hist}
        # A command held while stopped: the step into each tick whose previous tick was already stopped.
        held = [float(np.abs(cmd[j + 1, :, :3] - cmd[j, :, :3]).max()) for j in range(len(ticks) - 1)
                if modes.get(ticks[j] - 1) == "stopped" and modes.get(ticks[j]) == "stopped"]
        out["command_step_while_stopped_max_m"] = max(held) if held else None
    out["command_speed_limit_m_s"], out["command_angular_speed_limit_rad_s"] = limits
    return out


def transport_summary(args, src, safety, command, ik, q_log, T_obj, duration, wall, step_wall, latency, messages,
                      filt, followers=None, limits=(np.inf, np.inf)) -> dict:
    """The summary's figures (the keys are listed in the module doc)."""
    obs, hist = src.observations, safety.history
    out = {"source": args.source, "duration_s": duration, "frames": len(obs)}
    valid = np.array([o.valid for o in obs]) if obs else np.zeros((0, 2), bool)
    out["frames_lost"] = int((~valid.all(axis=1)).sum()) if obs else 0
    out["frames_valid_both"] = int(valid.all(axis=1).sum()) if obs else 0
    out["stopped"] = bool(len(obs) == 0 or not valid.any())
    if out["stopped"]:
        messages.append(f"no hand was ever detected in {len(obs)} frames: the robot stayed where it started "
                        "(a reported stop)")
    out.update(_tracking_figures(args, obs, valid, hist, messages))
    out.update(_filter_figures(hist, filt))
    out.update(_follower_figures(command, ik, q_log, T_obj, hist, followers))
    if followers is not None:
        out.update(adapter_metrics(followers, command, hist, limits))
    out["realtime_factor"] = float(duration / wall) if wall > 0 else float("inf")
    sw = np.array(step_wall[1:] or [0.0])
    out["tick_latency_ms_p50"] = float(np.percentile(sw, 50))
    out["tick_latency_ms_p99"] = float(np.percentile(sw, 99))
    fm = np.array(src.frame_ms or [0.0])
    out["vision_ms_p50"] = float(np.percentile(fm, 50))
    out["vision_ms_p99"] = float(np.percentile(fm, 99))
    out["lfd_latency_ms_p99"] = latency.percentiles_ms((50, 99))[99]
    if out["follower_error_max_m"] is not None and out["follower_error_max_m"] > 0.01:
        messages.append(f"the follower was {out['follower_error_max_m'] * 1e3:.1f} mm from its coupled target at "
                        "worst while tracking (the IK saturated: reach or joint speed)")
    for key, why in _UNDEFINED_WHY.items():
        v = out.get(key)
        if isinstance(v, float) and not np.isfinite(v):
            mark_undefined(out, key, why)
    out["messages"] = messages
    return out


#: why a metric of the transport summary can be undefined (it is then null in the JSON, with this reason)
_UNDEFINED_WHY = {
    "hand_tracking_error_m": "no frame had a tracked hand to compare with the truth",
    "hand_tracking_error_p95_m": "no frame had a tracked hand to compare with the truth",
    "hand_tracking_error_max_m": "no frame had a tracked hand to compare with the truth",
    "via_point_vs_truth_error_mean_m": "the safety filter never held a valid via-point",
    "via_point_vs_truth_error_max_m": "the safety filter never held a valid via-point",
    "realtime_factor": "the run took no measurable wall time",
}


def _tracking_figures(args, obs, valid, hist, messages) -> dict:
    """Tracked hands and filtered via-points against the true hands (truth files beside the input), m / rad."""
    t_truth, truth = truth_beside(args.input)
    if truth is None or not obs:
        messages.append("no truth files beside the input: hand_tracking_error_m not computed")
        return {"hand_tracking_error_m": None}
    out = {}
    frame_t = np.array([o.time for o in obs])
    idx = np.clip(np.searchsorted(t_truth, frame_t - 1e-9), 0, len(t_truth) - 1)
    P = np.array([o.poses for o in obs])
    e = np.linalg.norm(P[..., :3] - truth[idx, :, :3], axis=2)[valid]
    out["hand_tracking_error_m"] = float(e.mean()) if e.size else float("nan")
    out["hand_tracking_error_p95_m"] = float(np.percentile(e, 95)) if e.size else float("nan")
    out["hand_tracking_error_max_m"] = float(e.max()) if e.size else float("nan")
    if args.source == "video" and e.size:
        a = rotation_angle_between(P[..., 3:], truth[idx, :, 3:])[valid]
        out["hand_tracking_rotation_error_mean_rad"] = float(a.mean())
        out["hand_tracking_rotation_error_max_rad"] = float(a.max())
    fpos, ft = np.array([h.poses for h in hist]), np.array([h.time for h in hist])
    fvalid = np.array([h.valid for h in hist])
    t_ref, ref = t_truth, truth
    if fpos.shape[1] == 1:
        # The filter holds one fused box pose: its truth is the box's, not a hand's.
        t_ref, ref = truth_box_beside(args.input)
        if ref is None:
            messages.append("no truth_box.csv beside the input: via_point_vs_truth_error_* not computed")
            return out
    ti = np.clip(np.searchsorted(t_ref, ft - 1e-9), 0, len(t_ref) - 1)
    ev = np.linalg.norm(fpos[..., :3] - ref[ti, :, :3], axis=2).max(axis=1)
    out["via_point_vs_truth_error_mean_m"] = float(ev[fvalid].mean()) if fvalid.any() else float("nan")
    out["via_point_vs_truth_error_max_m"] = float(ev[fvalid].max()) if fvalid.any() else float("nan")
    return out


def _filter_figures(hist, filt) -> dict:
    """The safety filter's mode changes and its via-points' speeds against its limits."""
    modes = [h.mode for h in hist]
    fpos, ft = np.array([h.poses for h in hist]), np.array([h.time for h in hist])
    dt = np.maximum(np.diff(ft), 1e-9)
    sp = np.linalg.norm(np.diff(fpos[..., :3], axis=0), axis=2).max(axis=1) / dt if len(ft) > 1 else np.zeros(1)
    ang = rotation_angle_between(fpos[1:, :, 3:], fpos[:-1, :, 3:]).max(axis=1) / dt if len(ft) > 1 else np.zeros(1)
    return {"holds": _transitions(modes, "holding"), "stops": _transitions(modes, "stopping"),
            "resumes": int(sum(1 for a, b in zip(modes[:-1], modes[1:]) if a in ("stopping", "stopped")
                               and b == "tracking")),
            "via_point_speed_max_m_s": float(sp.max()), "via_point_speed_limit_m_s": filt.max_speed,
            "via_point_angular_speed_max_rad_s": float(ang.max()),
            "via_point_angular_speed_limit_rad_s": filt.max_angular_speed,
            "speed_scale_min_after_start": float(min([h.speed_scale for h in hist if h.time > 1.0] or [1.0]))}


def _follower_figures(command, ik, q_log, T_obj, hist, followers) -> dict:
    """The joints, and the palms (FK of the joints) against their commands and on the closed chain."""
    t_q, q = q_log.sample_times(), q_log.data().T
    lo = np.concatenate([ik.limits["left"][0], ik.limits["right"][0]])
    hi = np.concatenate([ik.limits["left"][1], ik.limits["right"][1]])
    out = {"nonfinite_joint_commands": bool(not np.all(np.isfinite(q))),
           "joint_limit_violations": int(np.sum(np.any((q < lo - 1e-9) | (q > hi + 1e-9), axis=1)))}
    fk = [ik.tcp_poses(qi) for qi in q]
    el = np.array([rigid_transform_to_pose7(f["left"]) for f in fk])
    er = np.array([rigid_transform_to_pose7(f["right"]) for f in fk])
    ticks = np.round(t_q * TICK_HZ).astype(int)
    valid_at = {int(round(h.time * TICK_HZ)): h.valid for h in hist}
    # The joint angles logged at tick k are the IK's answer to the command of tick k-1.
    err_valid, err_all, grasped_rows, err_cv = [], [], [], []
    carry_via = {}
    if followers is not None:
        # The coupled via-point each follower's carry adaptation was conditioned on, per tick.
        for a, b in zip(followers["leader"].history, followers["follower"].history):
            if a.mode == "carry" and a.tick == b.tick:
                carry_via[a.tick] = (a.via_poses[-1], b.via_poses[-1])
    for j in range(1, len(ticks)):
        cmd = command.log.get(int(ticks[j - 1]))
        if cmd is None:
            continue
        e = max(np.linalg.norm(el[j, :3] - cmd[0][:3]), np.linalg.norm(er[j, :3] - cmd[1][:3]))
        err_all.append(e)
        if cmd[2] >= command.t_grasp - 1e-9:  # grasped
            grasped_rows.append(j)
            if valid_at.get(int(ticks[j - 1]), False):
                err_valid.append(e)
                cv = carry_via.get(int(ticks[j - 1]))
                if cv is not None:
                    err_cv.append(max(np.linalg.norm(el[j, :3] - cv[0][:3]), np.linalg.norm(er[j, :3] - cv[1][:3])))
    out["follower_error_max_m"] = float(max(err_valid)) if err_valid else None
    out["follower_error_p99_m"] = float(np.percentile(err_valid, 99)) if err_valid else None
    out["follower_error_max_any_m"] = float(max(err_all)) if err_all else None
    out["follower_to_coupled_via_point_max_m"] = float(max(err_cv)) if err_cv else None
    g = np.array(grasped_rows, int)
    cp, cr = closed_chain_error(el[g], er[g], T_obj) if g.size else (np.zeros(0), np.zeros(0))
    out["closed_chain_position_error_max_m"] = float(cp.max()) if cp.size else None
    out["closed_chain_rotation_error_max_rad"] = float(cr.max()) if cr.size else None
    out["grasp_time_s"] = float(t_q[g[0]]) if g.size else None
    out["grasped_ticks"] = int(g.size)
    return out
