"""DualArmSkill: fit on a synthetic dual-arm demonstration, plan, variants, persistence and the fit cache."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_lfd.abc_smc import ABCSettings
from drake_lfd.coupling import closed_chain_error, grasp_transform_from_size
from drake_lfd.demos import POSE_COLUMNS, Demo, save_demo
from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import GaussianMovementPrimitive, PosePrimitive
from drake_lfd.model_file import FORMAT_VERSION, ModelFileError, read_model, write_model
from drake_lfd.se3 import compose_pose7, relative_pose7, rotation_angle_between
from drake_lfd.skill import CARRY_KEYS, DualArmSkill
from drake_lfd.skill_cache import cache_key, fit_or_load

#: a quick search: these tests check the skill's structure and persistence, not the search
FAST = {"abc": ABCSettings(n_particles=12, n_generations=2, n_score_max=60)}
PHASES = (("approach", 1.0), ("grasp", 1.3), ("lift", 1.9), ("transport", 3.0), ("place", 3.5),
          ("release", 3.8), ("retreat", 4.5001))
#: object pick pose and carry keyframes (lifted, in front, above the slot, on the slot)
KEYS = np.array([[0.60, 0.00, 0.20, 0, 0, 0, 1.0],
                 [0.60, 0.00, 0.35, 0, 0, 0, 1.0],
                 [0.50, 0.30, 0.35, *Rotation.from_euler("z", 10, degrees=True).as_quat()],
                 [0.40, 0.50, 0.40, *Rotation.from_euler("z", 30, degrees=True).as_quat()],
                 [0.40, 0.50, 0.30, *Rotation.from_euler("z", 30, degrees=True).as_quat()]])
KEY_TIMES = np.array([1.3, 1.9, 2.5, 3.1, 3.5])
WIDTH = 0.20


def _object_path(t):
    """The object's pose (N, 7): at the pick until grasped, through the keyframes while held, then on the slot."""
    s = np.clip(np.interp(t, KEY_TIMES, np.arange(5.0)), 0, 4)
    k = np.minimum(np.floor(s).astype(int), 3)
    f = (s - k)[:, None]
    f = f * f * (3 - 2 * f)  # smooth between keyframes
    pos = (1 - f) * KEYS[k, :3] + f * KEYS[k + 1, :3]
    yaw = (1 - f[:, 0]) * Rotation.from_quat(KEYS[k, 3:]).as_euler("xyz")[:, 2] + \
        f[:, 0] * Rotation.from_quat(KEYS[k + 1, 3:]).as_euler("xyz")[:, 2]
    return np.concatenate([pos, Rotation.from_euler("z", yaw[:, None]).as_quat()], axis=1)


def synthetic_dual_arm_demo(n=120):
    t = np.linspace(0.0, 4.5, n)
    phases = np.array([next(p for p, end in PHASES if tt < end) for tt in t])
    obj = _object_path(t)
    # Palms across the box's width, facing each other; 6 cm of clearance away from the grasp, none while held.
    X_OL = compose_pose7(relative_pose7(np.r_[0, 0, 0, 0, 0, 0, 1.0], np.r_[0, 0.096, 0, 0, 0, 0, 1.0]),
                         np.r_[np.zeros(3), Rotation.from_euler("x", 90, degrees=True).as_quat()])
    T_obj = grasp_transform_from_size(WIDTH, "left")
    X_OF = compose_pose7(X_OL, T_obj)
    away = np.clip(1.0 - t / 1.0, 0, None) + np.clip((t - 3.8) / 0.7, 0, None)
    offset = np.zeros((n, 7))
    offset[:, 6] = 1.0
    offset[:, 2] = 0.06 * away  # along the palm normal (z of the palm frame): away from the face
    L = compose_pose7(compose_pose7(obj, np.tile(X_OL, (n, 1))), -offset * [1, 1, 1, 0, 0, 0, -1])
    F = compose_pose7(compose_pose7(obj, np.tile(X_OF, (n, 1))), -offset * [1, 1, 1, 0, 0, 0, -1])
    return Demo(t, L, POSE_COLUMNS, phases), Demo(t, F, POSE_COLUMNS, phases), T_obj


@pytest.fixture(scope="module")
def demo():
    return synthetic_dual_arm_demo()


@pytest.fixture(scope="module")
def skill(demo):
    left, right, _ = demo
    return DualArmSkill.fit(left, right, KEYS, seed=0, **FAST)


@pytest.fixture(scope="module")
def s_primitive():
    t = np.linspace(0.0, 2.0, 120)
    y = np.stack([np.sin(2 * t), 0.5 * np.cos(3 * t) + t], axis=1)
    return t, y, GaussianMovementPrimitive.fit(t, y, seed=0, **FAST)


