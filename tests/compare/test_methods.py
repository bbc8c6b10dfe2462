import numpy as np
import pytest
from gmr import GMM

from drake_lfd.compare import METHOD_NAMES, Frame2D, make_method
from drake_lfd.compare.metrics import adaptation_metrics
from drake_lfd.compare.syn_tp_gmm import synthetic_demo
from drake_lfd.compare.tp_gmm import gmr_on_time
from drake_lfd.errors import DrakeLfdError

BASELINES = ("tp-gpr", "tp-gmm", "tp-promp", "syn-tp-gmm")
FAST = {"syn-tp-gmm": dict(n_candidates=2, n_eval=2), "tp-gmm": {}, "tp-gpr": {}, "tp-promp": {}}


def _fit(name, demo_pair):
    t, demo = demo_pair
    return make_method(name, seed=0, **FAST[name]).fit(t, demo)


def test_method_names_contract():
    assert METHOD_NAMES == ("ours", "tp-gpr", "tp-gmm", "tp-promp", "syn-tp-gmm")
    with pytest.raises(DrakeLfdError, match="unknown method"):
        make_method("dmp")


@pytest.mark.parametrize("name", BASELINES)
def test_identity_frames_reproduce_demo(name, arc_demo):
    t, demo = arc_demo
    m = _fit(name, arc_demo)
    start, goal = m.frames_
    xi, cov = m.adapt_with_cov(start, goal)
    assert xi.shape == demo.shape and cov.shape == (len(t), 2, 2)
    # Every model reproduces its one demonstration in its own frames; the
    # synthetic demonstrations of syn-tp-gmm pull it away from the real one.
    assert np.abs(xi - demo).max() < (0.2 if name == "syn-tp-gmm" else 0.03)
    assert np.all(np.linalg.eigvalsh(cov) > -1e-12)


@pytest.mark.parametrize("name", BASELINES)
def test_translating_both_frames_translates_output(name, arc_demo):
    m = _fit(name, arc_demo)
    start, goal = m.frames_
    shift = np.array([0.7, -0.4])
    base = m.adapt(start, goal)
    moved = m.adapt(start.moved(*shift, 0.0), goal.moved(*shift, 0.0))
    np.testing.assert_allclose(moved, base + shift, atol=1e-9)


@pytest.mark.parametrize("name", BASELINES)
def test_rotating_both_frames_about_origin_rotates_output(name, arc_demo):
    m = _fit(name, arc_demo)
    start, goal = m.frames_
    a = 0.6
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

    def turned(f):
        x, y = rot @ f.origin
        return Frame2D(x, y, f.theta + a)

    np.testing.assert_allclose(m.adapt(turned(start), turned(goal)), m.adapt(start, goal) @ rot.T, atol=1e-8)


def test_tp_gmm_vectorized_gmr_matches_gmr_package(arc_demo):
    m = _fit("tp-gmm", arc_demo)
    start, goal = m.frames_
    gmm = m.mixture_for(start.moved(0.1, 0.2, 0.3), goal)
    mean, cov = gmr_on_time(gmm, m.t_[::7])
    for i, ti in enumerate(m.t_[::7]):
        mvn = GMM(gmm.n_components, gmm.priors, gmm.means, gmm.covariances).condition([0], [ti]).to_mvn()
        np.testing.assert_allclose(mean[i], mvn.mean, atol=1e-10)
        np.testing.assert_allclose(cov[i], mvn.covariance, atol=1e-10)


def test_syn_tp_gmm_without_candidates_is_tp_gmm_and_cost_never_rises(arc_demo):
    t, demo = arc_demo
    plain = make_method("tp-gmm").fit(t, demo)
    syn0 = make_method("syn-tp-gmm", n_candidates=0, n_eval=2).fit(t, demo)
    start, goal = plain.frames_
    new = (start.moved(0.2, 0.1, 0.3), goal.moved(-0.1, 0.3, -0.2))
    np.testing.assert_allclose(syn0.adapt(*new), plain.adapt(*new), atol=1e-12)
    syn = make_method("syn-tp-gmm", n_candidates=4, n_eval=2).fit(t, demo)
    assert len(syn.costs_) == 5 and np.all(np.diff(syn.costs_) <= 0.0)
    assert len(syn.training_set_) == 1 + syn.n_accepted_


def test_synthetic_demo_meets_new_frames(arc_demo):
    t, demo = arc_demo
    m = _fit("tp-gmm", arc_demo)
    start, goal = m.frames_
    new = (start.moved(0.3, 0.1, 0.4), goal.moved(-0.2, 0.5, -0.6))
    syn = synthetic_demo(t, demo, (start, goal), new)
    metrics = adaptation_metrics(syn, *new)
    assert metrics["D"] < 1e-12
    assert metrics["cos_s"] > 0.99 and metrics["cos_g"] > 0.99


def test_tp_promp_frame_distance_prior_meets_moved_ends(arc_demo):
    m = _fit("tp-promp", arc_demo)
    start, goal = m.frames_
    new_start, new_goal = start.moved(0.2, -0.1, 0.3), goal.moved(-0.2, 0.2, -0.3)
    # Each frame dominates at its own end, so both moved origins are met closely.
    assert adaptation_metrics(m.adapt(new_start, new_goal), new_start, new_goal)["D"] < 0.02
    iso = make_method("tp-promp", weight_prior="isotropic").fit(m.t_, m.demo_)
    # With the isotropic prior the frames weigh equally: the result is their average.
    avg = 0.5 * (new_start.to_world(start.to_local(m.demo_)) + new_goal.to_world(goal.to_local(m.demo_)))
    assert np.abs(iso.adapt(new_start, new_goal) - avg).max() < 0.01


