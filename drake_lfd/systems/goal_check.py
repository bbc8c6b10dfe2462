"""Before a run: can both arms carry the box to a goal along its keyframes without the box meeting an arm?

A goal's reachability at the slot alone (one IK solve from the nominal
posture) says nothing about the configurations the arms pass through on the
way, nor about the elbow family the run's differential IK is in: that IK
starts from the robot's initial joint angles and follows the path
continuously.  :func:`carry_clearance` follows the goal's box keyframes
(:func:`~drake_lfd.systems.wiring.goal_keyframes`: pick, lifted, in front of
the rack, above the slot, in the slot) the same way -- each sample solved
seeded by the previous solution, starting from the grasp nearest the initial
posture -- and checks every sample for collisions of the robot with the box,
the scene and itself (:meth:`~drake_lfd.systems.dual_arm_ik.DualArmIK.collisions`,
with its margin), so a goal that would bring the box into an upper arm, or
an arm into the chest, is refused before the run instead of found by it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.math import RigidTransform

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.lfd import pose7_to_rigid_transform

#: names of the keyframes of :func:`~drake_lfd.systems.wiring.goal_keyframes`, in order
KEYFRAME_NAMES = ("pick", "lifted", "in front of the rack", "above the slot", "slot")


@dataclasses.dataclass
class CarryClearance:
    """The result of :func:`carry_clearance`.

    ``ok``: every sample reached without a collision.  Otherwise ``where``
    says on which leg (between which keyframes, at which fraction of it) and
    ``collisions`` lists the pairs (geometry names and signed distance, m)
    or is empty when the palms could not reach their poses there
    (``position_error``, m).
    """

    ok: bool
    where: str = ""
    box_position: np.ndarray | None = None
    collisions: list = dataclasses.field(default_factory=list)
    position_error: float = 0.0
    q: np.ndarray | None = None
    angle_error: float = 0.0
    min_singular_value: float = float("inf")

    def describe(self) -> str:
        """One line for a refusal message."""
        if self.ok:
            return "clear"
        at = f" (box at {np.round(self.box_position, 3).tolist()})" if self.box_position is not None else ""
        if self.collisions:
            pairs = ", ".join(f"{a.split('::')[-1]} / {b.split('::')[-1]} at {d * 1e3:.1f} mm"
                              for a, b, d in self.collisions[:3])
            return f"{self.where}{at}: {pairs}"
        return f"{self.where}{at}: the palms cannot reach their grasp poses ({shortfall(self)})"


#: smallest singular value of an arm's tcp Jacobian below which the IK's answer is a stretched (singular) arm
SINGULAR = 1e-3


def shortfall(res) -> str:
    """How far an IK answer (a :class:`~drake_lfd.systems.dual_arm_ik.DualArmIKResult` or a
    :class:`CarryClearance`) is from the palms' grasp poses, and whether an arm ended stretched straight."""
    words = f"{res.position_error * 1e3:.1f} mm and {np.degrees(res.angle_error):.1f} deg off"
    if res.min_singular_value < SINGULAR:
        words += ", an arm stretched straight (a singular posture): out of its reach"
    return words


def carry_clearance(ik, keyframes, q_start=None, samples_per_leg: int = 5, first_leg: int = 0,
                    margin: float | None = None, defer=()) -> CarryClearance:
    """Follow a goal's box keyframes with continuous IK and report the first collision or unreachable sample.

    Parameters
    ----------
    ik : DualArmIK
        Solver on the run's scenario (its box width, grasp and margin).
    keyframes : array_like, shape (K, 7)
        Box pose7 rows along the carry (e.g. :func:`~drake_lfd.systems.wiring.slot_keyframes`).
    q_start : array_like, shape (12,), optional
        Joint angles the run starts from: the first keyframe is solved seeded
        by them, so the check follows the elbow family the run's IK will be in.
    samples_per_leg : int
        Samples per leg between consecutive keyframes (the leg's end included).
        Positions are interpolated linearly; the orientation changes to the
        next keyframe's at the leg's end, as :func:`carry_waypoints` does.
    first_leg : int
        Start at this keyframe (0: the first).
    margin : float, optional
        Collision margin of this check, m (default: the solver's own,
        ``ik.margin``); restored afterwards.
    defer : iterable of str
        Model names (the scenario's fixed models) whose collisions *between*
        keyframes are left to the run's clearance repair
        (:mod:`drake_lfd.systems.clearance`), which moves the path there; at a
        keyframe -- a via-point, which nothing moves -- they still fail the check.

    Returns
    -------
    CarryClearance
    """
    keys = np.asarray(keyframes, float)
    if keys.ndim != 2 or keys.shape[1] != 7 or keys.shape[0] < 1:
        raise DrakeLfdError(f"keyframes: expected (K, 7) box poses, got shape {keys.shape}")
    if int(samples_per_leg) < 1:
        raise DrakeLfdError(f"samples_per_leg: expected at least 1, got {samples_per_leg}")
    if not 0 <= int(first_leg) < keys.shape[0]:
        raise DrakeLfdError(f"first_leg: expected an index into the {keys.shape[0]} keyframes, got {first_leg}")
    if margin is not None and not margin >= 0:
        raise DrakeLfdError(f"margin: expected a distance >= 0 m, got {margin}")
    saved = ik.margin
    if margin is not None:
        ik.margin = float(margin)
    try:
        return _follow(ik, keys, q_start, int(samples_per_leg), int(first_leg), tuple(defer))
    finally:
        ik.margin = saved


def _deferred(res, defer) -> bool:
    """Whether every collision of a sample that failed is with one of the ``defer`` models (and it was reached)."""
    if not defer or not res.collisions or res.position_error > 1e-3:
        return False
    return all(any(name.split("::")[0] in defer for name in (a, b)) for a, b, _ in res.collisions)


def _follow(ik, keys, q_start, samples_per_leg, first_leg, defer=()) -> CarryClearance:
    Xs = [pose7_to_rigid_transform(k) for k in keys]
    names = KEYFRAME_NAMES if len(Xs) == len(KEYFRAME_NAMES) else tuple(f"keyframe {i}" for i in range(len(Xs)))
    first = ik.solve_box(Xs[first_leg], q_seed=q_start)
    if not first.success:
        return CarryClearance(False, f"at the {names[first_leg]}", Xs[first_leg].translation(), first.collisions,
                              first.position_error, first.q, first.angle_error, first.min_singular_value)
    q = first.q
    for leg in range(first_leg, len(Xs) - 1):
        A, B = Xs[leg], Xs[leg + 1]
        for u in np.linspace(0.0, 1.0, samples_per_leg + 1)[1:]:
            p = (1.0 - u) * A.translation() + u * B.translation()
            X = RigidTransform(B.rotation() if u >= 1.0 else A.rotation(), p)
            res = ik.solve_box(X, q_seed=q)
            if not res.success and u < 1.0 and _deferred(res, defer):
                q = res.q
                continue
            if not res.success:
                return CarryClearance(False, f"from the {names[leg]} to the {names[leg + 1]} ({u:.0%} of the way)",
                                      p, res.collisions, res.position_error, res.q, res.angle_error,
                                      res.min_singular_value)
            q = res.q
    return CarryClearance(True, q=q)
