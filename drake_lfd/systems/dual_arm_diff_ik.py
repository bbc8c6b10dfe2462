"""Differential inverse kinematics for both of ADAM's arms: a Python LeafSystem and a C++ sub-diagram."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsIntegrator,
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DoDifferentialInverseKinematics,
)
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, MatrixGain

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import (
    ARM_SIDES,
    arm_joint_indices,
    arm_joint_names,
    control_plant_instance,
    load_adam_arm_plant,
    tcp_frame_name,
)
from drake_lfd.systems.lfd import TICK_HZ
from drake_lfd.systems.settings import DiffIkSettings, load_control_settings

ELBOW_INDEX = 2  # base, shoulder, elbow, wrist 1-3


def elbow_limited(lo, hi, q_elbow, margin):
    """(lo, hi) of one arm's six joints with the elbow kept ``margin`` (rad) away from 0 on q_elbow's side.

    A straight elbow is a singularity, where the IK's joint speeds flip from
    tick to tick at their limits (``diff_ik.elbow_margin`` in control.yaml).
    """
    lo, hi = np.array(lo, float), np.array(hi, float)
    if q_elbow >= 0.0:
        lo[ELBOW_INDEX] = max(lo[ELBOW_INDEX], min(margin, q_elbow))
    else:
        hi[ELBOW_INDEX] = min(hi[ELBOW_INDEX], max(-margin, q_elbow))
    return lo, hi


class DualArmDiffIK(LeafSystem):
    """Steps both arms' joints towards their desired tool-centre poses at a fixed rate.

    Each tick, per arm, the pose error to the desired pose is turned into the
    spatial velocity that would close it in one step, and Drake's
    ``DoDifferentialInverseKinematics`` finds the joint velocity that follows
    it best within the arm's joint position and velocity limits (it scales the
    motion down rather than leave them).  An unreachable target therefore
    saturates: the arm stops at the closest pose it can reach along the way,
    within its limits, and the status output says so.

    Input ports
    -----------
    left_pose_desired, right_pose_desired : RigidTransform

    Output ports
    ------------
    arm_positions : BasicVector (12)
        Commanded joint angles, left arm then right arm.
    status : dict
        Per arm: the solver status name, whether it found a solution, and the
        tracking error (m, rad) to the desired pose at the start of the step.

    Args:
        q0: initial joint angles (12,).
        period: update period (s).
        velocity_scale: fraction of the joint velocity limits used (in (0, 1]).
        iterations: linearize-and-solve passes per tick (>= 1); default the settings'.
        plant: the run's ADAM-only control plant (:func:`~drake_lfd.systems.adam.load_adam_plant`);
            one is loaded if omitted.
        settings: a :class:`~drake_lfd.systems.settings.DiffIkSettings` (default:
            ``models/scenarios/control.yaml``'s).
    """

    def __init__(self, q0, period: float = 1.0 / TICK_HZ, velocity_scale: float = 1.0, iterations: int | None = None,
                 plant=None, settings: DiffIkSettings | None = None):
        super().__init__()
        self.settings = load_control_settings().diff_ik if settings is None else settings
        self.iterations = int(self.settings.iterations if iterations is None else iterations)
        if self.iterations < 1:
            raise DrakeLfdError(f"iterations: expected at least 1 pass per tick, got {iterations}")
        # m and rad: below this the linearization error is not worth another pass
        self.tolerance = float(self.settings.tolerance)
        self.plant, self.adam = control_plant_instance(plant)
        self._ctx = self.plant.CreateDefaultContext()
        q0 = np.asarray(q0, float)
        if q0.shape != (12,) or not np.all(np.isfinite(q0)):
            raise DrakeLfdError(f"q0: expected 12 finite joint angles, got shape {q0.shape}")
        if not 0.0 < velocity_scale <= 1.0:
            raise DrakeLfdError(f"velocity_scale: expected a fraction in (0, 1], got {velocity_scale}")
        self.period = float(period)
        self._idx = {s: arm_joint_indices(self.plant, self.adam, s) for s in ARM_SIDES}
        self._vidx = {s: np.array([self.plant.GetJointByName(n, self.adam).velocity_start()
                                   for n in self._joint_names(s)]) for s in ARM_SIDES}
        self._frames = {s: self.plant.GetFrameByName(tcp_frame_name(s), self.adam) for s in ARM_SIDES}
        lo, hi = self.plant.GetPositionLowerLimits(), self.plant.GetPositionUpperLimits()
        vmax = self.plant.GetVelocityUpperLimits()
        self.limits = {}
        self._params = {}
        for s in ARM_SIDES:
            p = DifferentialInverseKinematicsParameters(6, 6)
            p.set_time_step(self.period)
            # The IK's own position limits: the joints', with the elbow kept off straight.
            p.set_joint_position_limits(elbow_limited(lo[self._idx[s]], hi[self._idx[s]],
                                                      q0[self._slice(s)][ELBOW_INDEX], self.settings.elbow_margin))
            v = velocity_scale * vmax[self._vidx[s]]
            p.set_joint_velocity_limits((-v, v))
            p.set_nominal_joint_position(q0[self._slice(s)])
            self._params[s] = p
            self.limits[s] = (lo[self._idx[s]], hi[self._idx[s]], v)
        #: the joints' own velocity limits (12,), left then right (``limits`` holds the scaled ones the IK uses)
        self.joint_velocity_limits = np.concatenate([vmax[self._vidx[s]] for s in ARM_SIDES])
        self.velocity_scale = float(velocity_scale)
        self._desired = {s: self.DeclareAbstractInputPort(f"{s}_pose_desired", AbstractValue.Make(RigidTransform()))
                         for s in ARM_SIDES}
        self._q = self.DeclareDiscreteState(BasicVector(q0))
        self._status = self.DeclareAbstractState(AbstractValue.Make({}))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclareVectorOutputPort("arm_positions", 12, self._calc_q,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make({}),
                                       lambda c, o: o.set_value(c.get_abstract_state(self._status).get_value()))

    @staticmethod
    def _joint_names(side):
        return arm_joint_names(side)

    @staticmethod
    def _slice(side):
        return slice(0, 6) if side == "left" else slice(6, 12)

    def _calc_q(self, context, out):
        out.SetFromVector(context.get_discrete_state(self._q).get_value())

    def tcp_poses(self, q):
        """World poses (RigidTransform) of both tcps for joint angles q (12,)."""
        full = np.zeros(self.plant.num_positions())
        for s in ARM_SIDES:
            full[self._idx[s]] = q[self._slice(s)]
        self.plant.SetPositions(self._ctx, full)
        return {s: self._frames[s].CalcPoseInWorld(self._ctx) for s in ARM_SIDES}

    def step(self, q, desired: dict):
        """One IK step from q (12,) towards desired poses; returns (q_next, status)."""
        q = np.asarray(q, float)
        full = np.zeros(self.plant.num_positions())
        for s in ARM_SIDES:
            full[self._idx[s]] = q[self._slice(s)]
        self.plant.SetPositions(self._ctx, full)
        q_next = q.copy()
        status = {}
        world = self.plant.world_frame()
        for s in ARM_SIDES:
            lo, hi, vmax = self.limits[s]
            q_start = q[self._slice(s)]
            qa = q_start.copy()
            Xd = desired[s]
            first = None
            # A few Newton-like passes per tick: the first closes the error to first order,
            # the next ones remove the linearization error of a fast move. The total step
            # stays within the velocity limits.
            for it in range(self.iterations):
                full[self._idx[s]] = qa
                self.plant.SetPositions(self._ctx, full)
                X = self._frames[s].CalcPoseInWorld(self._ctx)
                dp = Xd.translation() - X.translation()
                aa = (Xd.rotation() @ X.rotation().inverse()).ToAngleAxis()
                if first is None:
                    first = (float(np.linalg.norm(dp)), float(abs(aa.angle())))
                elif np.linalg.norm(dp) < self.tolerance and abs(aa.angle()) < self.tolerance:
                    break  # the first pass was accurate enough: most ticks stop here
                V = np.concatenate([aa.axis() * aa.angle(), dp]) / self.period
                J = self.plant.CalcJacobianSpatialVelocity(self._ctx, JacobianWrtVariable.kV, self._frames[s],
                                                           np.zeros(3), world, world)[:, self._vidx[s]]
                res = DoDifferentialInverseKinematics(qa, np.zeros(6), V, J, self._params[s])
                ok = (res.status == DifferentialInverseKinematicsStatus.kSolutionFound
                      and res.joint_velocities is not None)
                v = np.asarray(res.joint_velocities).reshape(-1) if res.joint_velocities is not None else np.zeros(6)
                if not np.all(np.isfinite(v)):
                    v, ok = np.zeros(6), False
                step = np.clip(qa + v * self.period, lo, hi) - q_start
                qa = q_start + np.clip(step, -vmax * self.period, vmax * self.period)
                if it == 0:
                    status_name = str(res.status).split(".")[-1]
                    solved = bool(ok)
            q_next[self._slice(s)] = qa
            full[self._idx[s]] = qa
            status[s] = {"status": status_name, "solved": solved,
                         "tracking_error_m": first[0], "tracking_error_rad": first[1]}
        return q_next, status

    def _update(self, context, state):
        q = context.get_discrete_state(self._q).get_value()
        desired = {s: self._desired[s].Eval(context) for s in ARM_SIDES}
        q_next, status = self.step(q, desired)
        state.get_mutable_discrete_state(self._q).set_value(q_next)
        state.get_mutable_abstract_state(self._status).set_value(status)


class DualArmDiffIKIntegrators(Diagram):
    """Both arms' differential IK as a sub-diagram of Drake's own C++ systems.

    One ``DifferentialInverseKinematicsIntegrator`` per arm, each on a plant
    of ADAM with only that arm's six joints free (so its QP has six
    variables), and C++ gains and an adder that assemble the 12 commanded
    angles (left then right).  Nothing of it runs in Python on the tick.
    Accuracy: one linearized step per tick, like :class:`DualArmDiffIK` with
    ``iterations=1``.  Drake's integrators start at zero joint angles:
    :meth:`initialize` puts ``q0`` into a context (after a reset too).

    Input ports
    -----------
    left_pose_desired, right_pose_desired : RigidTransform

    Output ports
    ------------
    arm_positions : BasicVector (12)
        Commanded joint angles, left arm then right arm.

    Args:
        q0: initial joint angles (12,).
        period: the integrators' step, s.
        velocity_scale: fraction of the joint velocity limits used (in (0, 1]).
        plant: the run's ADAM-only control plant (:func:`~drake_lfd.systems.adam.load_adam_plant`)
            for :meth:`tcp_poses` and the limits; one is loaded if omitted.
        settings: a :class:`~drake_lfd.systems.settings.DiffIkSettings` (default: control.yaml's).
    """

    def __init__(self, q0, period: float = 1.0 / TICK_HZ, velocity_scale: float = 1.0, plant=None,
                 name: str = "dual_arm_diff_ik", settings: DiffIkSettings | None = None):
        super().__init__()
        q0 = np.asarray(q0, float)
        if q0.shape != (12,) or not np.all(np.isfinite(q0)):
            raise DrakeLfdError(f"q0: expected 12 finite joint angles, got shape {q0.shape}")
        #: FK and limits on the control plant, for callers (its step is not used on the tick)
        self.helper = DualArmDiffIK(q0, period, velocity_scale, plant=plant, settings=settings)
        self.plant = self.helper.plant
        self.q0 = q0
        builder = DiagramBuilder()
        self._arm_plants, self.integrators = {}, {}
        adder = builder.AddNamedSystem("sum", Adder(2, 12))
        for k, s in enumerate(ARM_SIDES):
            plant_s, adam = load_adam_arm_plant(s)
            idx = arm_joint_indices(plant_s, adam, s)
            p = DifferentialInverseKinematicsParameters(plant_s.num_positions(), plant_s.num_velocities())
            p.set_time_step(period)
            lo_arm, hi_arm = plant_s.GetPositionLowerLimits(), plant_s.GetPositionUpperLimits()
            lo_arm[idx], hi_arm[idx] = elbow_limited(lo_arm[idx], hi_arm[idx], q0[DualArmDiffIK._slice(s)][ELBOW_INDEX],
                                                     self.helper.settings.elbow_margin)
            p.set_joint_position_limits((lo_arm, hi_arm))
            v = velocity_scale * plant_s.GetVelocityUpperLimits()
            p.set_joint_velocity_limits((-v, v))
            q_arm0 = np.zeros(plant_s.num_positions())
            q_arm0[idx] = q0[DualArmDiffIK._slice(s)]
            p.set_nominal_joint_position(q_arm0)
            frame = plant_s.GetFrameByName(tcp_frame_name(s), adam)
            integ = builder.AddNamedSystem(f"{s}_integrator", DifferentialInverseKinematicsIntegrator(
                plant_s, frame, period, p, None, True))
            # Place this arm's six angles into its slots of the 12-vector.
            S = np.zeros((12, plant_s.num_positions()))
            S[np.arange(6) + (0 if s == "left" else 6), idx] = 1.0
            gain = builder.AddNamedSystem(f"{s}_select", MatrixGain(S))
            builder.Connect(integ.GetOutputPort("joint_positions"), gain.get_input_port())
            builder.Connect(gain.get_output_port(), adder.get_input_port(k))
            builder.ExportInput(integ.GetInputPort("X_AE_desired"), f"{s}_pose_desired")
            # The integrator keeps a reference to its plant: it lives as long as this diagram.
            self._arm_plants[s] = (plant_s, adam, q_arm0)
            self.integrators[s] = integ
        builder.ExportOutput(adder.get_output_port(), "arm_positions")
        builder.BuildInto(self)
        self.set_name(name)

    def initialize(self, root_context, diagram=None):
        """Set both integrators' joint positions to q0 in ``root_context`` (before the simulator's Initialize)."""
        for s, integ in self.integrators.items():
            integ.SetPositions(integ.GetMyMutableContextFromRoot(root_context), self._arm_plants[s][2])

    @property
    def limits(self):
        """Per arm (lo, hi, scaled velocity limit), as :attr:`DualArmDiffIK.limits`."""
        return self.helper.limits

    @property
    def joint_velocity_limits(self):
        """The joints' own velocity limits (12,), left then right."""
        return self.helper.joint_velocity_limits

    def tcp_poses(self, q):
        """World poses (RigidTransform) of both tcps for joint angles q (12,)."""
        return self.helper.tcp_poses(q)
