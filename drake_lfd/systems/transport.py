"""The human-robot transport run: its settings, the task it is given, and its stages wired by port name.

:func:`prepare_transport` turns :class:`TransportOptions` into a
:class:`TransportTask` (the hand source, the box and the palms' grasps on
it, the approach primitives fitted on the demonstration, the start posture,
the safety filter); :func:`add_transport_stages` adds hand source -> safety
filter -> grasp targets -> phase clock -> one palm follower per palm ->
carry command -> dual-arm IK -> kinematic station; :func:`add_transport_drawings`
draws the hands, the targets and the adapted paths into a replay.
``diagrams/human_robot_transport.py`` is these calls in a row.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, LogVectorOutput

from drake_lfd.coupling import palm_grasp_in_object
from drake_lfd.demos import load_demo
from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import PosePrimitive
from drake_lfd.perception.aruco import ArucoHandTracker, VideoHandSource
from drake_lfd.perception.camera import load_camera
from drake_lfd.perception.follower import ApproachReplanner, CarryWindow, palm_speed_limits
from drake_lfd.perception.fusion import BoxPoseFusion, load_fusion_settings
from drake_lfd.perception.keypoints import KeypointHandSource
from drake_lfd.perception.moving_grasp import MovingGraspReplanner
from drake_lfd.perception.safety import ViaPointSafetyFilter
from drake_lfd.perception.synth import SynthConfig, hand_grasps
from drake_lfd.se3 import compose_pose7, relative_pose7
from drake_lfd.systems.adam import models_dir
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK, DualArmDiffIKIntegrators
from drake_lfd.systems.hands import (
    CarryCommand,
    CoupledTarget,
    HandMarkers,
    HandSafetyFilterSystem,
    HandSourceSystem,
    HumanLedGraspTargets,
    LatchEvery,
    PalmFollower,
    PhaseClock,
    add_transport_station,
)
from drake_lfd.systems.lfd import TICK_HZ, LatencyLog, ViaPoses, pose7_to_rigid_transform, rigid_transform_to_pose7
from drake_lfd.systems.meshcat_replay import add_meshcat_replay
from drake_lfd.systems.replay import TrajectoryDrawer
from drake_lfd.systems.scenario import load_scenario
from drake_lfd.systems.settings import load_control_settings
from drake_lfd.systems.simulation import make_simulator, simulate
from drake_lfd.systems.transport_summary import summarize
from drake_lfd.trajectory import PoseTrajectory

#: where the replay opens (camera, target), m
CAMERA = ((1.4, -1.1, 1.5), (0.5, 0.0, 0.8))
ROLES = ("leader", "follower")


@dataclass
class TransportOptions:
    """The run's settings; each field is the flag of the same name of ``diagrams/human_robot_transport.py``."""

    source: str
    input: Path
    camera: str | None = None
    duration: float | None = None
    max_speed: float = 0.5
    max_angular_speed: float = 0.8
    max_orientation_change: float = 45.0
    hold_timeout: float = 0.3
    demo: str = "box_demo"
    seed: int = 0
    cv_threads: int = 1
    per_hand: bool = False
    perception: str | None = None

    @classmethod
    def from_namespace(cls, ns) -> TransportOptions:
        return cls(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(cls) if hasattr(ns, f.name)})


@dataclass
class TransportTask:
    """Everything the transport diagram is built from."""

    options: TransportOptions
    source: object
    duration: float
    scenario: object
    X_WB0: np.ndarray
    X_B_hands: np.ndarray
    X_B_palm: dict
    T_obj: np.ndarray
    prims: dict
    via_times: np.ndarray
    t_grid: np.ndarray
    via_rel: np.ndarray
    starts: np.ndarray
    q0: np.ndarray
    filter: ViaPointSafetyFilter
    limits: tuple
    control_plant: object
    messages: list = field(default_factory=list)
    #: the fusion of both hands into one box pose (None: the per-hand pipeline)
    fusion: BoxPoseFusion | None = None


