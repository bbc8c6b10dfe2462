"""Record a scripted kinesthetic-style dual-arm demonstration of a box carry.

A scripted teacher plans, in task space, both palms of ADAM approaching the
box on the table, squeezing it, lifting it, carrying it to a shelf slot,
setting it down, releasing it and retreating. Timing is human-like: every
segment is a minimum-jerk move (Flash & Hogan 1985) whose duration is drawn
a little uneven, with short pauses after the grasp and the placement, and
the two hands start and end their free moves slightly out of step. The hands
tremble a little (smoothed noise, sub-millimetre and sub-degree); while they
hold the box the tremor is the box's, so the two palms stay rigidly
coupled through it.

Every sample goes through the dual-arm IK (joint limits, collision check)
and what is recorded is the forward kinematics of the solution: poses the
arms actually reached. Output, in the demo CSV format of DESIGN.md (tcp
poses in the world frame, header ``x,y,z,qx,qy,qz,qw,time,phase``)::

    box_demo{tag}_left.csv, box_demo{tag}_right.csv
    box_demo{tag}_joints.csv   (time and the 12 arm angles, left then right)
    box_demo{tag}.yaml         (scenario, slot, seed, box, phase times)

with ``tag`` "" for seed 0 and ``_2``, ``_3`` for the repetitions. Run::

    python models/demos/record_box_demo.py            # all three demos
    python models/demos/record_box_demo.py --seed 7 --tag _7 --slot high_front
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RigidTransform, RotationMatrix

from drake_lfd.errors import DrakeLfdError
from drake_lfd.files import models_dir
from drake_lfd.systems.adam import ARM_SIDES
from drake_lfd.systems.dual_arm_ik import DualArmIK, palm_target_poses
from drake_lfd.systems.scenario import carry_waypoints, load_scenario

PHASES = ("approach", "grasp", "lift", "transport", "place", "release",
          "retreat")
#: Phases in which the palms hold the box (closed kinematic chain).
HOLDING = ("lift", "transport", "place")
#: The teacher's moves: (phase, nominal duration in s); move i goes from
#: keyframe i to keyframe i + 1. Placing is two moves: slide in, set down.
MOVES = (("approach", 2.0), ("grasp", 0.8), ("lift", 1.4),
         ("transport", 2.6), ("place", 1.0), ("place", 0.6),
         ("release", 0.6), ("retreat", 1.5))
#: Moves followed by a short pause (still labelled by the move's phase):
#: after squeezing, after setting the box down, and at the end, where the
#: teacher's hands come to rest before the recording stops.
PAUSE_AFTER = (1, 5, 7)
RATE_HZ = 30.0
#: Tremor: standard deviations of the smoothed noise.
TREMOR_POSITION = 3e-4
TREMOR_ANGLE = np.deg2rad(0.2)
TREMOR_WINDOW = 9
#: The box's tremor fades in after lift-off and out before touch-down over
#: this time, s, so a resting box is never pushed into its support.
TREMOR_RAMP = 0.3


@dataclasses.dataclass
class Keyframe:
    """A task-space keyframe of the teacher.

    Attributes
    ----------
    X_WO : RigidTransform
        Box-centre pose.
    gap : float
        Palm gap from the box faces, m; negative presses into the box.
    offsets : dict of str to RigidTransform
        Extra per-palm displacement (world translation, rotation about the
        tcp) of free hands; identity at and after contact.
    """

    X_WO: RigidTransform
    gap: float
    offsets: dict


def min_jerk(tau):
    """Minimum-jerk profile, s = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def slerp(R0, R1, s):
    """Rotation a fraction ``s`` of the way from ``R0`` to ``R1``."""
    q = Quaternion(R0.ToQuaternion()).slerp(s, R1.ToQuaternion())
    return RotationMatrix(q)


def lerp_pose(X0, X1, s):
    """Pose interpolation: straight-line translation, slerp rotation."""
    p = (1.0 - s) * X0.translation() + s * X1.translation()
    return RigidTransform(slerp(X0.rotation(), X1.rotation(), s), p)


def random_rotation(rng, angle):
    """A rotation by ``angle`` about a uniformly random axis."""
    axis = rng.normal(size=3)
    return RotationMatrix(AngleAxis(angle, axis / np.linalg.norm(axis)))


