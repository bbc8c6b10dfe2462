"""Clearance of the adapted plans against the scene, from Drake's SceneGraph, and its repair on the tick.

Two halves:

* **The field the repair reads.** :func:`static_scene_grid` samples the signed
  distance of the scenario's fixed models (the directives: table, rack,
  obstacles; not the robot, not the box) on a regular grid with SceneGraph's
  ``ComputeSignedDistanceToPoint``, once before the run.  On the tick a plan is
  then swept by trilinear interpolation (:mod:`drake_lfd.repair`), all of its
  samples at once -- a query object per sample would cost a pose update and a
  broad-phase per point (``benchmarks/bench_clearance.py`` measures both).
* **What the run did.** :func:`run_clearance` replays the logged joint angles
  and box poses through a plant of the whole scene and asks SceneGraph for the
  signed distances of the box and the arms to the fixed models, and of one arm
  to the other (``ComputeSignedDistancePairwiseClosestPoints``), over the carry.

:class:`ClearanceRepair` is what the leader's
:class:`~drake_lfd.systems.lfd.PathwiseAdapter` calls after each adaptation:
the leader's plan carries its palm, the held box (through the leader's grasp
offset) and the follower's palm (through ``T_obj``), so the repaired path goes
through the SE(3) coupling like any other and the follower stays on the chain.
When no repair is found it holds the command where it is (the robot keeps a
safe configuration) and says why.
"""

from __future__ import annotations

import time as _time

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.multibody.parsing import ModelDirectives
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from drake_lfd.errors import DrakeLfdError
from drake_lfd.repair import RepairResult, RepairSettings, RigidProbe, SdfGrid, repair, sweep
from drake_lfd.se3 import compose_pose7, relative_pose7
from drake_lfd.systems.adam import ARM_SIDES, make_parser, set_arm_positions
from drake_lfd.systems.dual_arm_ik import DualArmIK
from drake_lfd.systems.goal_check import carry_clearance
from drake_lfd.systems.lfd import pose7_to_rigid_transform
from drake_lfd.systems.scenario import ClearanceSpec, add_directives, populate_scene  # noqa: F401  (re-exported)
from drake_lfd.systems.settings import load_control_settings

#: The identity pose7.
_IDENTITY = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


