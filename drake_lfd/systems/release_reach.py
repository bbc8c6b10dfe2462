"""Before a run: can both palms open as demonstrated where they let go of the box, or must they open less?

At the released via-point each palm leaves the box's face along the
demonstrated direction, 6.4 cm for the default skill.  At a slot deep in the
rack and turned, that opening can take an arm past its reach: the left arm at
``high_back`` turned -9 to -12 deg would have to stretch its elbow straight
(the differential IK keeps it ``diff_ik.elbow_margin`` off).  The run's IK then
stops at the margin, the speed governor holds the phase for it -- up to 3.5 s in
the random schedules of ``benchmarks/bench_generalization.py`` (9 of 200 of
seed 0), 18-54 mm behind -- and, as the target comes back into reach on the
way to the rest pose, the arm catches up: in a physical run with the roles
swapped that catch-up drove a shoulder past its velocity limit (a safe stop).

:func:`release_openings` finds, for each goal's slot, the largest fraction of
the demonstrated opening (:meth:`~drake_lfd.skill.DualArmSkill.released_palms`)
that both arms reach with their elbows at least ``headroom`` beyond the IK's
margin, seeded from the arms' solution at the slot (the elbow family the run is
in); a goal that reaches the whole opening keeps 1 and its plan bit for bit.
"""

from __future__ import annotations

import numpy as np

from drake_lfd.se3 import compose_pose7
from drake_lfd.systems.dual_arm_diff_ik import ELBOW_INDEX
from drake_lfd.systems.lfd import pose7_to_rigid_transform
from drake_lfd.systems.settings import load_control_settings

#: the fractions of the demonstrated opening tried, largest first (the last is still clear of the faces:
#: 1.9 cm for the default skill)
FRACTIONS = (1.0, 0.8, 0.6, 0.45, 0.3)
#: rad beyond ``diff_ik.elbow_margin`` an elbow must stay at the released pose
HEADROOM = 0.05


def slot_key(goal) -> bytes:
    """What a goal's release depends on: its slot pose (the last keyframe)."""
    return np.asarray(goal.keyframes, float)[-1].tobytes()


def _elbows_clear(q, q_slot, limit: float) -> bool:
    """Both elbows at least ``limit`` from straight, on the side they are at the slot."""
    for arm in (0, 6):
        e, e0 = float(q[arm + ELBOW_INDEX]), float(q_slot[arm + ELBOW_INDEX])
        if e * np.sign(e0 or 1.0) < limit:
            return False
    return True


def release_opening(ik, skill, slot_pose7, q_slot, fractions=FRACTIONS, headroom: float = HEADROOM) -> float:
    """The largest of ``fractions`` of the demonstrated opening both palms reach at this slot (the smallest
    if none is).

    ``ik``: a :class:`~drake_lfd.systems.dual_arm_ik.DualArmIK`; ``q_slot``: both arms' joints (12,) holding
    the box at ``slot_pose7`` (the seed, and the elbow family).
    """
    limit = float(load_control_settings().diff_ik.elbow_margin) + float(headroom)
    slot = np.asarray(slot_pose7, float)
    X_WO = pose7_to_rigid_transform(slot)
    sides = (skill.leader_side, skill.follower_side)
    for f in fractions:
        palms = skill.released_palms(f)
        targets = {side: pose7_to_rigid_transform(compose_pose7(slot, X_O)) for side, X_O in zip(sides, palms)}
        res = ik.solve_targets(targets, X_WO, q_seed=q_slot, check_collisions=False)
        if res.success and _elbows_clear(res.q, q_slot, limit):
            return float(f)
    return float(fractions[-1])


def release_openings(ik, skill, goals, slot_solutions: dict, fractions=FRACTIONS) -> dict:
    """``{slot_key: fraction}`` for each distinct slot of ``goals`` with a solution in ``slot_solutions``
    (``{slot_key: q (12,)}``, from the pre-run reach check)."""
    out = {}
    for g in goals:
        key = slot_key(g)
        if key in out or key not in slot_solutions:
            continue
        out[key] = release_opening(ik, skill, g.keyframes[-1], slot_solutions[key], fractions)
    return out