def input_meta(path: Path):
    """Box size, box centre and hand grasps from synth.json beside the input, else the generator's defaults."""
    meta_path = path.parent / "synth.json"
    if meta_path.exists():
        meta = json.loads(meta_path.read_text())
        c = meta["config"]
        cfg = SynthConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in c.items()})
        return cfg, np.array([meta["X_box_left"], meta["X_box_right"]]), f"grasps from {meta_path.name}"
    cfg = SynthConfig()
    return cfg, np.array(hand_grasps(cfg)), "no synth.json beside the input: the generator's default box and grasps"


def _hand_source(o: TransportOptions, camera, cfg, X_B_hands):
    """The recording's hand source and its length, s."""
    if o.source == "video":
        source = VideoHandSource(o.input, ArucoHandTracker(camera, cfg.marker_length, cfg.marker_ids, cfg.dictionary))
        return source, source.frame_count / source.fps
    if o.source == "keypoints":
        box0 = np.r_[cfg.box_center, 0, 0, 0, 1.0]
        q_nominal = np.array([compose_pose7(box0, X_B_hands[k])[3:] for k in range(2)])
        source = KeypointHandSource(o.input, camera, nominal_orientation=q_nominal)
        return source, float(source.data["time"][-1]) + 1.0 / TICK_HZ
    raise DrakeLfdError(f"--source: expected 'video' or 'keypoints', got {o.source!r}")


def _approach_primitives(o: TransportOptions, target0: dict, messages: list):
    """Each palm's demonstrated approach (up to the lift) relative to its grasp, placed on ``target0``, fitted.

    Returns ``(prims, rel, t_pre, t_grasp, i_pre)``: the primitives, the
    demonstrated approach relative to the grasp, the pre-grasp and grasp times
    and the pre-grasp's sample.
    """
    demo_dir = models_dir() / "demos"
    left, right = load_demo(demo_dir / f"{o.demo}_left.csv"), load_demo(demo_dir / f"{o.demo}_right.csv")
    t_pre, t_grasp = left.phase_span("approach")[1], left.phase_span("lift")[0]
    m = left.t <= t_grasp + 1e-9
    g = int(np.flatnonzero(m)[-1])
    rel = {"leader": relative_pose7(left.values[g], left.values[m]),
           "follower": relative_pose7(right.values[g], right.values[m])}
    t0 = time.perf_counter()
    prims = {r: PosePrimitive.fit(left.t[m], compose_pose7(np.broadcast_to(target0[r], rel[r].shape), rel[r]),
                                  seed=o.seed) for r in ROLES}
    messages.append(f"approach primitives from '{o.demo}' (0..{t_grasp:.2f} s, world frame on the nominal box), "
                    f"fit {time.perf_counter() - t0:.1f} s")
    return prims, rel, t_pre, t_grasp, int(np.argmin(np.abs(left.t[m] - t_pre)))


def _start_posture(scenario, want: dict, messages: list):
    """Joint angles that put the palms at ``want`` (by the Python IK), the palms' poses there (2, 7), its plant."""
    helper = DualArmDiffIK(scenario.initial_arm_q.q())
    q0 = scenario.initial_arm_q.q()
    desired = {s: pose7_to_rigid_transform(want[s]) for s in ("left", "right")}
    for _ in range(load_control_settings().diff_ik.start_posture_steps):
        q0, _status = helper.step(q0, desired)
    X0 = helper.tcp_poses(q0)
    starts = np.array([rigid_transform_to_pose7(X0["left"]), rigid_transform_to_pose7(X0["right"])])
    miss = max(np.linalg.norm(starts[0, :3] - want["left"][:3]), np.linalg.norm(starts[1, :3] - want["right"][:3]))
    messages.append(f"start posture: the demonstrated start relative to the grasp, reached to {miss * 1e3:.1f} mm")
    return q0, starts, helper.plant