def free_hand_offsets(rng, back, up, out, angle):
    """Offsets of both free hands away from their grasp poses.

    The hands sit ``back`` towards the robot, ``up`` and ``out`` to their
    sides, each turned by about ``angle`` about a random axis, with a
    centimetre of person-to-person scatter.
    """
    offsets = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        p = np.array([-back, sign * out, up]) + rng.normal(scale=0.01,
                                                            size=3)
        R = random_rotation(rng, angle * rng.uniform(0.7, 1.3))
        offsets[side] = RigidTransform(R, p)
    return offsets


def keyframes(scenario, slot, rng):
    """The teacher's keyframes from rest, through the carry, to rest.

    The carry path is the scenario's (see
    :func:`drake_lfd.systems.scenario.carry_waypoints`): lift off the table
    while pulling the box back in front of the rack, carry it there to just
    above the slot's height, slide it in, set it down.

    Returns
    -------
    list of Keyframe
        One more than :data:`MOVES`.
    """
    X_pick, lifted, in_front, above_slot, X_slot = carry_waypoints(
        scenario, slot.name)
    zero = {side: RigidTransform() for side in ARM_SIDES}
    clearance = scenario.grasp.approach_clearance
    press = -scenario.grasp.press_depth
    return [
        Keyframe(X_pick, clearance + 0.04,
                 free_hand_offsets(rng, 0.08, 0.02, 0.03, np.deg2rad(12))),
        Keyframe(X_pick, clearance, zero),
        Keyframe(X_pick, press, zero),
        Keyframe(lifted, press, zero),
        Keyframe(in_front, press, zero),
        Keyframe(above_slot, press, zero),
        Keyframe(X_slot, press, zero),
        Keyframe(X_slot, clearance, zero),
        Keyframe(X_slot, clearance + 0.04,
                 free_hand_offsets(rng, 0.08, 0.03, 0.03, np.deg2rad(10))),
    ]


@dataclasses.dataclass
class Segment:
    """One timed move between two keyframes, then an optional pause."""

    phase: str
    start: float
    duration: float
    pause: float
    lag: dict

    @property
    def end(self):
        """Time at which the segment (and its pause) ends."""
        return self.start + self.duration + self.pause


def timeline(rng):
    """Human-like segment timing: uneven durations, pauses, hand lags."""
    segments, t = [], 0.0
    for i, (phase, nominal) in enumerate(MOVES):
        duration = nominal * rng.uniform(0.9, 1.12)
        pause = rng.uniform(0.12, 0.35) if i in PAUSE_AFTER else 0.0
        # Free hands are not perfectly in step; holding hands are.
        lag = {side: (0.0 if phase in HOLDING else
                      rng.uniform(-0.06, 0.06)) for side in ARM_SIDES}
        segments.append(Segment(phase, t, duration, pause, lag))
        t += duration + pause
    return segments


def smoothed_noise(rng, n, scale):
    """(n, 6) tremor: moving-average filtered white noise, std ``scale``."""
    raw = rng.normal(size=(n + TREMOR_WINDOW, 6))
    kernel = np.hanning(TREMOR_WINDOW + 2)[1:-1]
    kernel /= kernel.sum()
    smooth = np.stack([np.convolve(raw[:, i], kernel, mode="valid")[:n]
                       for i in range(6)], axis=1)
    smooth /= smooth.std(axis=0)
    return smooth * scale


def tremor_transform(row):
    """RigidTransform of one tremor sample (3 rotation-vector, 3 position)."""
    w = row[:3]
    angle = np.linalg.norm(w)
    R = RotationMatrix() if angle == 0 else RotationMatrix(
        AngleAxis(angle, w / angle))
    return RigidTransform(R, row[3:])


def box_tremor_weight(times, segments):
    """0..1 weight of the box's tremor: zero while it rests on a support."""
    holding = [s for s in segments if s.phase in HOLDING]
    lift_off = holding[0].start
    touch_down = holding[-1].start + holding[-1].duration
    ramp = np.minimum(times - lift_off, touch_down - times) / TREMOR_RAMP
    return np.clip(ramp, 0.0, 1.0)