@pytest.fixture(scope="module")
def pose_primitive(demo):
    left = demo[0]
    return left.t, left.values, PosePrimitive.fit(left.t, left.values, seed=0, **FAST)


def _starts(skill):
    return skill.leader_demo.values[0], skill.follower_demo.values[0]


def test_fit_reads_the_task_structure(skill, demo):
    _, _, T_obj = demo
    # T_obj measured from the demonstration is the one it was built with.
    assert np.linalg.norm(skill.T_obj[:3] - T_obj[:3]) < 1e-9
    assert rotation_angle_between(skill.T_obj[3:], T_obj[3:]) < 1e-9
    assert skill.grasp_position_spread < 1e-9
    assert skill.t_grasp == pytest.approx(1.3, abs=0.05) and skill.t_release == pytest.approx(3.5, abs=0.05)
    assert np.all(np.diff(skill.via_times) > 0)
    assert skill.held_via_mask.tolist() == [n in ("grasp",) + CARRY_KEYS for n in skill.via_names]


def test_plan_for_a_moved_goal_keeps_the_follower_on_the_chain(skill):
    keys = KEYS.copy()
    keys[1:, :3] += [0.05, -0.1, 0.02]
    plan = skill.plan(keys, *_starts(skill))
    held = skill.held_via_mask
    pos, rot = closed_chain_error(plan.leader[held], plan.follower[held], skill.T_obj)
    assert pos.max() < 1e-12 and rot.max() < 1e-7
    # The leader's held via-poses are the goal keyframes composed with its grasp offset.
    want = compose_pose7(keys, np.tile(skill.X_O_leader, (len(keys), 1)))
    assert np.allclose(plan.leader[held], want, atol=1e-12)
    assert skill.plan(keys, *_starts(skill)) is plan  # memoized


def test_for_box_width_moves_the_offsets_and_sets_T_obj_from_the_size(skill):
    wide = skill.for_box_width(WIDTH, 0.26, 0.004)
    assert wide is not skill and wide.leader is skill.leader and wide.follower is skill.follower
    assert wide.X_O_leader[1] - skill.X_O_leader[1] == pytest.approx(0.03, abs=1e-12)
    assert wide.X_O_follower_pre[1] - skill.X_O_follower_pre[1] == pytest.approx(-0.03, abs=1e-12)
    assert np.linalg.norm(wide.T_obj[:3]) == pytest.approx(0.26 - 0.008, abs=1e-12)
    assert np.array_equal(wide.T_obj, grasp_transform_from_size(0.26, "left", 0.004))
    # The original is untouched and plans of the old size are not reused.
    assert np.linalg.norm(skill.T_obj[:3]) == pytest.approx(WIDTH - 0.008, abs=1e-9)
    p_old, p_new = skill.plan(KEYS, *_starts(skill)), wide.plan(KEYS, *_starts(skill))
    held = skill.held_via_mask
    gap = np.linalg.norm(p_new.follower[held, :3] - p_new.leader[held, :3], axis=1)
    assert np.allclose(gap, 0.26 - 0.008, atol=1e-9) and p_old is not p_new
    # Clearance: pre-grasp moves by the width change plus the clearance change, the grasp by the width only.
    wider_gap = skill.for_box_width(WIDTH, 0.26, 0.004, clearance=0.05, demo_clearance=0.03)
    assert wider_gap.X_O_leader_pre[1] - skill.X_O_leader_pre[1] == pytest.approx(0.05, abs=1e-12)
    assert wider_gap.X_O_leader[1] - skill.X_O_leader[1] == pytest.approx(0.03, abs=1e-12)
    with pytest.raises(DrakeLfdError, match="press depth"):
        skill.for_box_width(WIDTH, 0.006, 0.004)


def test_uncoupled_follower_via_uses_its_own_goal(skill):
    held = skill.held_via_mask
    starts = _starts(skill)
    own = skill.uncoupled_follower_via(KEYS, *starts)
    coupled = skill.plan(KEYS, *starts).follower
    # With no yaw error it agrees with the coupled plan (the goal is the same object pose).
    assert np.allclose(own[held, :3], coupled[held, :3], atol=1e-9)
    turned = skill.uncoupled_follower_via(KEYS, *starts, goal_yaw=np.deg2rad(10.0))
    # The first two keyframes (pick, lifted) are not turned; the later ones are, by 10 deg about z.
    assert np.allclose(turned[held][:2], own[held][:2], atol=1e-12)
    ang = rotation_angle_between(turned[held][2:, 3:], own[held][2:, 3:])
    assert np.allclose(ang, np.deg2rad(10.0), atol=1e-9)
    # Start, pre-grasp and end do not depend on the goal; the release pose follows the turned slot.
    same = np.isin(skill.via_names, ("start", "pregrasp", "end"))
    assert np.array_equal(turned[same], own[same])
    rel = skill.via_names.index("released")
    assert rotation_angle_between(turned[rel, 3:], own[rel, 3:]) == pytest.approx(np.deg2rad(10.0), abs=1e-9)


