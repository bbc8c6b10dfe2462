"""box_dropped and box_placed mean one thing in both modes: the box left the palms while held / it was released
at the final slot."""

import numpy as np

from drake_lfd.systems.pick_and_place_summary import DROP_GAP_M, box_outcome

HOLD = (2.0, 6.0)
GOAL = np.array([0.5, 0.0, 1.0, 0, 0, 0, 1.0])


def _run(ph_end=8.0, jump_at=None, end=GOAL):
    ph = np.arange(0.0, ph_end, 1 / 30)
    mid = np.stack([0.2 + 0.3 * np.clip((ph - 2) / 4, 0, 1), np.zeros_like(ph), 0.8 + 0.2 * np.clip((ph - 2) / 4, 0, 1)], 1)
    el = np.concatenate([mid + [0, 0.1, 0], np.tile([0, 0, 0, 1.0], (ph.size, 1))], 1)
    er = np.concatenate([mid - [0, 0.1, 0], np.tile([0, 0, 0, 1.0], (ph.size, 1))], 1)
    box = np.concatenate([mid, np.tile([0, 0, 0, 1.0], (ph.size, 1))], 1)
    if jump_at is not None:
        box[ph >= jump_at, 2] -= 2 * DROP_GAP_M  # it slid out of the palms
    if end is not None:
        box[-1] = end
    return box, el, er, ph


def test_carried_and_released_at_the_slot_is_placed_not_dropped():
    out = box_outcome(*_run(), HOLD, GOAL)
    assert out == {"box_held": True, "box_dropped": False, "box_placed": True,
                   "box_palm_midpoint_offset_max_m": out["box_palm_midpoint_offset_max_m"]}
    assert out["box_palm_midpoint_offset_max_m"] < 1e-9


def test_leaving_the_palms_while_held_is_dropped_and_not_placed():
    out = box_outcome(*_run(jump_at=4.0), HOLD, GOAL)
    assert out["box_dropped"] and not out["box_placed"]
    assert out["box_palm_midpoint_offset_max_m"] > DROP_GAP_M


def test_far_from_the_slot_at_the_end_is_not_placed_but_not_dropped():
    # The kinematic old meaning ("> 5 cm from the last goal" = dropped) is gone: this box never left the palms.
    out = box_outcome(*_run(end=GOAL + [0.2, 0, 0, 0, 0, 0, 0]), HOLD, GOAL)
    assert not out["box_dropped"] and not out["box_placed"]


def test_a_run_ended_before_the_grasp_never_held_nor_dropped_nor_placed():
    box, el, er, ph = _run(ph_end=1.0, end=np.array([0.2, 0, 0.8, 0, 0, 0, 1.0]))
    out = box_outcome(box, el, er, ph, HOLD, GOAL)
    assert out == {"box_held": False, "box_dropped": False, "box_placed": False,
                   "box_palm_midpoint_offset_max_m": None}


def test_a_run_ended_while_holding_is_not_placed():
    out = box_outcome(*_run(ph_end=5.0, end=None), HOLD, GOAL)
    assert out["box_held"] and not out["box_dropped"] and not out["box_placed"]
