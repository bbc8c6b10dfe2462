"""Hand observations: invalid hands never carry NaN, and the report says when a run cannot be driven."""

import copy

import numpy as np

from drake_lfd.perception.observation import IDENTITY_POSE7, HandObservation, TrackingReport


def test_invalid_observation_holds_identity_poses_and_reasons():
    obs = HandObservation.invalid(1.5, frame=7, reason="occluded")
    assert obs.time == 1.5 and obs.frame == 7
    assert np.array_equal(obs.poses, np.tile(IDENTITY_POSE7, (2, 1)))
    assert np.all(np.isfinite(obs.poses))
    assert not obs.valid.any() and not obs.both_valid
    assert obs.reason == ("occluded", "occluded")


def test_deepcopy_shares_the_immutable_observation():
    obs = HandObservation(0.0, np.tile(IDENTITY_POSE7, (2, 1)), np.array([True, True]))
    assert copy.deepcopy(obs) is obs
    assert obs.both_valid


def test_report_counts_and_stops():
    rep = TrackingReport()
    seen = HandObservation(0.0, np.tile(IDENTITY_POSE7, (2, 1)), np.array([True, False]))
    rep.add(seen)
    rep.add(HandObservation.invalid(0.1))
    assert (rep.frames, rep.valid_left, rep.valid_right, rep.valid_both) == (2, 1, 0, 0)
    assert not rep.finish("video").stopped

    empty = TrackingReport().finish("video")
    assert empty.stopped and "no frames" in empty.stop_reason

    blind = TrackingReport()
    for k in range(3):
        blind.add(HandObservation.invalid(0.1 * k))
    blind.finish("keypoints")
    assert blind.stopped and "no hand detected in any of 3 frames" in blind.stop_reason