@pytest.mark.parametrize("name", BASELINES)
def test_bad_demos_rejected(name):
    t = np.linspace(0, 1, 50)
    with pytest.raises(DrakeLfdError, match="degenerate"):
        make_method(name).fit(t, np.ones((50, 2)))
    with pytest.raises(DrakeLfdError, match="k \\+ 1"):
        make_method(name).fit(t[:5], np.random.default_rng(0).normal(size=(5, 2)))
    with pytest.raises(DrakeLfdError, match="shape"):
        make_method(name).fit(t, np.zeros((50, 3)))
    with pytest.raises(DrakeLfdError, match="finite"):
        bad = np.column_stack([t, t])
        bad[3, 0] = np.nan
        make_method(name).fit(t, bad)
    with pytest.raises(DrakeLfdError, match="fit"):
        make_method(name).adapt(Frame2D(0, 0, 0), Frame2D(1, 0, 0))


@pytest.mark.parametrize("prior", ["frames", "additive"])
def test_ours_meets_moved_frames_exactly(arc_demo, prior):
    t, demo = arc_demo
    m = make_method("ours", seed=0, prior=prior).fit(t, demo)
    start, goal = m.frames_
    # Own frames: the demonstration comes back.
    assert np.abs(m.adapt(start, goal) - demo).max() < 0.01
    new_start, new_goal = start.moved(0.2, -0.1, 0.5), goal.moved(-0.3, 0.2, -0.6)
    xi, cov = m.adapt_with_cov(new_start, new_goal)
    metrics = adaptation_metrics(xi, new_start, new_goal, demo=demo, demo_frames=m.frames_)
    assert metrics["D"] < 1e-9
    # The end derivatives are the mean's, turned: the instantaneous heading is exact.
    h0 = m.primitive_.predict_derivative(t[:1])[0]
    turn = new_start.theta - start.theta
    rot = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    step = xi[1] - xi[0]
    assert step @ (rot @ h0) / (np.linalg.norm(step) * np.linalg.norm(h0)) > 0.999
    # Exact via-points: no variance left at the constrained ends; a valid covariance elsewhere.
    assert np.abs(cov[0]).max() < 1e-12 and np.abs(cov[-1]).max() < 1e-12
    assert np.linalg.eigvalsh(cov).min() > -1e-15


def test_ours_frames_keeps_the_shape_better_than_additive(arc_demo):
    t, demo = arc_demo
    frames = make_method("ours", prior="frames").fit(t, demo)
    additive = make_method("ours", prior="additive").fit(t, demo)
    start, goal = frames.frames_
    new = (start.moved(0.4, 0.3, 1.2), goal.moved(-0.5, 0.6, -1.2))
    err = {name: adaptation_metrics(m.adapt(*new), *new, demo=demo, demo_frames=m.frames_)
           for name, m in (("frames", frames), ("additive", additive))}
    assert err["frames"]["cos_s"] > 0.999 and err["frames"]["cos_g"] > 0.999
    assert err["frames"]["shape_err"] < err["additive"]["shape_err"]


@pytest.mark.parametrize("phase", ["progress", "path", "time"])
def test_ours_fused_adaptation_is_the_validating_one_bit_for_bit(arc_demo, phase):
    t, demo = arc_demo
    m = make_method("ours", frame_phase=phase).fit(t, demo)
    assert m.adapter_.frame_pair is not None
    start, goal = m.frames_
    for k in range(5):
        new = (start.moved(0.1 * k, -0.2, 0.3 * k - 0.5), goal.moved(-0.3, 0.05 * k, 1.0 - 0.4 * k))
        assert np.array_equal(m.adapt(*new), m.adapt_with_cov(*new)[0])


def test_ours_rejects_unknown_prior():
    with pytest.raises(DrakeLfdError, match="prior"):
        make_method("ours", prior="sideways")


def test_frame_blend_reference_is_the_demo_in_its_own_frames(arc_demo):
    t, demo = arc_demo
    m = make_method("frame-blend").fit(t, demo)
    start, goal = m.frames_
    np.testing.assert_allclose(m.adapt(start, goal), demo, atol=1e-12)
    new = (start.moved(0.2, 0.1, 0.4), goal.moved(-0.3, 0.2, -0.5))
    metrics = adaptation_metrics(m.adapt(*new), *new, demo=demo, demo_frames=m.frames_)
    assert metrics["D"] < 1e-12


def test_syn_tp_gmm_at_adaptation_leaves_the_fitted_model_alone(arc_demo):
    t, demo = arc_demo
    m = make_method("syn-tp-gmm-adapt", n_candidates=2, n_eval=1).fit(t, demo)
    plain = make_method("tp-gmm").fit(t, demo)
    start, goal = m.frames_
    new = (start.moved(0.2, 0.1, 0.3), goal.moved(-0.1, 0.3, -0.2))
    before = m.means_.copy()
    xi = m.adapt(*new)
    assert xi.shape == demo.shape and np.all(np.isfinite(xi))
    np.testing.assert_array_equal(m.means_, before)
    np.testing.assert_allclose(m.means_, plain.means_)
    with pytest.raises(DrakeLfdError, match="synthesize_at"):
        make_method("syn-tp-gmm", synthesize_at="never")
