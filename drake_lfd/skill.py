"""A dual-arm pick-and-place skill learned from one demonstration (math layer).

The demonstration is two tool-centre-point trajectories (leader and follower)
with phase labels (approach, grasp, lift, transport, place, release, retreat).
The skill holds a :class:`~drake_lfd.gp.PosePrimitive` per arm and the task's
structure read off the demonstration:

* the via-point times: the phase boundaries and the instants the carried
  object passed its carry keyframes (lifted, in front of the slot, above it,
  set down);
* the leader's grasp, pre-grasp and release poses *in the object frame*, so a
  new pick pose or goal slot turns into new leader via-poses by composition;
* ``T_obj``, the grasp-to-grasp transform, so the follower's via-poses while
  the object is held are the leader's composed with it (eq. 9), and while held
  the follower's command is exactly ``X_W1(t) * T_obj`` -- the closed chain.

Object poses are pose7 rows of the object's centre in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_lfd.coupling import couple, grasp_transform_from_demo, grasp_transform_from_size
from drake_lfd.demos import Demo
from drake_lfd.errors import DrakeLfdError
from drake_lfd.model_file import ModelFileError, prefixed, read_model, sub, take, write_model
from drake_lfd.poses import PosePrimitive
from drake_lfd.se3 import compose_pose7, quat_multiply, relative_pose7, slerp

#: names of the carry keyframes, in order, after the pick pose
CARRY_KEYS = ("lifted", "in_front", "above_slot", "slot")
#: phases in which both hands hold the object
HOLDING_PHASES = ("lift", "transport", "place")


@dataclass(frozen=True)
class ViaPlan:
    """Via-poses of both arms for one task instance.

    Attributes
    ----------
    times : ndarray (V,)
    names : tuple of str
    leader, follower : ndarray (V, 7)
    """

    times: np.ndarray
    names: tuple
    leader: np.ndarray
    follower: np.ndarray


class DualArmSkill:
    """Leader/follower pose primitives plus the task structure (see module doc).

    Build with :meth:`fit` (or :meth:`load`); a skill is not modified after
    that: :meth:`for_box_width` returns a new one.  The constructor takes the
    learned state, keyword by keyword (what :meth:`fit` measures and
    :meth:`load` reads).
    """

    #: the learned state besides the two primitives and demonstrations, as stored in a model file
    _ARRAYS = ("T_obj", "object_keyframes_demo", "carry_times", "X_O_leader", "X_O_leader_pre", "X_O_leader_rel",
               "X_O_follower_pre", "X_O_follower_rel")
    _SCALARS = ("t_pregrasp", "t_grasp", "t_release", "t_released", "grasp_position_spread", "grasp_rotation_spread")
    _plan_cache: dict | None = None

    def __init__(self, *, leader: PosePrimitive, follower: PosePrimitive, leader_demo: Demo, follower_demo: Demo,
                 object_keyframes_demo, T_obj, leader_side: str, t_pregrasp: float, t_grasp: float, t_release: float,
                 t_released: float, carry_times, X_O_leader, X_O_leader_pre, X_O_leader_rel, X_O_follower_pre,
                 X_O_follower_rel, grasp_position_spread: float = float("nan"),
                 grasp_rotation_spread: float = float("nan")):
        if leader_side not in ("left", "right"):
            raise DrakeLfdError(f"leader_side: expected 'left' or 'right', got {leader_side!r}")
        self.leader, self.follower = leader, follower
        self.leader_demo, self.follower_demo = leader_demo, follower_demo
        self.leader_side = leader_side
        self.follower_side = "right" if leader_side == "left" else "left"
        self.t = leader_demo.t
        self.t_start, self.t_end = float(self.t[0]), float(self.t[-1])
        self.object_keyframes_demo = np.asarray(object_keyframes_demo, float)
        self.T_obj = np.asarray(T_obj, float)
        self.carry_times = np.asarray(carry_times, float)
        self.t_pregrasp, self.t_grasp = float(t_pregrasp), float(t_grasp)
        self.t_release, self.t_released = float(t_release), float(t_released)
        self.X_O_leader = np.asarray(X_O_leader, float)
        self.X_O_leader_pre = np.asarray(X_O_leader_pre, float)
        self.X_O_leader_rel = np.asarray(X_O_leader_rel, float)
        self.X_O_follower_pre = np.asarray(X_O_follower_pre, float)
        self.X_O_follower_rel = np.asarray(X_O_follower_rel, float)
        self.grasp_position_spread = float(grasp_position_spread)
        self.grasp_rotation_spread = float(grasp_rotation_spread)
        self._plan_cache = {}

    def _state(self) -> dict:
        """The constructor's keyword arguments that rebuild this skill."""
        out = {k: getattr(self, k) for k in self._ARRAYS + self._SCALARS}
        out.update(leader=self.leader, follower=self.follower, leader_demo=self.leader_demo,
                   follower_demo=self.follower_demo, leader_side=self.leader_side)
        return out

    @classmethod
    def fit(cls, leader_demo: Demo, follower_demo: Demo, object_keyframes, *, seed: int = 0,
            T_obj=None, leader_side: str = "left", **fit_kwargs):
        """Learn the skill.

        Parameters
        ----------
        leader_demo, follower_demo : Demo
            Pose demonstrations (columns x..qw) on the same time stamps, with phases.
        object_keyframes : ndarray (5, 7)
            The object's pick pose and its carry keyframes in the demonstration
            (``("pick",) + CARRY_KEYS``).
        T_obj : ndarray (7,), optional
            Grasp-to-grasp transform; measured from the demonstration if None.
        leader_side : {"left", "right"}
        fit_kwargs
            Passed to :meth:`PosePrimitive.fit` for both arms.
        """
        for name, d in (("leader_demo", leader_demo), ("follower_demo", follower_demo)):
            if not d.is_pose:
                raise DrakeLfdError(f"{name}: expected pose columns x,y,z,qx,qy,qz,qw, got {d.columns}")
            if d.phases is None:
                raise DrakeLfdError(f"{name}: needs phase labels (approach, grasp, lift, ...)")
        if leader_demo.t.size != follower_demo.t.size or not np.allclose(leader_demo.t, follower_demo.t):
            raise DrakeLfdError("follower_demo: must share the leader's time stamps")
        keys = np.asarray(object_keyframes, float)
        if keys.shape != (1 + len(CARRY_KEYS), 7):
            raise DrakeLfdError(f"object_keyframes: expected shape ({1 + len(CARRY_KEYS)}, 7), got {keys.shape}")
        t = leader_demo.t
        L, F = leader_demo.values, follower_demo.values
        held = np.isin(leader_demo.phases, HOLDING_PHASES)
        spreads = {}
        if T_obj is None:
            T_obj, spreads["grasp_position_spread"], spreads["grasp_rotation_spread"] = \
                grasp_transform_from_demo(L, F, held)
        times = {"t_pregrasp": leader_demo.phase_span("approach")[1], "t_grasp": leader_demo.phase_span("lift")[0],
                 "t_release": leader_demo.phase_span("release")[0], "t_released": leader_demo.phase_span("retreat")[0]}
        pick, slot = keys[0], keys[-1]

        def at(tt):
            return int(np.argmin(np.abs(t - tt)))

        # Hand poses relative to the object, from the demonstration.
        offsets = {"X_O_leader": relative_pose7(pick, L[at(times["t_grasp"])]),
                   "X_O_leader_pre": relative_pose7(pick, L[at(times["t_pregrasp"])]),
                   "X_O_leader_rel": relative_pose7(slot, L[at(times["t_released"])]),
                   "X_O_follower_pre": relative_pose7(pick, F[at(times["t_pregrasp"])]),
                   "X_O_follower_rel": relative_pose7(slot, F[at(times["t_released"])])}
        # When the object passed each carry keyframe: the held sample nearest to it.
        hold_idx = np.flatnonzero(held)
        key_times = []
        last = hold_idx[0]
        for k in keys[1:]:
            want = compose_pose7(k, offsets["X_O_leader"])[:3]
            cand = hold_idx[hold_idx >= last]
            j = cand[np.argmin(np.linalg.norm(L[cand, :3] - want, axis=1))]
            key_times.append(float(t[j]))
            last = j
        carry_times = np.array(key_times)
        if np.any(np.diff(np.r_[times["t_grasp"], carry_times, times["t_release"]]) <= 0):
            raise DrakeLfdError(f"object_keyframes: carry keyframes were not passed in order during the hold "
                                f"(times {np.round(carry_times, 3)})")
        return cls(leader=PosePrimitive.fit(t, L, seed=seed, **fit_kwargs),
                   follower=PosePrimitive.fit(t, F, seed=seed, **fit_kwargs),
                   leader_demo=leader_demo, follower_demo=follower_demo, object_keyframes_demo=keys, T_obj=T_obj,
                   leader_side=leader_side, carry_times=carry_times, **times, **offsets, **spreads)

    # ---------------------------------------------------------- persistence
    def save(self, path, metadata: dict | None = None) -> Path:
        """Write the skill (both primitives, both demonstrations, the task structure) to a versioned ``.npz``.

        :meth:`load` of it plans and adapts bit-identically (see :mod:`drake_lfd.model_file`);
        ``metadata`` (name -> str) is stored beside it (:func:`~drake_lfd.model_file.read_metadata`).
        """
        arrays = {**prefixed("leader", self.leader._to_arrays()), **prefixed("follower", self.follower._to_arrays()),
                  **prefixed("leader_demo", _demo_arrays(self.leader_demo)),
                  **prefixed("follower_demo", _demo_arrays(self.follower_demo)),
                  "leader_side": np.array(self.leader_side)}
        arrays.update({k: np.asarray(getattr(self, k), float) for k in self._ARRAYS + self._SCALARS})
        return write_model(path, "DualArmSkill", arrays, metadata)

    @classmethod
    def load(cls, path) -> DualArmSkill:
        """Read a skill written by :meth:`save`.

        Raises :class:`~drake_lfd.model_file.ModelFileError` for a missing or
        corrupt file, another format version, or a file of another kind.
        """
        arrays = read_model(path, "DualArmSkill")
        kw = {k: take(arrays, path, k) for k in cls._ARRAYS}
        kw.update({k: float(take(arrays, path, k, ())) for k in cls._SCALARS})
        try:
            return cls(leader=PosePrimitive._from_arrays(sub(arrays, "leader"), path),
                       follower=PosePrimitive._from_arrays(sub(arrays, "follower"), path),
                       leader_demo=_demo_from_arrays(sub(arrays, "leader_demo"), path, "leader_demo"),
                       follower_demo=_demo_from_arrays(sub(arrays, "follower_demo"), path, "follower_demo"),
                       leader_side=str(take(arrays, path, "leader_side", ())), **kw)
        except ModelFileError:
            raise
        except (DrakeLfdError, ValueError) as e:
            raise ModelFileError(f"{path}: the stored skill is inconsistent ({e})") from e

    # ------------------------------------------------------------- variants
    def for_box_width(self, demo_width: float, width: float, press_depth: float, demo_press_depth=None,
                      clearance=None, demo_clearance=None) -> DualArmSkill:
        """The skill for a box of another width (or squeeze): grasp offsets and T_obj from the size, GPs unchanged.

        Each hand's offsets in the object frame (grasp, pre-grasp, release)
        move out along the box's y axis (left +y, right -y) by the change of
        ``width / 2 - press_depth``; the new skill's ``T_obj`` is
        :func:`~drake_lfd.coupling.grasp_transform_from_size` for the new width
        and press depth.  Nothing is refitted (the new skill shares the
        primitives); this skill is not modified.

        Parameters
        ----------
        demo_width, width : float
            The demonstration's box width and the new one, m.
        press_depth : float
            How far the palm targets lie inside the new box's faces, m.
        demo_press_depth : float, optional
            The demonstration's press depth (default: the same as ``press_depth``).
        clearance, demo_clearance : float, optional
            The gap between palm and face before the grasp and after the
            release, for the new box and in the demonstration: the pre-grasp and
            release poses move out by the width change plus the clearance
            change (default: no change of clearance).
        """
        for name, v in (("demo_width", demo_width), ("width", width), ("press_depth", press_depth)):
            if not np.isfinite(v) or v < 0:
                raise DrakeLfdError(f"{name}: expected a finite length >= 0 in m, got {v}")
        if not width > 2.0 * press_depth:
            raise DrakeLfdError(f"width: box width {width} m must exceed twice the press depth {press_depth} m")
        demo_press = press_depth if demo_press_depth is None else float(demo_press_depth)
        shift = (0.5 * float(width) - press_depth) - (0.5 * float(demo_width) - demo_press)
        extra = 0.0 if clearance is None or demo_clearance is None else float(clearance) - float(demo_clearance)
        state = self._state()
        for attr in ("X_O_leader", "X_O_leader_pre", "X_O_leader_rel", "X_O_follower_pre", "X_O_follower_rel"):
            side = self.leader_side if "leader" in attr else self.follower_side
            pose = np.array(state[attr], float)
            # Pre-grasp and release poses keep their clearance from the (moved) face: the same shift
            # (plus the change of clearance, if the new box asks for another).
            d = shift + (extra if attr != "X_O_leader" else 0.0)
            pose[1] += d if side == "left" else -d
            state[attr] = pose
        state["T_obj"] = grasp_transform_from_size(width, self.leader_side, press_depth)
        return DualArmSkill(**state)

    def with_leader(self, side: str) -> DualArmSkill:
        """The same skill with arm ``side`` ("left" or "right") leading: roles swapped, nothing refitted.

        The leader is the arm whose primitive takes the task's via-points;
        the other follows through the object (eq. 9 read the other way,
        ``X_W1 = X_W2 * T_obj^-1``).  The new skill's ``T_obj`` is this one's
        inverse, its leader's grasp in the object frame is this follower's
        (``X_O_leader * T_obj``), and the pre-grasp and release offsets trade
        places; both primitives are shared.  This skill is not modified.
        """
        if side not in ("left", "right"):
            raise DrakeLfdError(f"side: expected 'left' or 'right', got {side!r}")
        if side == self.leader_side:
            return self
        state = self._state()
        state.update(leader=self.follower, follower=self.leader, leader_demo=self.follower_demo,
                     follower_demo=self.leader_demo, leader_side=side,
                     T_obj=relative_pose7(self.T_obj, np.array([0, 0, 0, 0, 0, 0, 1.0])),
                     X_O_leader=compose_pose7(self.X_O_leader, self.T_obj),
                     X_O_leader_pre=self.X_O_follower_pre, X_O_leader_rel=self.X_O_follower_rel,
                     X_O_follower_pre=self.X_O_leader_pre, X_O_follower_rel=self.X_O_leader_rel)
        return DualArmSkill(**state)

    @property
    def held_via_mask(self) -> np.ndarray:
        """Which via-points (V,) are taken while both hands hold the object (grasp and carry keyframes)."""
        return np.array([n in ("grasp",) + CARRY_KEYS for n in self.via_names])

    def uncoupled_follower_via(self, object_keyframes, leader_start, follower_start, goal_yaw: float = 0.0,
                               T_obj=None) -> np.ndarray:
        """The follower's via-poses (V, 7) when it is adapted on its own, without the coupling (for comparison).

        Its held via-poses are its own grasp offset in the object frame
        (``X_O_leader * T_obj``) composed with the goal keyframes, the carry
        keyframes after the first turned ``goal_yaw`` (rad) about the vertical
        -- as an arm with its own, slightly wrong, goal estimate would see them.
        """
        keys = np.array(object_keyframes, float)
        if keys.shape != (1 + len(CARRY_KEYS), 7) or not np.all(np.isfinite(keys)):
            raise DrakeLfdError(f"object_keyframes: expected finite shape ({1 + len(CARRY_KEYS)}, 7), got {keys.shape}")
        if not np.isfinite(goal_yaw):
            raise DrakeLfdError(f"goal_yaw: expected a finite angle in rad, got {goal_yaw}")
        q_yaw = np.array([0.0, 0.0, np.sin(0.5 * goal_yaw), np.cos(0.5 * goal_yaw)])
        # Keyframes from the second carry keyframe on are in the slot's orientation: turn them.
        keys[2:, 3:] = quat_multiply(np.broadcast_to(q_yaw, keys[2:, 3:].shape), keys[2:, 3:])
        poses = self.plan(keys, leader_start, follower_start).follower.copy()
        X_O_follower = compose_pose7(self.X_O_leader, self.T_obj if T_obj is None else np.asarray(T_obj, float))
        poses[self.held_via_mask] = compose_pose7(keys, np.tile(X_O_follower, (len(keys), 1)))
        return poses

    def clear_plan_cache(self) -> None:
        """Forget the plans :meth:`plan` memoized (they depend on the skill's state only, so this is
        needed only to bound memory)."""
        self._plan_cache.clear()

    @property
    def hold_interval(self) -> tuple[float, float]:
        """(t_grasp, t_release): while held the follower is coupled to the leader."""
        return self.t_grasp, self.t_release

    @property
    def via_names(self) -> tuple:
        return ("start", "pregrasp", "grasp") + CARRY_KEYS + ("released", "end")

    @property
    def via_times(self) -> np.ndarray:
        return np.r_[self.t_start, self.t_pregrasp, self.t_grasp, self.carry_times, self.t_released, self.t_end]

    def plan(self, object_keyframes, leader_start, follower_start, leader_end=None, follower_end=None,
             release_opening: float = 1.0) -> ViaPlan:
        """Via-poses for a new pick pose and goal (object keyframes (5, 7)).

        The start poses are where the arms are; the end poses default to the
        demonstration's (a world-fixed rest pose).  ``release_opening`` in (0, 1]:
        how far the palms open at the released via-point, as a fraction of the
        demonstration's opening (:meth:`released_palms`; 1: as demonstrated).
        """
        keys = np.asarray(object_keyframes, float)
        if keys.shape != (1 + len(CARRY_KEYS), 7) or not np.all(np.isfinite(keys)):
            raise DrakeLfdError(f"object_keyframes: expected finite shape ({1 + len(CARRY_KEYS)}, 7), got {keys.shape}")
        if not 0.0 < release_opening <= 1.0:
            raise DrakeLfdError(f"release_opening: expected a fraction in (0, 1], got {release_opening!r}")
        # Several stages plan the same goal (leader via-points, then the coupling): plan it once.
        key = (keys.tobytes(), np.asarray(leader_start, float).tobytes(), np.asarray(follower_start, float).tobytes(),
               None if leader_end is None else np.asarray(leader_end, float).tobytes(),
               None if follower_end is None else np.asarray(follower_end, float).tobytes(), float(release_opening))
        if self._plan_cache is None:  # a shallow copy that dropped the cache (it must not share the original's)
            self._plan_cache = {}
        cache = self._plan_cache
        if key in cache:
            return cache[key]
        if len(cache) > 32:
            cache.clear()
        cache[key] = plan = self._plan(keys, leader_start, follower_start, leader_end, follower_end, release_opening)
        return plan

    def released_palms(self, release_opening: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """The leader's and the follower's palm poses (7,) in the object frame at the released via-point.

        1: the demonstration's.  A fraction f < 1 opens each palm f of the way from
        its grasp on the object (``X_O_leader``; the follower's through ``T_obj``) to
        the demonstrated released pose: positions along the line, orientations
        along the short arc -- the same direction off the object's faces, less far.
        """
        if release_opening == 1.0:
            return self.X_O_leader_rel, self.X_O_follower_rel
        f = float(release_opening)
        out = []
        for held, rel in ((self.X_O_leader, self.X_O_leader_rel),
                          (compose_pose7(self.X_O_leader, self.T_obj), self.X_O_follower_rel)):
            held, rel = np.asarray(held, float), np.asarray(rel, float)
            out.append(np.r_[held[:3] + f * (rel[:3] - held[:3]), slerp(held[3:], rel[3:], f)])
        return out[0], out[1]

    def _plan(self, keys, leader_start, follower_start, leader_end, follower_end, release_opening=1.0) -> ViaPlan:
        pick, slot = keys[0], keys[-1]
        X_O_leader_rel, X_O_follower_rel = self.released_palms(release_opening)
        le = self.leader_demo.values[-1] if leader_end is None else np.asarray(leader_end, float)
        fe = self.follower_demo.values[-1] if follower_end is None else np.asarray(follower_end, float)
        held_leader = compose_pose7(np.vstack([pick, keys[1:]]), np.tile(self.X_O_leader, (len(keys), 1)))
        leader = np.vstack([
            np.asarray(leader_start, float),
            compose_pose7(pick, self.X_O_leader_pre),
            held_leader,
            compose_pose7(slot, X_O_leader_rel),
            le,
        ])
        follower = np.vstack([
            np.asarray(follower_start, float),
            compose_pose7(pick, self.X_O_follower_pre),
            couple(held_leader, self.T_obj),  # eq. 9 at every held via-point
            compose_pose7(slot, X_O_follower_rel),
            fe,
        ])
        return ViaPlan(self.via_times, self.via_names, leader, follower)


def _demo_arrays(demo: Demo) -> dict:
    out = {"t": demo.t, "values": demo.values, "columns": np.array(demo.columns, dtype=str)}
    if demo.phases is not None:
        out["phases"] = np.asarray(demo.phases, dtype=str)
    return out


def _demo_from_arrays(arrays: dict, path, name: str) -> Demo:
    t = take(arrays, path, "t", (None,))
    return Demo(t, take(arrays, path, "values", (t.size, None)),
                tuple(str(c) for c in take(arrays, path, "columns", (None,))),
                arrays.get("phases"))
