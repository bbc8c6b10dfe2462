"""Two-arm box grasps: palm target poses and inverse kinematics for both arms.

The box frame ``O`` sits at the box centre, its ``y`` axis across the width
the palms squeeze. The left palm presses the ``+y`` face and the right palm
the ``-y`` face; each tcp's ``z`` axis (the palm normal, pointing away from
the arm) points into the box, so the palms face each other. Both palms are
rolled by the same angle about their normals; at roll 0 each tcp's ``x`` is
the box's ``x``.

:class:`DualArmIK` solves for both arms at once
(:class:`pydrake.multibody.inverse_kinematics.InverseKinematics`, joint
limits on, a posture cost towards :data:`ADAM_NOMINAL_Q`), checks the
solution for collisions of the robot with itself, the scene and the box,
keeping a margin (palm-on-box and box-on-support contact are the grasp, not
collisions), and reports the smallest singular value of each arm's 6x6 tcp
Jacobian as the distance from singularity.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve
from pydrake.systems.framework import DiagramBuilder

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import ADAM_NOMINAL_Q, ARM_SIDES, arm_joint_indices
from drake_lfd.systems.scenario import Scenario, build_scene, carry_waypoints, load_scenario

#: Default collision margin (m): robot geometry closer than this to the
#: world or to the box (other than the palms touching the box) counts as a
#: collision, so that tracking errors of a controller following the IK do
#: not make contact.
DEFAULT_MARGIN = 0.01
#: Penetration (m) of the box into the table or rack that still counts as
#: resting on it (a compliant box at rest sinks about as much).
BOX_PENETRATION_TOLERANCE = 1e-4

#: Extra IK seeds (left arm, right arm) tried after the caller's seed and
#: the nominal posture when ``alternates`` is on: the other two collision-free
#: elbow families of a box in front of the chest.
ALTERNATE_SEEDS = (
    np.array([-1.0, -2.05, -1.84, -0.33, 2.21, -0.83,
              -2.14, -1.09, 1.84, -2.81, -2.21, -2.31]),
    np.array([-1.0, 2.57, 1.84, -2.34, 2.21, -0.83,
              -2.14, 0.57, -1.84, -0.80, -2.21, -2.31]),
)


def palm_rotation(side, palm_roll=0.0):
    """Orientation of a tcp in the box frame, R_OT.

    Parameters
    ----------
    side : {"left", "right"}
    palm_roll : float
        Rotation about the palm normal, radians.

    Returns
    -------
    pydrake.math.RotationMatrix
    """
    z = np.array([0.0, -1.0, 0.0]) if side == "left" else np.array(
        [0.0, 1.0, 0.0])
    x = np.array([np.cos(palm_roll), 0.0, np.sin(palm_roll)])
    return RotationMatrix(np.column_stack([x, np.cross(z, x), z]))


def palm_target_poses(X_WO, width, press_depth=0.004, palm_roll=0.0,
                      clearance=0.0):
    """World poses of both tcps holding (or about to hold) a box.

    Parameters
    ----------
    X_WO : pydrake.math.RigidTransform
        Box-centre pose in the world.
    width : float
        Box size along its y axis, m.
    press_depth : float
        How far each tcp target lies inside its face (the squeeze), m.
    palm_roll : float
        Rotation of both palms about their normals, radians.
    clearance : float
        Gap left between each palm and its face, m (approach / release
        poses); the tcp then sits ``clearance - press_depth`` outside.

    Returns
    -------
    dict of str to pydrake.math.RigidTransform
        ``{"left": X_WL, "right": X_WR}``.
    """
    if width <= 0.0:
        raise DrakeLfdError(f"width must be > 0, got {width}")
    offset = 0.5 * width - press_depth + clearance
    if offset <= 0.0:
        raise DrakeLfdError(f"press_depth {press_depth} must be less than "
                            f"half the width {width}")
    targets = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        X_OT = RigidTransform(palm_rotation(side, palm_roll),
                              [0.0, sign * offset, 0.0])
        targets[side] = X_WO @ X_OT
    return targets


def grasp_transform(width, press_depth=0.004, palm_roll=0.0):
    """Pose of the right tcp in the left tcp's frame while holding the box.

    This is the object transform ``X_12 = T_obj`` that couples the follower
    arm to the leader (DESIGN.md, method step 7): ``X_WR = X_WL * X_LR``.
    For palms facing each other it is a half turn about the tcp's x axis and
    a shift of ``width - 2 press_depth`` along the left palm's normal.

    Parameters
    ----------
    width, press_depth, palm_roll : float
        As in :func:`palm_target_poses`.

    Returns
    -------
    pydrake.math.RigidTransform
    """
    targets = palm_target_poses(RigidTransform(), width, press_depth,
                                palm_roll)
    return targets["left"].InvertAndCompose(targets["right"])


@dataclasses.dataclass
class DualArmIKResult:
    """Outcome of one dual-arm IK solve.

    Attributes
    ----------
    success : bool
        Solver converged, poses met to tolerance, and (if checked) no
        collision.
    q : numpy.ndarray, shape (12,)
        Arm joint angles, left arm then right arm, base to wrist.
    min_singular_value : float
        Smallest singular value over both arms' 6x6 tcp Jacobians.
    singular_values : dict of str to float
        Per arm.
    position_error : float
        Largest tcp position error, m.
    angle_error : float
        Largest tcp orientation error, radians.
    collisions : list of tuple
        ``(geometry_a, geometry_b, signed_distance)`` for every pair nearer
        than the margin.
    solver_success : bool
        Whether the optimizer itself reported success.
    """

    success: bool
    q: np.ndarray
    min_singular_value: float
    singular_values: dict
    position_error: float
    angle_error: float
    collisions: list
    solver_success: bool

    def arm_q(self, side):
        """The 6 joint angles of one arm."""
        return self.q[:6] if side == "left" else self.q[6:]


class DualArmIK:
    """Inverse kinematics of both palms on a scene's plant.

    Parameters
    ----------
    scenario : Scenario or str or pathlib.Path, optional
        Scene to solve in (default scenario if omitted). A continuous-time
        plant and SceneGraph are built for it.
    position_tolerance : float
        Bound of the tcp position constraints, m (per axis).
    angle_tolerance : float
        Bound of the tcp orientation constraints, radians. A solution is
        accepted if it meets both bounds to within a factor of 10 (solver
        feasibility tolerance).
    posture_weight : float
        Weight of the quadratic cost towards the nominal posture.
    margin : float
        Distance, m, below which robot geometry near the world or the box
        counts as a collision (see :meth:`collisions`).
    """

    def __init__(self, scenario=None, position_tolerance=1e-5,
                 angle_tolerance=1e-5, posture_weight=0.01,
                 margin=DEFAULT_MARGIN):
        if not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        self.scenario = scenario
        builder = DiagramBuilder()
        self.scene = build_scene(builder, scenario, time_step=0.0)
        self.plant = self.scene.plant
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = self.plant.GetMyMutableContextFromRoot(
            self.context)
        self.position_tolerance = position_tolerance
        self.angle_tolerance = angle_tolerance
        self.posture_weight = posture_weight
        if margin < 0.0:
            raise DrakeLfdError(f"margin must be >= 0, got {margin}")
        self.margin = float(margin)
        self._arm_index = np.concatenate(
            [arm_joint_indices(self.plant, self.scene.adam, s)
             for s in ARM_SIDES])
        self._palm_bodies = {
            self.plant.GetBodyByName(f"{s}_palm_link", self.scene.adam)
            .index() for s in ARM_SIDES}
        self._box_body = self.scene.box_body.index()
        self._fixed_instances = set(self.scene.fixed.values())

    # -- public --------------------------------------------------------------

    def solve_targets(self, targets, X_WO=None, q_seed=None,
                      check_collisions=True, alternates=False):
        """Solve for both arms given tcp target poses.

        Parameters
        ----------
        targets : dict of str to RigidTransform
            ``{"left": X_WL, "right": X_WR}``, e.g. from
            :func:`palm_target_poses`.
        X_WO : RigidTransform, optional
            Where the box is during the solve (collision check); the pick
            pose if omitted.
        q_seed : array_like, shape (12,), optional
            Initial guess and posture-cost centre (left arm, right arm);
            tried before the nominal posture.
        check_collisions : bool
        alternates : bool
            Also try the other elbow families (:data:`ALTERNATE_SEEDS`);
            off by default so solutions stay in the nominal family.

        Returns
        -------
        DualArmIKResult
            The first collision-free success over the seeds, else the best
            attempt (``success`` False).
        """
        self.set_box_pose(X_WO if X_WO is not None else
                           self.scenario.pick.X_WO.to_rigid_transform())
        best = None
        for seed in self._seeds(q_seed, alternates):
            result = self._solve_once(targets, seed, check_collisions)
            if result.success:
                return result
            if best is None or result.position_error < best.position_error:
                best = result
        return best

    def solve_box(self, X_WO, width=None, q_seed=None, clearance=0.0,
                  check_collisions=True, alternates=False):
        """Solve for both palms holding the box at ``X_WO``.

        Parameters
        ----------
        X_WO : RigidTransform
            Box-centre pose in the world.
        width : float, optional
            Box width; the scenario box's if omitted.
        q_seed : array_like, shape (12,), optional
        clearance : float
            Palm gap from the faces (0: pressing by the scenario's
            press_depth).
        check_collisions : bool
        alternates : bool
            See :meth:`solve_targets`.

        Returns
        -------
        DualArmIKResult
        """
        grasp = self.scenario.grasp
        targets = palm_target_poses(
            X_WO, self.scenario.box.width if width is None else width,
            grasp.press_depth, np.deg2rad(grasp.palm_roll_deg), clearance)
        return self.solve_targets(targets, X_WO, q_seed, check_collisions,
                                  alternates)

    def tcp_poses(self, q):
        """World poses of both tcps at arm angles ``q`` (12,)."""
        self.set_arm_q(q)
        return {s: self.scene.tcp[s].CalcPoseInWorld(self.plant_context)
                for s in ARM_SIDES}

    def singular_values(self, q):
        """Smallest singular value of each arm's 6x6 tcp Jacobian at ``q``.

        The Jacobian maps the arm's joint rates to the tcp's spatial
        velocity (angular rad/s, translational m/s) in the world.
        """
        self.set_arm_q(q)
        values = {}
        for side, cols in zip(ARM_SIDES, np.split(self._arm_index, 2)):
            J = self.plant.CalcJacobianSpatialVelocity(
                self.plant_context, JacobianWrtVariable.kQDot,
                self.scene.tcp[side], np.zeros(3), self.plant.world_frame(),
                self.plant.world_frame())[:, cols]
            values[side] = float(np.linalg.svd(J, compute_uv=False)[-1])
        return values

    def collisions(self, q, X_WO=None):
        """Robot geometry nearer than the margin, at arm angles ``q``.

        Palm-on-box contact is allowed (it is the grasp) and the box may
        touch but not penetrate the table and the rack (resting, sliding in);
        every other pair involving the robot or the box that is closer than
        ``self.margin`` is listed (the robot's own pairs are filtered by
        the model).

        Parameters
        ----------
        q : array_like, shape (12,)
        X_WO : RigidTransform, optional
            Box pose; the last one set if omitted.

        Returns
        -------
        list of (str, str, float)
            Geometry names (``model::geometry``) and signed distance, m
            (negative: penetration).
        """
        if X_WO is not None:
            self.set_box_pose(X_WO)
        self.set_arm_q(q)
        query = self.scene.scene_graph.get_query_output_port().Eval(
            self.scene.scene_graph.GetMyContextFromRoot(self.context))
        inspector = query.inspector()
        found = []
        pairs = [(p.id_A, p.id_B, p.distance) for p in
                 query.ComputeSignedDistancePairwiseClosestPoints(
                     max(self.margin, 1e-6))]
        for id_a, id_b, distance in pairs:
            a, b = (self.plant.GetBodyFromFrameId(inspector.GetFrameId(g))
                    for g in (id_a, id_b))
            limit = self._contact_limit(a, b)
            if limit is not None and distance < limit:
                found.append((inspector.GetName(id_a),
                              inspector.GetName(id_b), float(distance)))
        return found

    def set_box_pose(self, X_WO):
        """Put the box at ``X_WO`` in the solver's plant context."""
        self.plant.SetFreeBodyPose(self.plant_context, self.scene.box_body,
                                   X_WO)

    def set_arm_q(self, q):
        """Put both arms at ``q`` (12,) in the solver's plant context."""
        q = np.asarray(q, dtype=float)
        if q.shape != (12,):
            raise DrakeLfdError(f"q must have shape (12,), got {q.shape}")
        full = self.plant.GetPositions(self.plant_context).copy()
        full[self._arm_index] = q
        self.plant.SetPositions(self.plant_context, full)

    # -- internals -----------------------------------------------------------

    def _seeds(self, q_seed, alternates):
        seeds = [] if q_seed is None else [np.asarray(q_seed, dtype=float)]
        seeds.append(ADAM_NOMINAL_Q)
        if alternates:
            seeds += list(ALTERNATE_SEEDS)
        for seed in seeds:
            if seed.shape != (12,):
                raise DrakeLfdError(f"q_seed must have shape (12,), got "
                                    f"{seed.shape}")
        return seeds

    def _contact_limit(self, a, b):
        """Smallest allowed signed distance between bodies a and b, or None.

        Palms may press into the box (the grasp). The box may touch, not
        penetrate, the table and the rack (resting on its support, sliding
        in just above it). Everything else involving the robot keeps the
        margin; world-against-world pairs are not the robot's business.
        """
        ids = {a.index(), b.index()}
        robot = self.scene.adam in (a.model_instance(), b.model_instance())
        if self._box_body in ids:
            other = b if a.index() == self._box_body else a
            if other.index() in self._palm_bodies:
                return None
            if other.model_instance() in self._fixed_instances:
                return -BOX_PENETRATION_TOLERANCE
            return self.margin
        return self.margin if robot else None

    def _solve_once(self, targets, seed, check_collisions):
        plant, W = self.plant, self.plant.world_frame()
        q_full = self.plant.GetPositions(self.plant_context).copy()
        q_full[self._arm_index] = seed
        ik = InverseKinematics(plant, self.plant_context)
        qv = ik.q()
        for side in ARM_SIDES:
            X = targets[side]
            tol = self.position_tolerance
            ik.AddPositionConstraint(self.scene.tcp[side], np.zeros(3), W,
                                     X.translation() - tol,
                                     X.translation() + tol)
            ik.AddOrientationConstraint(self.scene.tcp[side],
                                        RotationMatrix(), W, X.rotation(),
                                        self.angle_tolerance)
        prog = ik.prog()
        others = np.setdiff1d(np.arange(plant.num_positions()),
                              self._arm_index)
        # Everything but the arms (the free box) stays where it is.
        prog.AddBoundingBoxConstraint(q_full[others], q_full[others],
                                      qv[others])
        prog.AddQuadraticErrorCost(
            self.posture_weight * np.eye(12), seed, qv[self._arm_index])
        prog.SetInitialGuess(qv, q_full)
        result = Solve(prog)
        q = result.GetSolution(qv)[self._arm_index]
        return self._evaluate(q, targets, result.is_success(),
                              check_collisions)

    def _evaluate(self, q, targets, solver_success, check_collisions):
        reached = self.tcp_poses(q)
        pos_err = max(np.linalg.norm(reached[s].translation()
                                     - targets[s].translation())
                      for s in ARM_SIDES)
        ang_err = max(reached[s].rotation().InvertAndCompose(
            targets[s].rotation()).ToAngleAxis().angle() for s in ARM_SIDES)
        sv = self.singular_values(q)
        hits = self.collisions(q) if check_collisions else []
        ok = (solver_success and pos_err <= 10 * self.position_tolerance
              and ang_err <= 10 * self.angle_tolerance and not hits)
        return DualArmIKResult(
            success=bool(ok), q=q, min_singular_value=min(sv.values()),
            singular_values=sv, position_error=float(pos_err),
            angle_error=float(ang_err), collisions=hits,
            solver_success=bool(solver_success))