def prepare_transport(options: TransportOptions) -> TransportTask:
    """Hand source, box and grasps, approach primitives, start posture and safety filter of a transport run."""
    o = options
    if o.cv_threads < 0:
        raise DrakeLfdError(f"--cv-threads: expected a count >= 0, got {o.cv_threads}")
    cv2.setNumThreads(o.cv_threads)
    messages = []
    camera = load_camera(o.camera)
    cfg, X_B_hands, note = input_meta(o.input)
    messages.append(note)
    source, length = _hand_source(o, camera, cfg, X_B_hands)
    if getattr(source, "truncation_note", None):
        messages.append(source.truncation_note)
    # The scene: ADAM and the box, nothing else (the person stands where the furniture was).
    scenario = load_scenario(None)
    scenario.directives = []
    scenario.box.size = [float(v) for v in cfg.box_size]
    X_WB0 = np.r_[cfg.box_center, 0, 0, 0, 1.0]
    inset = np.r_[-(0.5 * cfg.box_size[0] - load_control_settings().transport.palm_inset), 0, 0, 0, 0, 0, 1.0]
    X_B_palm = {s: compose_pose7(inset, palm_grasp_in_object(s, cfg.box_size[1], scenario.grasp.press_depth))
                for s in ("left", "right")}
    # The approach primitive of each palm, placed on the nominal grasp target (the box where the person is
    # expected to present it), in the world frame.  The hands' via-points condition it there, every tick (eq. 10).
    target0 = {"leader": compose_pose7(X_WB0, X_B_palm["left"]), "follower": compose_pose7(X_WB0, X_B_palm["right"])}
    prims, rel, t_pre, t_grasp, i_pre = _approach_primitives(o, target0, messages)
    via_times = np.array([0.0, t_pre, t_grasp])
    # Later via-poses in the grasp frame: the demonstrated pre-grasp, and the grasp itself (identity).
    via_rel = np.array([[rel[r][i_pre], [0, 0, 0, 0, 0, 0, 1.0]] for r in ROLES])
    # Start where the demonstration started relative to its grasp, for the nominal box.
    q0, starts, control_plant = _start_posture(scenario, {"left": compose_pose7(target0["leader"], rel["leader"][0]),
                                           "right": compose_pose7(target0["follower"], rel["follower"][0])}, messages)
    fusion = None
    if o.per_hand:
        # The previous pipeline: the filter acts on the two hands, the box is their mean.
        filtered, lever_from = np.array([compose_pose7(X_WB0, X_B_hands[k]) for k in range(2)]), X_B_hands
        messages.append("per-hand pipeline: the safety filter on each hand, the box from their mean")
    else:
        settings = load_fusion_settings(o.perception)
        fusion = BoxPoseFusion(X_B_hands, settings, q_nominal=X_WB0[3:], focal_px=camera.fx)
        filtered, lever_from = X_WB0[None], np.array([[0, 0, 0, 0, 0, 0, 1.0]])
        messages.append("both hands fused into one box pose per tick; both palms from it, the grasp via-point "
                        "with the box's velocity")
    filt = ViaPointSafetyFilter(filtered, max_speed=o.max_speed, max_angular_speed=o.max_angular_speed,
                                max_orientation_change=np.deg2rad(o.max_orientation_change),
                                hold_timeout=o.hold_timeout)
    # The palms' coupled via-points move at most this fast when the filtered poses (the box, or the hands)
    # obey the filter's limits; the followers' commands are held to the same limits.
    limits = palm_speed_limits(filt.max_speed, filt.max_angular_speed, lever_from, [X_B_palm["left"], X_B_palm["right"]])
    return TransportTask(o, source, o.duration if o.duration is not None else length, scenario, X_WB0, X_B_hands,
                         X_B_palm, relative_pose7(X_B_palm["left"], X_B_palm["right"]), prims, via_times,
                         np.unique(np.r_[np.arange(0.0, t_grasp, 1.0 / TICK_HZ), via_times]), via_rel, starts, q0,
                         filt, limits, control_plant, messages, fusion)