# ------------------------------------------------------------------ persistence
def _assert_primitives_identical(a: GaussianMovementPrimitive, b: GaussianMovementPrimitive, tq):
    for x, y in zip(a.predict(tq), b.predict(tq)):
        assert np.array_equal(x, y)
    assert np.array_equal(a.predict_derivative(tq), b.predict_derivative(tq))


def test_gmp_round_trip_is_bit_identical(s_primitive, tmp_path):
    t, y, mp = s_primitive
    path = mp.save(tmp_path / "s.npz")
    back = GaussianMovementPrimitive.load(path)
    tq = np.linspace(t[0], t[-1], 77)
    _assert_primitives_identical(mp, back, tq)
    vt = np.array([t[0], 0.7, t[-1]])
    vals = y[[0, 60, -1]] + 0.1
    assert np.array_equal(mp.adapter(tq, vt).condition(vals), back.adapter(tq, vt).condition(vals))
    assert back.kernel == mp.kernel and np.array_equal(back.hyperparameters.length_scale, mp.hyperparameters.length_scale)


def test_pose_primitive_round_trip_is_bit_identical(pose_primitive, tmp_path):
    t, p, pp = pose_primitive
    back = PosePrimitive.load(pp.save(tmp_path / "pose.npz"))
    tq = np.linspace(t[0], t[-1], 50)
    for x, y in zip(pp.predict(tq), back.predict(tq)):
        assert np.array_equal(x, y)
    vt = np.array([0.0, 1.5, 4.5])
    via = p[[0, 40, -1]].copy()
    via[:, :3] += 0.03
    assert np.array_equal(pp.adapter(tq, vt).condition(via), back.adapter(tq, vt).condition(via))


def test_skill_round_trip_is_bit_identical(skill, tmp_path):
    back = DualArmSkill.load(skill.save(tmp_path / "skill.npz"))
    keys = KEYS.copy()
    keys[1:, :3] += 0.04
    a, b = skill.plan(keys, *_starts(skill)), back.plan(keys, *_starts(skill))
    assert np.array_equal(a.leader, b.leader) and np.array_equal(a.follower, b.follower)
    assert np.array_equal(a.times, b.times) and a.names == b.names
    tq = np.linspace(skill.t_start, skill.t_end, 90)
    for arm in ("leader", "follower"):
        pa, pb = getattr(skill, arm), getattr(back, arm)
        va = getattr(a, arm)
        assert np.array_equal(pa.adapter(tq, a.times).condition(va), pb.adapter(tq, b.times).condition(va))
    assert np.array_equal(skill.leader_demo.phases, back.leader_demo.phases)
    assert back.leader_side == skill.leader_side and back.t_grasp == skill.t_grasp
    for k in DualArmSkill._ARRAYS:
        assert np.array_equal(getattr(skill, k), getattr(back, k))


def test_save_is_atomic_and_leaves_no_temporary_file(skill, tmp_path):
    path = tmp_path / "skill.npz"
    skill.save(path)
    skill.save(path)  # overwriting
    assert sorted(p.name for p in tmp_path.iterdir()) == ["skill.npz"]