def teacher_pose(scenario, frames, segment, k, t, tremor_box, tremor_palm,
                 i):
    """Palm targets and box pose the teacher wants at time ``t``.

    Returns
    -------
    targets : dict of str to RigidTransform
    X_WO : RigidTransform
    """
    K0, K1 = frames[k], frames[k + 1]
    width = scenario.box.width
    roll = np.deg2rad(scenario.grasp.palm_roll_deg)
    targets, X_WO = {}, None
    for side in ARM_SIDES:
        tau = (t - segment.start - segment.lag[side]) / segment.duration
        s = float(min_jerk(tau))
        X_box = lerp_pose(K0.X_WO, K1.X_WO, s)
        gap = (1.0 - s) * K0.gap + s * K1.gap
        offset = lerp_pose(K0.offsets[side], K1.offsets[side], s)
        if segment.phase in HOLDING:
            X_box = X_box @ tremor_transform(tremor_box[i])
        X_T = palm_target_poses(X_box, width, 0.0, roll, gap)[side]
        X_T = RigidTransform(offset.rotation() @ X_T.rotation(),
                             X_T.translation() + offset.translation())
        if segment.phase not in HOLDING:
            X_T = X_T @ tremor_transform(tremor_palm[side][i])
        targets[side] = X_T
        X_WO = X_box
    if segment.phase not in HOLDING:
        # The box rests on the table until grasped, on its slot after.
        X_WO = K0.X_WO
    return targets, X_WO


@dataclasses.dataclass
class Recording:
    """A recorded demonstration: times, phases, tcp poses, joint angles."""

    time: np.ndarray
    phase: list
    poses: dict
    q: np.ndarray
    segments: list
    min_singular_value: float


def record(scenario, slot_name, seed, ik=None, rate=RATE_HZ):
    """Plan the carry, run it through the IK and return what was reached.

    Parameters
    ----------
    scenario : Scenario
    slot_name : str
        Shelf slot the box is carried to.
    seed : int
        Seeds timing, hand rest poses and tremor.
    ik : DualArmIK, optional
    rate : float
        Sampling rate, Hz.

    Returns
    -------
    Recording

    Raises
    ------
    DrakeLfdError
        If some sample has no collision-free IK solution (names the phase
        and time).
    """
    rng = np.random.default_rng(seed)
    ik = ik or DualArmIK(scenario)
    slot = scenario.slot(slot_name)
    frames = keyframes(scenario, slot, rng)
    segments = timeline(rng)
    times = np.arange(0.0, segments[-1].end + 0.5 / rate, 1.0 / rate)
    n = len(times)
    tremor_box = smoothed_noise(rng, n, 1.0)
    tremor_box[:, :3] *= TREMOR_ANGLE / 2
    tremor_box[:, 3:] *= TREMOR_POSITION / 2
    tremor_box *= box_tremor_weight(times, segments)[:, None]
    tremor_palm = {}
    for side in ARM_SIDES:
        noise = smoothed_noise(rng, n, 1.0)
        noise[:, :3] *= TREMOR_ANGLE
        noise[:, 3:] *= TREMOR_POSITION
        tremor_palm[side] = noise
    q_prev, qs, phases, sv = None, [], [], np.inf
    poses = {side: [] for side in ARM_SIDES}
    for i, t in enumerate(times):
        k = next((j for j, s in enumerate(segments) if t < s.end),
                 len(segments) - 1)
        seg = segments[k]
        targets, X_WO = teacher_pose(scenario, frames, seg, k, t,
                                     tremor_box, tremor_palm, i)
        result = ik.solve_targets(targets, X_WO, q_seed=q_prev)
        if not result.success:
            raise DrakeLfdError(
                f"demo seed {seed}: no IK solution at t={t:.3f} s "
                f"({seg.phase}); collisions {result.collisions[:3]}, "
                f"position error {result.position_error:.2e} m")
        reached = ik.tcp_poses(result.q)
        for side in ARM_SIDES:
            poses[side].append(reached[side])
        qs.append(result.q)
        phases.append(seg.phase)
        sv = min(sv, result.min_singular_value)
        q_prev = result.q
    return Recording(times, phases, poses, np.array(qs), segments, sv)