@dataclasses.dataclass
class PlaceReachability:
    """Reachability of one place of the box (pick pose or a shelf slot)."""

    name: str
    result: DualArmIKResult

    @property
    def reachable(self):
        """Both palms reach their grasp poses without collision."""
        return self.result.success


def scenario_reachability(scenario=None, ik=None):
    """Check that both arms can hold the box at the pick pose and every slot.

    Parameters
    ----------
    scenario : Scenario or str or pathlib.Path, optional
    ik : DualArmIK, optional
        Reuse an existing solver (its scenario is then used).

    Returns
    -------
    list of PlaceReachability
        Pick place first, then the slots in file order.
    """
    ik = ik or DualArmIK(scenario)
    places = [ik.scenario.pick] + list(ik.scenario.slots)
    return [PlaceReachability(p.name,
                              ik.solve_box(p.X_WO.to_rigid_transform()))
            for p in places]


def carry_path_reachability(ik, slot_name, samples_per_leg=20):
    """Follow the scenario's carry path to a slot with continuous IK.

    Each leg between :func:`carry_waypoints` is sampled uniformly and solved
    seeded by the previous solution (as a controller tracking the path
    would), so a branch switch or a collision anywhere on the way shows.

    Parameters
    ----------
    ik : DualArmIK
    slot_name : str
    samples_per_leg : int

    Returns
    -------
    success : bool
    min_singular_value : float
        Smallest over the samples solved.
    failure : str
        Empty on success, else where and why it failed.
    """
    waypoints = carry_waypoints(ik.scenario, slot_name)
    q, smallest = None, np.inf
    for leg, (X0, X1) in enumerate(zip(waypoints[:-1], waypoints[1:])):
        for s in np.linspace(0.0, 1.0, samples_per_leg):
            p = (1.0 - s) * X0.translation() + s * X1.translation()
            X = RigidTransform(X0.rotation() if s < 1.0 else X1.rotation(),
                               p)
            result = ik.solve_box(X, q_seed=q)
            if not result.success:
                return False, smallest, (
                    f"leg {leg}, box at {np.round(p, 3).tolist()}: "
                    f"collisions {result.collisions[:2]}")
            q, smallest = result.q, min(smallest, result.min_singular_value)
    return True, smallest, ""