@dataclass
class TransportStages:
    """The systems :func:`add_transport_stages` added."""

    hand_source: HandSourceSystem
    safety: HandSafetyFilterSystem
    targets: HumanLedGraspTargets
    clock: PhaseClock
    followers: dict
    command: CarryCommand
    ik: object
    station: object
    q_log: object
    latency: LatencyLog

    def initialize(self, diagram):
        """A function of the root context that sets the IK's initial state (for make_simulator)."""
        return lambda root_context: self.ik.initialize(root_context, diagram)


def _connect(builder, pairs):
    for out, inp in pairs:
        builder.Connect(out, inp)


def add_transport_stages(builder, task: TransportTask) -> TransportStages:
    """Hand source -> safety filter -> grasp targets, phase clock -> palm followers -> carry command -> IK -> station.

    Every connection by port name; returns the :class:`TransportStages`.
    """
    latency = LatencyLog()
    fused = task.fusion is not None
    src = builder.AddNamedSystem("hand_source", HandSourceSystem(task.source))
    safety = builder.AddNamedSystem("safety_filter", HandSafetyFilterSystem(task.filter, fusion=task.fusion))
    targets = builder.AddNamedSystem("grasp_targets", HumanLedGraspTargets(
        task.X_B_hands, task.X_B_palm["left"], task.T_obj, task.via_times, task.starts, task.via_rel,
        from_box=fused, max_twist=(task.filter.max_speed, task.filter.max_angular_speed)))
    clock = builder.AddNamedSystem("phase_clock", PhaseClock())
    followers = {}
    for k, r in enumerate(ROLES):
        prim = task.prims[r]
        replanner = MovingGraspReplanner(prim, task.via_times, task.t_grid, task.fusion.settings.approach_lead) \
            if fused else ApproachReplanner(prim, task.via_times, task.t_grid)
        carry = CarryWindow(prim.gmp.kernel, prim.gmp.hyperparameters, 1.0 / TICK_HZ)
        followers[r] = builder.AddNamedSystem(f"{r}_follower", PalmFollower(
            replanner, carry, task.starts[k], r, latency, max_speed=task.limits[0], max_angular_speed=task.limits[1],
            limit_carry=not (fused and r == "follower"),
            approach_limits=None if not fused else tuple(load_control_settings().transport.approach_limit_factor * v
                                                            for v in task.limits)))
    command = builder.AddNamedSystem("carry_command", CarryCommand(float(task.via_times[-1])))
    ik = builder.AddSystem(DualArmDiffIKIntegrators(task.q0, plant=task.control_plant))
    station = add_transport_station(builder, task.scenario, task.X_WB0, holder="left")
    out, inp = (lambda s, n: s.GetOutputPort(n)), (lambda s, n: s.GetInputPort(n))
    _connect(builder, [(out(src, "observation"), inp(safety, "observation")),
                       (out(safety, "status"), inp(targets, "status")),
                       (out(safety, "speed_scale"), inp(clock, "speed_scale")),
                       (out(clock, "phase"), inp(command, "phase"))])
    coupled = None
    if fused:
        builder.Connect(out(safety, "fused_box"), inp(targets, "fused_box"))
        # The person leads (the measured box); on the box the left palm leads the chain and the right follows
        # it: its carry target is the left palm's command through the role chain the robot's own role swaps
        # use (eq. 9, drake_lfd.coupling.RoleChain), so the commanded chain is exact.
        coupled = builder.AddNamedSystem("coupled_target", CoupledTarget(targets.chain, "left"))
        builder.Connect(out(followers["leader"], "command"), inp(coupled, "leader_command"))
    for r in ROLES:
        if fused:
            builder.Connect(out(targets, f"{r}_grasp_velocity"), inp(followers[r], "grasp_velocity"))
        target = out(coupled, "target") if coupled is not None and r == "follower" else out(targets, f"{r}_target")
        _connect(builder, [(out(targets, f"{r}_via_poses"), inp(followers[r], "via_poses")),
                           (target, inp(followers[r], "target")),
                           (out(clock, "phase"), inp(followers[r], "phase")),
                           (out(followers[r], "command"), inp(command, f"{r}_command"))])
    _connect(builder, [(out(command, "left_pose_desired"), inp(ik, "left_pose_desired")),
                       (out(command, "right_pose_desired"), inp(ik, "right_pose_desired")),
                       (out(ik, "arm_positions"), station.arm_positions_input),
                       (out(command, "grasped"), inp(station, "grasped"))])
    q_log = LogVectorOutput(ik.GetOutputPort("arm_positions"), builder, 1.0 / TICK_HZ)
    return TransportStages(src, safety, targets, clock, followers, command, ik, station, q_log, latency)