# ------------------------------------------------------------------ the static scene's field
def static_scene_query(scenario):
    """A diagram of the scenario's fixed models alone, its context and a function returning the query object."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    add_directives(plant, make_parser(plant), scenario.directives, scenario.source)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    sg_context = scene_graph.GetMyContextFromRoot(context)

    def query():
        return scene_graph.get_query_output_port().Eval(sg_context)
    return diagram, context, query


#: grids already sampled in this process, by scene, box and step (a grid is immutable; a few seconds each)
_GRIDS: dict = {}


def static_scene_grid(scenario, lower, upper, spacing: float, cap: float = 0.3) -> SdfGrid:
    """The signed distance to the scenario's fixed models on a grid over ``[lower, upper]`` (SceneGraph).

    Each grid point is one ``ComputeSignedDistanceToPoint`` with threshold
    ``cap``: farther from every model than that, the grid reads ``cap`` (the
    repair only needs the near field).  A scene without fixed models reads
    ``cap`` everywhere.  The box is widened to multiples of 5 cm and the grid
    kept for the process: runs of the same scene share it.
    """
    lower = np.floor(np.asarray(lower, float) / 0.05) * 0.05
    upper = np.ceil(np.asarray(upper, float) / 0.05) * 0.05
    key = (yaml_dump_typed(ModelDirectives(directives=list(scenario.directives))), tuple(np.round(lower, 6)),
           tuple(np.round(upper, 6)), float(spacing), float(cap))
    if key not in _GRIDS:
        if len(_GRIDS) >= 8:
            _GRIDS.clear()
        _GRIDS[key] = _sample_grid(scenario, lower, upper, spacing, cap)
    return _GRIDS[key]


def _sample_grid(scenario, lower, upper, spacing, cap) -> SdfGrid:
    _, _, query = static_scene_query(scenario)
    qo = query()

    def distance(points):
        out = np.full(points.shape[0], float(cap))
        for i, p in enumerate(points):
            for r in qo.ComputeSignedDistanceToPoint(p, cap):
                if r.distance < out[i]:
                    out[i] = r.distance
        return out

    return SdfGrid.from_function(distance, lower, upper, spacing)


# ------------------------------------------------------------------ what the leader carries
def palm_points(spacing: float = 0.06):
    """Points (P, 3) and radii (P,) covering a palm in its tcp frame: the plate (0.12 m square) and the wrist.

    The tcp is the plate's face centre, z along the palm's normal (out of the
    hand): the plate lies 5 to 25 mm behind it, the wrist behind that.
    """
    u = np.arange(-0.06, 0.06 + 1e-9, spacing)
    plate = np.array([[x, y, -0.015] for x in u for y in u])
    wrist = np.array([[0.0, 0.0, -0.07], [0.0, 0.0, -0.13]])
    return np.vstack([plate, wrist]), np.r_[np.full(len(plate), 0.012), np.full(len(wrist), 0.045)]


def box_points(size, spacing: float = 0.02) -> np.ndarray:
    """Points (P, 3) filling a box of ``size`` (x, y, z) centred at its frame, its faces included, at most ``spacing`` apart.

    Inside points too: a board or bar thinner than the box can sit between its
    faces' points, and only the points inside see it there; and no farther
    apart than the thinnest obstacle (the rack's boards are 20 mm), or one
    could pass between them.
    """
    size = np.asarray(size, float)
    axes = [np.linspace(-s / 2, s / 2, max(2, int(np.ceil(s / spacing)) + 1)) for s in size]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def leader_probes(skill, scenario, T_obj=None, window=("lifted", "in_front")) -> list:
    """The leader's palm, the held box and the follower's palm, in the leader's tcp frame, over ``window``."""
    names = list(skill.via_names)
    for w in window:
        if w not in names:
            raise DrakeLfdError(f"clearance.window: {w!r} is not one of the skill's via-points {names}")
    t0, t1 = (float(skill.via_times[names.index(w)]) for w in window)
    if not t0 < t1:
        raise DrakeLfdError(f"clearance.window: {window[0]!r} must come before {window[1]!r}")
    t_a, t_b = skill.hold_interval
    held = (max(t0, t_a), min(t1, t_b))
    pts, radii = palm_points()
    T_obj = np.asarray(skill.T_obj if T_obj is None else T_obj, float)
    X_LO = relative_pose7(skill.X_O_leader, _IDENTITY)          # the box in the leader's tcp frame
    box = _transform(X_LO, box_points(scenario.box.size))
    probes = [RigidProbe("the leader's palm", pts, radii, (t0, t1))]
    if held[0] < held[1]:
        probes += [RigidProbe("the box", box, 0.0, held),
                   RigidProbe("the follower's palm", _transform(T_obj, pts), radii, held)]
    return probes


def _transform(X, points) -> np.ndarray:
    """pose7 ``X`` applied to points (P, 3)."""
    P = np.tile(_IDENTITY, (len(points), 1))
    P[:, :3] = points
    return compose_pose7(np.tile(X, (len(points), 1)), P)[:, :3]


class ClearanceRepair:
    """Checks and repairs the leader's adapted plans (the hook of :class:`~drake_lfd.systems.lfd.PathwiseAdapter`).

    Called with the adapter's :class:`~drake_lfd.poses.PoseAdapter`, the
    adapted poses (Q, 7), the anchor's time (None when unanchored), whether it
    carried a rate, and the poses of the plan in effect (None if none); returns
    the poses to use -- the repaired plan, or when none is found the plan in
    effect (the goal change is refused; with no plan in effect, the command
    held where it is) -- and what it found
    (``meta`` of the trajectory: ``clearance_unrepaired_m``, ``clearance_m``,
    ``clearance`` per sample, ``repair_times``, ``repair_positions``,
    ``repair_ok``, ``repair_reason``, ``repair_seconds``).

    Args:
        grid: the static scene's :class:`~drake_lfd.repair.SdfGrid`.
        probes: what the plan carries (:func:`leader_probes`).
        settings: :class:`~drake_lfd.repair.RepairSettings`.
        enabled: False only checks (the plans are used as adapted).
    """

    def __init__(self, grid: SdfGrid, probes, settings: RepairSettings, enabled: bool = True):
        self.grid, self.probes, self.settings, self.enabled = grid, list(probes), settings, bool(enabled)

    def __call__(self, adapter, poses, anchor_time=None, anchor_velocity=False, in_effect=None):
        t0 = _time.perf_counter()
        t = np.asarray(adapter.t_query, float)
        if self.enabled:
            res = repair(self.grid, adapter, poses, self.probes, self.settings, anchor_time, anchor_velocity)
        else:
            s = self._sweep(t, poses, anchor_time)
            res = RepairResult(poses, s.minimum >= self.settings.required, s.minimum, s.minimum, sweep=s,
                               reason="" if s.minimum >= self.settings.required else "repair disabled")
        out = res.poses
        if self.enabled and not res.ok:
            # No free path to the new goal: keep the plan in effect (checked when it was adopted), or, with
            # none, stay where the command is.
            out = np.array(in_effect, float) if in_effect is not None else _hold(t, poses, anchor_time)
        # The poses the repair decided on were swept already (the same sweep): only a held plan is swept anew.
        final = res.sweep if out is res.poses and res.sweep is not None else self._sweep(t, out, anchor_time)
        meta = {"clearance_unrepaired_m": res.clearance_before, "clearance_m": final.minimum,
                "clearance_margin_m": self.settings.margin, "clearance_required_m": self.settings.required,
                "clearance": final.clearance, "repair_times": res.via_times, "repair_positions": res.via_positions,
                "repair_keep_times": res.keep_times, "repair_keep_positions": res.keep_positions,
                "repair_ok": res.ok, "repair_reason": res.reason, "repair_rounds": res.rounds,
                "repair_held": bool(self.enabled and not res.ok), "repair_seconds": _time.perf_counter() - t0}
        return out, meta

    def _sweep(self, t, poses, anchor_time):
        # Exact below the margin and a little above; farther, a lower bound (the field's Lipschitz bound).
        return sweep(self.grid, t, poses, self.probes, self.settings.exact_below,
                     -np.inf if anchor_time is None else float(anchor_time))

    def check(self, adapter, poses):
        """:func:`~drake_lfd.repair.repair` of an unanchored plan (the pre-run check of a goal)."""
        return repair(self.grid, adapter, poses, self.probes, self.settings)


def _hold(t, poses, anchor_time) -> np.ndarray:
    """The plan up to the anchor, then held at its pose there (no plan was found: stay where the command is)."""
    out = np.array(poses, float)
    k = 0 if anchor_time is None else int(np.clip(np.searchsorted(t, float(anchor_time)), 0, len(t) - 1))
    out[k:] = out[k]
    return out


def plan_bounds(skill, plans, probes, padding: float):
    """Lower and upper corners of the box the leader's plans reach with their probes while checked, m.

    ``plans``: the goals' leader via-poses (V, 7) each; the nominal's samples in
    the probes' windows and the via-poses there span the region, widened by the
    probes' reach from the tcp and ``padding`` (how far a repair may push).
    """
    t0 = min(p.window[0] for p in probes)
    t1 = max(p.window[1] for p in probes)
    inside = (skill.via_times >= t0 - 1e-9) & (skill.via_times <= t1 + 1e-9)
    tn = np.linspace(t0, t1, 50)
    pts = np.vstack([skill.leader.predict(tn)[0][:, :3]] + [np.asarray(p)[inside, :3] for p in plans])
    reach = max(float(np.max(np.linalg.norm(p.points, axis=1) + p.radii)) for p in probes)
    return pts.min(axis=0) - padding - reach, pts.max(axis=0) + padding + reach


def make_clearance_repair(task, leader_start, follower_start, enabled: bool = True) -> ClearanceRepair:
    """The run's :class:`ClearanceRepair`: the scenario's field over the region the goals' plans reach."""
    spec = task.scenario.clearance
    skill = task.skill
    plans = [skill.plan(g.keyframes, leader_start, follower_start, release_opening=g.release_opening).leader for _, g in task.goal_events]
    probes = leader_probes(skill, task.scenario, task.T_obj, tuple(spec.window))
    lower, upper = plan_bounds(skill, plans, probes, spec.grid_padding)
    grid = static_scene_grid(task.scenario, lower, upper, spec.grid_spacing)
    return ClearanceRepair(grid, probes, spec.settings(), enabled and spec.enabled)


# ------------------------------------------------------------------ what the run did
#: the last scene :func:`run_clearance` built, with its scenario: a run of many cycles replays each
#: cycle through the same one (building a plant per call costs a few tenths of a second and memory)
_REPLAY = {}


def _replay_scene(scenario):
    """``(plant, scene_graph, handles, context)`` of the whole scene of ``scenario``, built once per scenario."""
    cached = _REPLAY.get("scene")
    if cached is not None and cached[0] is scenario:
        return cached[1]
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    handles = populate_scene(plant, scenario, scene_graph)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    # The diagram owns the plant and the scene graph: it is kept with them.
    _REPLAY["scene"] = (scenario, (plant, scene_graph, handles, context), diagram)
    return _REPLAY["scene"][1]


def run_clearance(scenario, t, q, box_poses, window, max_distance: float = 0.3) -> dict:
    """The smallest signed distances over the ticks ``t`` inside ``window`` (skill-time mask (K,)), SceneGraph.

    ``q`` (K, 12): both arms' joint angles (left, right); ``box_poses`` (K, 7).
    Returns ``{"box": m, "arms": m, "arm_arm": m, "where": str}``: the box
    against the fixed models, either arm against them, and the left arm
    against the right arm (None where nothing came within ``max_distance``).
    """
    plant, scene_graph, handles, context = _replay_scene(scenario)
    pc = plant.GetMyMutableContextFromRoot(context)
    sgc = scene_graph.GetMyContextFromRoot(context)
    inspector = scene_graph.model_inspector()
    fixed = set(handles.fixed.values())

    def kind(gid):
        body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
        if body.model_instance() in fixed:
            return "fixed"
        if body.model_instance() == handles.box:
            return "box"
        name = body.name()
        for side in ARM_SIDES:
            if name.startswith(f"{side}_"):
                return side
        return "robot"

    kinds = {}
    best = {"box": None, "arms": None, "arm_arm": None}
    where = {}
    for k in np.flatnonzero(np.asarray(window, bool)):
        for i, side in enumerate(ARM_SIDES):
            set_arm_positions(plant, pc, handles.adam, side, q[k, 6 * i:6 * i + 6])
        # The simulated box's quaternion (its free-body state, as logged) is unit only approximately.
        box = np.array(box_poses[k], float)
        box[3:] /= np.linalg.norm(box[3:])
        plant.SetFreeBodyPose(pc, handles.box_body, pose7_to_rigid_transform(box))
        qo = scene_graph.get_query_output_port().Eval(sgc)
        for pair in qo.ComputeSignedDistancePairwiseClosestPoints(max_distance):
            a, b = (kinds.setdefault(g, kind(g)) for g in (pair.id_A, pair.id_B))
            ab = {a, b}
            if ab == {"box", "fixed"}:
                key = "box"
            elif "fixed" in ab and ab & set(ARM_SIDES):
                key = "arms"
            elif ab == set(ARM_SIDES):
                key = "arm_arm"
            else:
                continue
            d = float(pair.distance)
            if best[key] is None or d < best[key]:
                best[key] = d
                where[key] = (f"{inspector.GetName(pair.id_A)} / {inspector.GetName(pair.id_B)} at "
                              f"t = {t[k]:.2f} s")
    return {**best, "where": where}


def leader_adapter(task, t_grid):
    """The leader's :class:`~drake_lfd.poses.PoseAdapter` as the run builds it: the skill's via times on
    ``t_grid``, with the run's leader prior (``--leader-prior``)."""
    return task.skill.leader.adapter(np.asarray(t_grid, float), task.skill.via_times,
                                     prior=task.options.leader_prior)


class ClearanceError(DrakeLfdError):
    """A goal whose carry has no free path at the clearance margin (the pre-run check)."""


def prepare_clearance(task, leader_start, follower_start, t_grid) -> tuple[ClearanceRepair, list]:
    """The run's :class:`ClearanceRepair` and the pre-run check of every goal's (unanchored) plan.

    Returns ``(repair, messages)``.  With the repair on, a goal whose plan cannot
    be repaired raises :class:`ClearanceError` naming the goal and why (an
    obstacle over a via-point, or no free path within the rounds); with it off
    the plans' clearances are only reported.
    """
    enabled = task.scenario.clearance.enabled and not getattr(task.options, "no_repair", False)
    rep = make_clearance_repair(task, leader_start, follower_start, enabled)
    skill = task.skill
    # The plans the run will adapt: the leader's adapter with the prior the run uses.
    adapter = leader_adapter(task, t_grid)
    msgs, refused = [], []
    seen = set()
    for _, g in task.goal_events:
        if g.name in seen:
            continue
        seen.add(g.name)
        plan = adapter.condition(skill.plan(g.keyframes, leader_start, follower_start, release_opening=g.release_opening).leader)
        res = rep.check(adapter, plan)
        if enabled and res.ok and res.repairs:
            # The repaired path moved the palms and the box; the arms behind them must be clear as well.
            arms = carry_clearance(DualArmIK(task.scenario), box_path(skill, t_grid, res.poses, task.scenario),
                                   task.q0, samples_per_leg=1, margin=load_control_settings().pre_run.carry_clearance)
            # Only collisions count here: the keyframes themselves were checked for reach before the fit.
            if not arms.ok and arms.collisions:
                refused.append(f"goal {g.name!r}: the repaired carry is not clear for the arms: {arms.describe()}")
                continue
        if res.clearance_before < rep.settings.required:
            what = (f"goal {g.name!r}: its plan comes {res.clearance_before * 1e3:.1f} mm from the scene "
                    f"(margin {rep.settings.margin * 1e3:.0f} mm + tracking allowance "
                    f"{rep.settings.allowance * 1e3:.0f} mm)")
            if not enabled:
                msgs.append(what + "; the repair is off")
            elif res.ok:
                msgs.append(what + f"; repaired with {res.repairs} via-points to {res.clearance_after * 1e3:.1f} mm")
            else:
                refused.append(what + f" and cannot be repaired: {res.reason}")
    if refused:
        raise ClearanceError("no free path: " + "; ".join(refused))
    return rep, msgs


def box_path(skill, t_grid, leader_poses, scenario, every: float = 0.2) -> np.ndarray:
    """Box poses (K, 7) along the leader's plan inside the clearance window, one every ``every`` s.

    The window's ends are keyframes (the pre-run check solved them already).
    """
    t0, t1 = (float(skill.via_times[list(skill.via_names).index(w)]) for w in scenario.clearance.window)
    ts = np.arange(t0 + every, t1 - 0.5 * every, every)
    idx = np.unique([int(np.argmin(np.abs(t_grid - x))) for x in ts])
    X_LO = relative_pose7(skill.X_O_leader, _IDENTITY)
    return compose_pose7(np.asarray(leader_poses)[idx], np.tile(X_LO, (idx.size, 1)))


def clearance_summary(task, carry, context) -> dict:
    """The summary's clearance keys (None where nothing was measured; never NaN).

    ``clearance_margin_m``: what the run must keep; ``clearance_allowance_m``:
    what the plans keep beyond it for the execution (they are repaired to the
    sum);
    ``clearance_min_unrepaired_m``: the leader's adapted plans before repair,
    swept against the scene's field (palms and box, over the carry);
    ``clearance_min_planned_m``: the same for the plans executed;
    ``clearance_min_m``: what the run did -- SceneGraph's signed distances of
    the box and both arms to the fixed models and of arm to arm over the
    carry (``clearance_window_s``, skill time: the scenario's ``clearance.window``),
    from the logged joints (measured ones in physical mode) and box;
    ``repairs``: repair via-points added over the run (``repairs_pushed`` of them
    pushed out of the scene, the rest holding the plan against a swing).
    """
    rep = getattr(carry, "clearance", None)
    if rep is None:
        return {}
    hist = carry.telemetry.history(context, "leader")
    metas = [traj.meta for _, traj in hist if "clearance_m" in traj.meta]

    def finite_min(values):
        v = [float(x) for x in values if np.isfinite(x)]
        return min(v) if v else None

    out = {"clearance_margin_m": rep.settings.margin, "clearance_allowance_m": rep.settings.allowance,
           "clearance_repair": rep.enabled,
           "clearance_min_unrepaired_m": finite_min(m["clearance_unrepaired_m"] for m in metas),
           "clearance_min_planned_m": finite_min(m["clearance_m"] for m in metas),
           "repairs": int(sum(len(m["repair_times"]) + len(m["repair_keep_times"]) for m in metas)),
           "repairs_pushed": int(sum(len(m["repair_times"]) for m in metas)),
           "repair_ms_max": max((1e3 * m["repair_seconds"] for m in metas), default=None),
           "repair_failures": [m["repair_reason"] for m in metas if m["repair_held"]]}
    t, q = carry.telemetry.arm_positions(context)
    if task.physical and carry.measured_log is not None:
        log = carry.measured_log.FindLog(context)
        n = min(len(t), log.data().shape[1])
        t, q = t[:n], log.data().T[:n, :12]
    tb, box = carry.telemetry.box_poses(context)
    n = min(len(t), len(tb))
    phase = carry.telemetry.phase_at(t[:n])
    t0, t1 = (float(task.skill.via_times[list(task.skill.via_names).index(w)]) for w in task.scenario.clearance.window)
    ran = run_clearance(task.scenario, t[:n], q[:n], box[:n], (phase >= t0) & (phase <= t1))
    out.update({"clearance_window_s": [t0, t1], "clearance_box_m": ran["box"], "clearance_arms_m": ran["arms"], "clearance_arm_arm_m": ran["arm_arm"],
                "clearance_min_m": finite_min(v for v in (ran["box"], ran["arms"], ran["arm_arm"]) if v is not None),
                "clearance_where": ran["where"]})
    return out