def test_corrupt_file_is_a_model_file_error_naming_the_path(pose_primitive, tmp_path):
    _, _, pp = pose_primitive
    path = pp.save(tmp_path / "pose.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="pose.npz.*not a readable model file"):
        PosePrimitive.load(path)
    path.write_bytes(b"not a zip at all")
    with pytest.raises(ModelFileError, match="pose.npz"):
        PosePrimitive.load(path)
    with pytest.raises(ModelFileError, match="no such model file"):
        PosePrimitive.load(tmp_path / "missing.npz")


def test_other_format_version_is_refused(pose_primitive, tmp_path):
    _, _, pp = pose_primitive
    path = pp.save(tmp_path / "pose.npz")
    arrays = dict(read_model(path, "PosePrimitive"))
    arrays["format_version"] = np.array(FORMAT_VERSION + 1)
    np.savez(path, **arrays)
    with pytest.raises(ModelFileError, match=f"format version {FORMAT_VERSION + 1}.*reads version {FORMAT_VERSION}"):
        PosePrimitive.load(path)


def test_wrong_kind_is_refused(pose_primitive, s_primitive, tmp_path):
    _, _, pp = pose_primitive
    path = pp.save(tmp_path / "pose.npz")
    with pytest.raises(ModelFileError, match="holds a PosePrimitive, expected a DualArmSkill"):
        DualArmSkill.load(path)
    g = s_primitive[2].save(tmp_path / "gmp.npz")
    with pytest.raises(ModelFileError, match="holds a GaussianMovementPrimitive, expected a PosePrimitive"):
        PosePrimitive.load(g)
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    with pytest.raises(ModelFileError, match="not a drake-lfd model file"):
        PosePrimitive.load(tmp_path / "foreign.npz")


def test_missing_or_ill_shaped_arrays_are_refused(pose_primitive, tmp_path):
    _, _, pp = pose_primitive
    path = pp.save(tmp_path / "pose.npz")
    arrays = {k: v for k, v in read_model(path, "PosePrimitive").items() if k not in ("format", "format_version", "kind")}
    del arrays["gmp/sigma"]
    write_model(path, "PosePrimitive", arrays)
    with pytest.raises(ModelFileError, match="lacks the array 'sigma'"):
        PosePrimitive.load(path)
    arrays = {k: v for k, v in read_model(pp.save(path), "PosePrimitive").items()
              if k not in ("format", "format_version", "kind")}
    arrays["q_ref"] = np.zeros(3)
    write_model(path, "PosePrimitive", arrays)
    with pytest.raises(ModelFileError, match="'q_ref' has shape"):
        PosePrimitive.load(path)


def test_no_pickle_is_needed_or_accepted(skill, tmp_path):
    path = skill.save(tmp_path / "skill.npz")
    with np.load(path, allow_pickle=False) as npz:
        assert all(npz[k].dtype != object for k in npz.files)
    with pytest.raises(DrakeLfdError, match="object array"):
        write_model(tmp_path / "x.npz", "DualArmSkill", {"bad": np.array([{}], dtype=object)})


# ------------------------------------------------------------------ the fit cache
@pytest.fixture()
def demo_files(demo, tmp_path):
    left, right, _ = demo
    save_demo(tmp_path / "left.csv", left)
    save_demo(tmp_path / "right.csv", right)
    return [tmp_path / "left.csv", tmp_path / "right.csv"]


def test_fit_or_load_fits_once_then_loads(skill, demo_files, tmp_path):
    calls = []

    def fit():
        calls.append(1)
        return skill

    cache = tmp_path / "cache"
    s1, loaded1, why1 = fit_or_load(cache, demo_files, {"seed": 0}, fit)
    assert not loaded1 and s1 is skill and why1.startswith("fitted") and "no cached skill" in why1
    s2, loaded2, why2 = fit_or_load(cache, demo_files, {"seed": 0}, fit)
    assert loaded2 and why2.startswith("loaded cached skill") and len(calls) == 1
    keys = KEYS.copy()
    keys[1:, :3] += 0.02
    assert np.array_equal(s2.plan(keys, *_starts(skill)).follower, skill.plan(keys, *_starts(skill)).follower)
    # --refit fits again; other settings or other demo bytes are another cache entry.
    _, loaded3, why3 = fit_or_load(cache, demo_files, {"seed": 0}, fit, refit=True)
    assert not loaded3 and "refit" in why3 and len(calls) == 2
    _, loaded4, _ = fit_or_load(cache, demo_files, {"seed": 1}, fit)
    assert not loaded4 and len(calls) == 3
    demo_files[0].write_bytes(demo_files[0].read_bytes() + b"\n")  # one byte more
    _, loaded5, _ = fit_or_load(cache, demo_files, {"seed": 0}, fit)
    assert not loaded5 and len(calls) == 4


def test_fit_or_load_refits_a_corrupt_or_foreign_cache_file_with_a_message(skill, demo_files, tmp_path):
    cache = tmp_path / "cache"
    _, _, why = fit_or_load(cache, demo_files, {"seed": 0}, lambda: skill)
    (path,) = list(cache.iterdir())
    path.write_bytes(b"garbage")
    s, loaded, why = fit_or_load(cache, demo_files, {"seed": 0}, lambda: skill)
    assert not loaded and "cached skill unusable" in why and str(path) in why
    assert DualArmSkill.load(path).t_grasp == skill.t_grasp  # rewritten
    # A valid skill file under this key but fitted on other demonstrations (its stored key differs).
    skill.save(path, metadata={"cache_key": "0" * 64})
    _, loaded, why = fit_or_load(cache, demo_files, {"seed": 0}, lambda: skill)
    assert not loaded and "other demonstrations or settings" in why


def test_cache_key_depends_on_bytes_order_and_settings(demo_files):
    k = cache_key(demo_files, {"seed": 0})
    assert k == cache_key(demo_files, {"seed": 0}) and len(k) == 64
    assert k != cache_key(demo_files[::-1], {"seed": 0})
    assert k != cache_key(demo_files, {"seed": 0, "kernel": "se"})
    with pytest.raises(DrakeLfdError, match="demo_files"):
        cache_key([demo_files[0].parent / "nope.csv"], {})
    with pytest.raises(DrakeLfdError, match="JSON"):
        cache_key(demo_files, {"f": object()})