def pose_rows(poses):
    """(N, 7) rows x,y,z,qx,qy,qz,qw, quaternions sign-continuous."""
    rows, prev = [], None
    for X in poses:
        q = X.rotation().ToQuaternion()
        quat = np.array([q.x(), q.y(), q.z(), q.w()])
        if prev is None and quat[3] < 0 or prev is not None and \
                quat @ prev < 0:
            quat = -quat
        prev = quat
        rows.append(np.concatenate([X.translation(), quat]))
    return np.array(rows)


def write_csvs(recording, directory, tag):
    """Write the left/right pose CSVs and the joints CSV of a recording."""
    directory = Path(directory)
    for side in ARM_SIDES:
        rows = pose_rows(recording.poses[side])
        path = directory / f"box_demo{tag}_{side}.csv"
        with path.open("w") as f:
            f.write("x,y,z,qx,qy,qz,qw,time,phase\n")
            for row, t, phase in zip(rows, recording.time, recording.phase):
                f.write(",".join(f"{v:.6f}" for v in row[:3]) + ","
                        + ",".join(f"{v:.9f}" for v in row[3:]) +
                        f",{t:.4f},{phase}\n")
    names = [f"{side}_q{j}" for side in ARM_SIDES for j in range(6)]
    np.savetxt(directory / f"box_demo{tag}_joints.csv",
               np.column_stack([recording.time, recording.q]),
               delimiter=",", fmt="%.6f", header=",".join(["time"] + names),
               comments="")


def holding_transform(recording):
    """Mean pose of the right tcp in the left tcp's frame while holding."""
    rel = [L.InvertAndCompose(R) for L, R, phase in zip(
        recording.poses["left"], recording.poses["right"], recording.phase)
        if phase in HOLDING]
    p = np.mean([X.translation() for X in rel], axis=0)
    q = rel[len(rel) // 2].rotation().ToQuaternion()
    return {"xyz": [round(float(v), 6) + 0.0 for v in p],
            "quaternion_xyzw": [round(float(v), 9) + 0.0
                                for v in (q.x(), q.y(), q.z(), q.w())]}


def write_metadata(recording, directory, tag, scenario, slot_name, seed):
    """Write ``box_demo{tag}.yaml``: what the demo is, phase time ranges."""
    models = Path(scenario.source).resolve().parents[1]
    meta = {
        "scenario": str(Path(scenario.source).resolve().relative_to(models)),
        "slot": slot_name,
        "seed": int(seed),
        "rate_hz": RATE_HZ,
        "box_size": [float(v) for v in scenario.box.size],
        "box_mass": float(scenario.box.mass),
        "press_depth": float(scenario.grasp.press_depth),
        "frames": {"left": "left_tcp", "right": "right_tcp",
                   "expressed_in": "world"},
        "min_singular_value": round(float(recording.min_singular_value), 4),
        "X_left_right_holding": holding_transform(recording),
        "phases": phase_ranges(recording.segments),
    }
    path = Path(directory) / f"box_demo{tag}.yaml"
    path.write_text("# Generated by record_box_demo.py\n"
                    + yaml.safe_dump(meta, sort_keys=False))


def phase_ranges(segments):
    """{phase: [start, end]} in s, merging consecutive moves of one phase."""
    ranges = {}
    for seg in segments:
        start = ranges.get(seg.phase, [seg.start])[0]
        ranges[seg.phase] = [round(start, 4), round(seg.end, 4)]
    return ranges


DEFAULT_DEMOS = ((0, ""), (1, "_2"), (2, "_3"))


def main(argv=None):
    """Record the shipped demonstrations (or one, with --seed/--tag)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=None,
                        help="scenario file or name (default box_shelf)")
    parser.add_argument("--slot", default="low_front")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--tag", default=None,
                        help="file-name tag, e.g. _2 (with --seed)")
    parser.add_argument("--output-dir", type=Path,
                        default=models_dir() / "demos")
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    demos = DEFAULT_DEMOS if args.seed is None else (
        (args.seed, args.tag if args.tag is not None else f"_s{args.seed}"),)
    ik = DualArmIK(scenario)
    for seed, tag in demos:
        rec = record(scenario, args.slot, seed, ik)
        write_csvs(rec, args.output_dir, tag)
        write_metadata(rec, args.output_dir, tag, scenario, args.slot, seed)
        print(f"box_demo{tag}: {len(rec.time)} samples, "
              f"{rec.time[-1]:.2f} s, min singular value "
              f"{rec.min_singular_value:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