def add_transport_drawings(builder, stages: TransportStages, task: TransportTask, replay) -> None:
    """The tracked hands, the fused box estimate, the palm targets, and each palm's nominal and adapted path,
    drawn into ``replay``."""
    fused = task.fusion is not None
    markers = builder.AddNamedSystem("hand_markers", HandMarkers(
        replay.meshcat, replay.visualizer, box_size=task.scenario.box.size if fused else None))
    builder.Connect(stages.hand_source.GetOutputPort("observation"), markers.GetInputPort("observation"))
    if fused:
        builder.Connect(stages.safety.GetOutputPort("fused_box"), markers.GetInputPort("fused_box"))
    drawer = builder.AddNamedSystem("trajectory_drawer", TrajectoryDrawer(replay.meshcat, replay.visualizer))
    for r in ROLES:
        builder.Connect(stages.targets.GetOutputPort(f"{r}_target"), markers.GetInputPort(f"{r}_target"))
        prior = stages.followers[r].replanner.prior
        # Re-adapted every tick; the replay shows them at 5 Hz (a new mesh per tick would bloat it).
        nominal = builder.AddNamedSystem(f"{r}_nominal", ConstantValueSource(AbstractValue.Make(
            PoseTrajectory(task.t_grid, prior, 0, label=f"{r} nominal"))))
        traj_latch = builder.AddNamedSystem(f"{r}_trajectory_latch", LatchEvery(PoseTrajectory(task.t_grid, prior, -1)))
        via_latch = builder.AddNamedSystem(f"{r}_via_latch", LatchEvery(ViaPoses(-1, np.zeros(0), np.zeros((0, 7)))))
        _connect(builder, [(stages.followers[r].GetOutputPort("trajectory"), traj_latch.GetInputPort("u")),
                           (stages.targets.GetOutputPort(f"{r}_via_poses"), via_latch.GetInputPort("u")),
                           (nominal.get_output_port(), drawer.GetInputPort(f"{r}_nominal")),
                           (traj_latch.GetOutputPort("y"), drawer.GetInputPort(f"{r}_trajectory")),
                           (via_latch.GetOutputPort("y"), drawer.GetInputPort(f"{r}_via_poses"))])


def run_transport(task: TransportTask, *, record: bool = False, host: str = "localhost"):
    """The steps of ``diagrams/human_robot_transport.py`` in one call, for tests and benchmarks.

    Returns ``(summary, stages, result, replay)``: the summary dict, the
    :class:`TransportStages`, the :class:`~drake_lfd.systems.simulation.SimulationResult`
    and the :class:`~drake_lfd.systems.meshcat_replay.MeshcatReplay` (None unless ``record``).
    """
    builder = DiagramBuilder()
    stages = add_transport_stages(builder, task)
    replay = None
    if record:
        replay = add_meshcat_replay(builder, stages.station.GetOutputPort("query_object"), host=host, camera=CAMERA)
        add_transport_drawings(builder, stages, task, replay)
    diagram = builder.Build()
    diagram.set_name("human_robot_transport")
    result = simulate(make_simulator(diagram, [stages.initialize(diagram)]), task.duration, replay=replay,
                      time_steps=True)
    return summarize(task, stages, result), stages, result, replay
