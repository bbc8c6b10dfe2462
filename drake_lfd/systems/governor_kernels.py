"""The two arms' forward kinematics and tool-centre Jacobians as compiled kernels (numba), for the speed governor.

The governor evaluates each arm's Jacobian along its predicted joint path
and the tool-centre points for its lag check every few ticks.  Through
pydrake each of those is a handful of Python calls; inside the running
diagram (its other systems evict the caches between two ticks) a pair of
Jacobians costs ~26 us and a pair of tool-centre positions ~24 us, against
4-8 us in a warm loop.  The arms are serial chains of six revolute joints, so
the same numbers come from a few products of fixed transforms and joint
rotations, compiled once: :class:`ArmChains` reads the chains off the
control plant (every fixed transform from Drake itself) and
:func:`chain_jacobians` / :func:`chain_positions` evaluate them, agreeing
with Drake's ``CalcJacobianSpatialVelocity`` and ``CalcPoseInWorld`` to
rounding (``tests/systems/test_arm_kernels.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import ARM_SIDES, arm_joint_names, tcp_frame_name


class ArmChains:
    """Both arms' kinematic chains (as ARM_SIDES), read off a control plant.

    ``R0 (2, 3, 3), p0 (2, 3)``: the pose in the world of the first joint's
    frame on its parent (everything upstream is welded); ``axes (2, 6, 3)``: each
    joint's axis in its frame; ``Rc (2, 6, 3, 3), pc (2, 6, 3)``: from joint i's
    frame on its child to joint i+1's frame on its parent (i = 5: to the tool
    centre).  ``q_cols (2, 6)``: each joint's position index in the plant.
    """

    def __init__(self, plant, instance):
        ctx = plant.CreateDefaultContext()
        self.R0, self.p0 = np.zeros((2, 3, 3)), np.zeros((2, 3))
        self.axes, self.Rc, self.pc = np.zeros((2, 6, 3)), np.zeros((2, 6, 3, 3)), np.zeros((2, 6, 3))
        self.q_cols = np.zeros((2, 6), np.int64)
        for a, side in enumerate(ARM_SIDES):
            joints = [plant.GetJointByName(n, instance) for n in arm_joint_names(side)]
            if len(joints) != 6:
                raise DrakeLfdError(f"plant: expected six joints on the {side} arm, got {len(joints)}")
            for i, j in enumerate(joints):
                if type(j).__name__ != "RevoluteJoint":
                    raise DrakeLfdError(f"plant: {j.name()} is a {type(j).__name__}, the kernels need revolute joints")
                if i and j.parent_body().index() != joints[i - 1].child_body().index():
                    raise DrakeLfdError(f"plant: {j.name()} does not follow {joints[i - 1].name()} (not a serial chain)")
                self.q_cols[a, i] = j.position_start()
                self.axes[a, i] = np.asarray(j.revolute_axis(), float)
            X0 = joints[0].frame_on_parent().CalcPoseInWorld(ctx)
            self.R0[a], self.p0[a] = X0.rotation().matrix(), X0.translation()
            tcp = plant.GetFrameByName(tcp_frame_name(side), instance)
            for i, j in enumerate(joints):
                # joint i's child-side frame M_i to the next joint's parent-side frame (or the tool centre): fixed
                nxt = joints[i + 1].frame_on_parent() if i < 5 else tcp
                X = nxt.CalcPose(ctx, j.frame_on_child())
                self.Rc[a, i], self.pc[a, i] = X.rotation().matrix(), X.translation()


@njit(cache=True)
def _axis_rotation(axis, angle, out):
    """Rodrigues: the rotation matrix of ``angle`` about the unit ``axis``, into ``out`` (3, 3)."""
    x, y, z = axis[0], axis[1], axis[2]
    c, s = np.cos(angle), np.sin(angle)
    t = 1.0 - c
    out[0, 0], out[0, 1], out[0, 2] = c + x * x * t, x * y * t - z * s, x * z * t + y * s
    out[1, 0], out[1, 1], out[1, 2] = y * x * t + z * s, c + y * y * t, y * z * t - x * s
    out[2, 0], out[2, 1], out[2, 2] = z * x * t - y * s, z * y * t + x * s, c + z * z * t


@njit(cache=True)
def _walk(R0, p0, axes, Rc, pc, q, q_cols, a, Rs, ps):
    """Arm ``a``'s joint frames along its chain at the plant positions ``q``: joint i's world rotation and origin
    into Rs[i], ps[i] (i = 0..5), the tool centre's into Rs[6], ps[6].  Explicit 3x3 loops: numba's ``@``
    goes through BLAS, whose call costs more than a 3x3 product."""
    Rj = np.empty((3, 3))
    T = np.empty((3, 3))
    for r in range(3):
        ps[0, r] = p0[a, r]
        for c in range(3):
            Rs[0, r, c] = R0[a, r, c]
    for i in range(6):
        _axis_rotation(axes[a, i], q[q_cols[a, i]], Rj)
        R = Rs[i]
        for r in range(3):  # T = R Rj
            for c in range(3):
                T[r, c] = R[r, 0] * Rj[0, c] + R[r, 1] * Rj[1, c] + R[r, 2] * Rj[2, c]
        C, d = Rc[a, i], pc[a, i]
        for r in range(3):  # the next frame: origin p + T d, rotation T C
            ps[i + 1, r] = ps[i, r] + T[r, 0] * d[0] + T[r, 1] * d[1] + T[r, 2] * d[2]
            for c in range(3):
                Rs[i + 1, r, c] = T[r, 0] * C[0, c] + T[r, 1] * C[1, c] + T[r, 2] * C[2, c]


@njit(cache=True)
def chain_positions(R0, p0, axes, Rc, pc, q, q_cols, out):
    """Both tool-centre positions (2, 3) at the plant positions ``q``, into ``out``."""
    Rs, ps = np.empty((7, 3, 3)), np.empty((7, 3))
    for a in range(2):
        _walk(R0, p0, axes, Rc, pc, q, q_cols, a, Rs, ps)
        out[a] = ps[6]


@njit(cache=True)
def chain_jacobians(R0, p0, axes, Rc, pc, q, q_cols, J):
    """Both arms' tool-centre Jacobians (2, 6, 6) at ``q``: rows [w; v] of the tool centre's spatial velocity in
    the world per joint rate, as Drake's ``CalcJacobianSpatialVelocity(kV, tcp, 0, world, world)``'s columns."""
    Rs, ps = np.empty((7, 3, 3)), np.empty((7, 3))
    for a in range(2):
        _walk(R0, p0, axes, Rc, pc, q, q_cols, a, Rs, ps)
        pt = ps[6]
        for i in range(6):
            # joint i's axis in the world: its frame's rotation (before the joint's own turn, which keeps it)
            R, u = Rs[i], axes[a, i]
            w0 = R[0, 0] * u[0] + R[0, 1] * u[1] + R[0, 2] * u[2]
            w1 = R[1, 0] * u[0] + R[1, 1] * u[1] + R[1, 2] * u[2]
            w2 = R[2, 0] * u[0] + R[2, 1] * u[1] + R[2, 2] * u[2]
            r0, r1, r2 = pt[0] - ps[i, 0], pt[1] - ps[i, 1], pt[2] - ps[i, 2]
            J[a, 0, i], J[a, 1, i], J[a, 2, i] = w0, w1, w2
            J[a, 3, i] = w1 * r2 - w2 * r1
            J[a, 4, i] = w2 * r0 - w0 * r2
            J[a, 5, i] = w0 * r1 - w1 * r0


@njit(cache=True)
def _solve_spd_into(A, B, nb, X):
    """X[:, :nb] = A^-1 B[:, :nb] for a symmetric positive definite A (6, 6) (a damped J J^T): Cholesky, in place
    on a copy, no pivoting needed."""
    n = 6
    L = np.zeros((6, 6))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    for c in range(nb):
        y = np.empty(6)
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s -= L[i, k] * y[k]
            y[i] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = y[i]
            for k in range(i + 1, n):
                s -= L[k, i] * X[k, c]
            X[i, c] = s / L[i, i]


@njit(cache=True)
def advance_blocks(R0, p0, axes, Rc, pc, q_cols, full, Vs, worst, k0, k1, every, period, damping, vmax):
    """The governor's Jacobian blocks of ticks k0..k1 (see ``SpeedGovernor._advance``): per block, both arms'
    Jacobians at ``full``, the damped least-squares joint rates of each tick's twists (Vs (2, 6, >= k1)),
    ``full`` carried on by them; each tick's largest |rate| / limit (vmax (2, 6)) maxed into ``worst``."""
    J = np.empty((2, 6, 6))
    A = np.empty((6, 6))
    X = np.empty((6, every))
    step = np.empty((2, 6))
    for b0 in range(k0, k1, every):
        b1 = min(b0 + every, k1)
        nb = b1 - b0
        chain_jacobians(R0, p0, axes, Rc, pc, full, q_cols, J)
        for a in range(2):
            Ja = J[a]
            for r in range(6):
                for c in range(6):
                    s = 0.0
                    for k in range(6):
                        s += Ja[r, k] * Ja[c, k]
                    A[r, c] = s
                A[r, r] += damping
            _solve_spd_into(A, Vs[a, :, b0:b1], nb, X)
            for i in range(6):
                step[a, i] = 0.0
            for k in range(nb):
                m = 0.0
                for i in range(6):
                    dq = 0.0
                    for r in range(6):
                        dq += Ja[r, i] * X[r, k]
                    step[a, i] += dq
                    v = abs(dq) / vmax[a, i]
                    if v > m:
                        m = v
                if m > worst[b0 + k]:
                    worst[b0 + k] = m
        for a in range(2):
            for i in range(6):
                full[q_cols[a, i]] += step[a, i] * period


# ----------------------------------------------------------------------------------------------------------------
# The governor's tick.  Python's own semantics are kept where they decide a number: ``max(a, b)`` keeps ``a``
# unless ``b > a`` and ``min(a, b)`` unless ``b < a`` (the builtins' first-of-equals), ``bisect_right``'s index,
# each expression's operation order as ``governor.py`` and ``trajectory.py`` write it (numba compiles IEEE double
# arithmetic without contraction, so the same order gives the same bits).

@njit(cache=True, inline="always")
def _pmax(a, b):
    return b if b > a else a


@njit(cache=True, inline="always")
def _pmin(a, b):
    return b if b < a else a


@njit(cache=True)
def _bisect_right(xp, n, x):
    """``bisect.bisect_right(xp[:n], x)``."""
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        if x < xp[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit(cache=True)
def interp_right0(x, xp, fp, n):
    """``governor._interp_floats(x, xp[:n], fp[:n])``: ``np.interp(x, xp, fp, right=0.0)`` for one x."""
    if x != x:
        return x
    if x > xp[n - 1]:
        return 0.0
    if x < xp[0]:
        return fp[0]
    j = _bisect_right(xp, n, x) - 1
    if j == n - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    value = slope * (x - xp[j]) + fp[j]
    if value != value:
        value = slope * (x - xp[j + 1]) + fp[j + 1]
        if value != value and fp[j] == fp[j + 1]:
            value = fp[j]
    return value


@njit(cache=True)
def lerp_pose(t, P, time, out):
    """``PoseTrajectory._lerp_floats(time)`` into ``out`` (7,); returns False where it would hand the sign of a
    right-angle segment to ``at()`` (never on a trajectory's grid; the caller then takes the Python path)."""
    m = t.shape[0]
    time = _pmin(_pmax(time, t[0]), t[m - 1])
    k = _pmin(_pmax(_bisect_right(t, m, time) - 1, 0), m - 2)
    s = (time - t[k]) / (t[k + 1] - t[k])
    s = _pmin(_pmax(s, 0.0), 1.0)
    u = 1.0 - s
    a, b = P[k], P[k + 1]
    dot = a[3] * b[3] + a[4] * b[4] + a[5] * b[5] + a[6] * b[6]
    if abs(dot) < 1e-6:
        return False
    if dot < 0:
        qx, qy, qz, qw = u * a[3] - s * b[3], u * a[4] - s * b[4], u * a[5] - s * b[5], u * a[6] - s * b[6]
    else:
        qx, qy, qz, qw = u * a[3] + s * b[3], u * a[4] + s * b[4], u * a[5] + s * b[5], u * a[6] + s * b[6]
    nrm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    out[0], out[1], out[2] = u * a[0] + s * b[0], u * a[1] + s * b[1], u * a[2] + s * b[2]
    out[3], out[4], out[5], out[6] = qx / nrm, qy / nrm, qz / nrm, qw / nrm
    return True


#: layout of the float constants handed to :func:`governor_tick` (``SpeedGovernor._native_constants``)
C_PERIOD, C_FRACTION, C_STEP, C_RISE, C_MIN, C_LAG_OK, C_LAG_STOP, C_LAG_CHEAP, C_BUSY, C_SPAN, C_QUIET, \
    C_LAZY, C_DAMPING, C_EVERY, C_LAG_EVERY, C_LEFT_LEADS, C_WINDOW, C_RENEW_EVERY, C_HELD_LIMIT, C_HELD_A, \
    C_HELD_B, C_N = range(22)
#: layout of a pair's coupling (``SpeedGovernor._native_plan``): T_obj's translation, its normalized quaternion,
#: the follower's hold (raw) -- zeros where the follower is not coupled on the leader
K_T, K_Q, K_HOLD, K_N = 0, 3, 7, 9
#: layout of the state offsets (``SpeedGovernor``'s ``_iq``, ``_itw``, ``_idem``, its profile's length)
I_IQ, I_ITW, I_IDEM, I_NPROFILE, I_NQ = range(5)
#: what :func:`governor_tick` writes into ``out``: the log row's phase, scale, demand and lag, the three
#: outputs' values, and 1.0 when it took the cheap tick (-1.0: the Python path must take this tick)
O_PHASE_NOW, O_SCALE_LOG, O_DEMAND, O_LAG, O_PHASE, O_AHEAD, O_SCALE, O_CHEAP = range(8)


@njit(cache=True)
def governor_tick(x, q, key, lead_t, lead_P, fol_t, fol_P, mode, h0, h1, coupling, consts, layout, offsets,
                  sample_offsets, ahead, slack, R0, c_p0, axes, Rc, pc, q_cols, vmax, scratch, poses, out):
    """``SpeedGovernor._update`` for a pair of adapted trajectories: the profile's renewal (new revisions
    ``key``, or ``profile_every`` past its start) and extension, the cheap tick or the demand's target and the
    lag check, the scale's update, into the state ``x`` in place and ``out``.

    ``R0, c_p0, axes, Rc, pc, q_cols``: :class:`ArmChains`' arrays.  ``mode``: the follower is coupled on this
    leader (1) or not (0); ``h0, h1``: its hold with ``_held``'s margins; ``coupling``: see ``K_T``.  ``scratch``: (>= 2 * 7 + 6) floats.
    """
    period, f = consts[C_PERIOD], consts[C_FRACTION]
    iq, itw, idem, npro, nq = layout[I_IQ], layout[I_ITW], layout[I_IDEM], layout[I_NPROFILE], layout[I_NQ]
    phase_now, scale_now, tick, last_lag, cheap = x[0], x[1], x[2], x[3], x[4]
    p0, n, done, busy = x[9], int(x[10]), int(x[11]), int(x[12])
    phase = phase_now + scale_now * period
    tick += 1.0
    if key[0] != x[5] or key[1] != x[6] or key[2] != x[7] or key[3] != x[8] or phase > p0 + consts[C_RENEW_EVERY]:
        renew_profile(x, q, key, phase, lead_t, lead_P, fol_t, fol_P, mode, h0, h1, coupling, consts, layout,
                      sample_offsets, poses)
        p0, n, done, busy = phase, int(x[10]), 0, -1
    span, every = consts[C_SPAN], int(consts[C_EVERY])
    # the profile's Jacobian blocks until the horizon past this phase (SpeedGovernor._extend_profile)
    if done < n and (done == 0 or p0 + offsets[done - 1] - span <= phase):
        target = done
        lazy = consts[C_LAZY] != 0.0
        while target < n and (target == 0 or p0 + offsets[target - 1] - span <= phase or not lazy):
            target = min(target + every, n)
        if target != done:
            demand = x[idem:idem + n]
            Vs = x[itw:idem].reshape((2, 6, npro))
            advance_blocks(R0, c_p0, axes, Rc, pc, q_cols, x[iq:iq + nq], Vs, demand, done, target, every, period,
                           consts[C_DAMPING], vmax)
            if busy < 0:
                for k in range(done, target):
                    if demand[k] > consts[C_BUSY]:
                        busy = k
                        break
            done = target
            x[11], x[12] = float(done), float(busy)
    clear_until = p0 + offsets[busy if busy >= 0 else done - 1] - span
    clear = scale_now == 1.0 and phase < clear_until
    if clear and last_lag < consts[C_LAG_CHEAP] and int(tick) % int(consts[C_LAG_EVERY]) != 0:
        x[0], x[2], x[4] = phase, tick, cheap + 1.0
        out[O_PHASE_NOW], out[O_SCALE_LOG], out[O_DEMAND], out[O_LAG] = phase_now, 1.0, np.nan, last_lag
        out[O_PHASE], out[O_AHEAD], out[O_SCALE], out[O_CHEAP] = phase, phase + 1.0 * period, 1.0, 1.0
        return
    # the lag first: where the Python path must read a trajectory, nothing is written yet
    lp, fp_ = scratch[0:7], scratch[7:14]
    ph = phase_now
    held = mode != 0 and h0 <= ph and ph <= h1
    if not lerp_pose(lead_t, lead_P, ph, lp):
        out[O_CHEAP] = -1.0
        return
    ox, oy, oz = 0.0, 0.0, 0.0
    if held:  # the follower on this leader * T_obj: _composed_position's expression
        ax, ay, az, qx, qy, qz, qw = lp[0], lp[1], lp[2], lp[3], lp[4], lp[5], lp[6]
        bx, by, bz = coupling[K_T], coupling[K_T + 1], coupling[K_T + 2]
        tx, ty, tz = 2 * (qy * bz - qz * by), 2 * (qz * bx - qx * bz), 2 * (qx * by - qy * bx)
        ox = ax + bx + qw * tx + (qy * tz - qz * ty)
        oy = ay + by + qw * ty + (qz * tx - qx * tz)
        oz = az + bz + qw * tz + (qx * ty - qy * tx)
    else:
        if not lerp_pose(fol_t, fol_P, ph, fp_):
            out[O_CHEAP] = -1.0
            return
        ox, oy, oz = fp_[0], fp_[1], fp_[2]
    P = scratch[14:20].reshape((2, 3))
    chain_positions(R0, c_p0, axes, Rc, pc, q, q_cols, P)
    if consts[C_LEFT_LEADS] != 0.0:
        px, py, pz, sx, sy, sz = lp[0], lp[1], lp[2], ox, oy, oz
    else:
        px, py, pz, sx, sy, sz = ox, oy, oz, lp[0], lp[1], lp[2]
    dx, dy, dz = P[0, 0] - px, P[0, 1] - py, P[0, 2] - pz
    lag = _pmax(0.0, np.sqrt(dx * dx + dy * dy + dz * dz))
    dx, dy, dz = P[1, 0] - sx, P[1, 1] - sy, P[1, 2] - sz
    lag = _pmax(lag, np.sqrt(dx * dx + dy * dy + dz * dz))
    # the demand's target over the horizon (SpeedGovernor._horizon_target), or 1 where nothing nears the fraction
    phases = scratch[20:20 + n]
    for j in range(n):
        phases[j] = p0 + offsets[j]
    profile = x[idem:idem + n]
    if clear or (busy < 0 and done == n and consts[C_QUIET] != 0.0):
        demand_now = interp_right0(phase, phases, profile, n)
        target_scale = 1.0
    else:
        demand_now = 0.0
        need_now = 0.0
        lowest = 0.0
        for h in range(ahead.shape[0]):
            d = interp_right0(phase + ahead[h], phases, profile, n)
            need = f / _pmax(d, 1e-12)
            if h == 0:
                demand_now, need_now = d, need
                lowest = need + slack[h]
            else:
                lowest = _pmin(lowest, need + slack[h])
        target_scale = _pmin(_pmin(1.0, need_now), lowest)
    lag_ok, lag_stop = consts[C_LAG_OK], consts[C_LAG_STOP]
    if lag > lag_ok:
        target_scale = _pmin(target_scale, _pmax(0.0, (lag_stop - lag) / (lag_stop - lag_ok)))
    new = _pmin(_pmax(target_scale, scale_now - consts[C_STEP]), scale_now + consts[C_RISE])
    new = _pmin(_pmax(new, consts[C_MIN]), 1.0)
    x[0], x[1], x[2], x[3] = phase, new, tick, lag
    out[O_PHASE_NOW], out[O_SCALE_LOG], out[O_DEMAND], out[O_LAG] = phase_now, scale_now, demand_now, lag
    out[O_PHASE], out[O_AHEAD], out[O_SCALE], out[O_CHEAP] = phase, phase + new * period, new, 0.0


@njit(cache=True)
def sample_into(t, P, times, m, out):
    """``PoseTrajectory.sample(times[:m])`` into ``out`` (m, 7): the clipped bracket, the lerp, the short way's
    sign and the quaternions' normalization, row by row in the vectorized path's operation order."""
    T = t.shape[0]
    for i in range(m):
        tt = times[i]
        if tt < t[0]:
            tt = t[0]
        if tt > t[T - 1]:
            tt = t[T - 1]
        k = _bisect_right(t, T, tt) - 1
        if k < 0:
            k = 0
        if k > T - 2:
            k = T - 2
        s = (tt - t[k]) / (t[k + 1] - t[k])
        if s < 0.0:
            s = 0.0
        if s > 1.0:
            s = 1.0
        r = 1.0 - s
        a, b = P[k], P[k + 1]
        for j in range(7):
            out[i, j] = r * a[j] + s * b[j]
        if a[3] * b[3] + a[4] * b[4] + a[5] * b[5] + a[6] * b[6] < 0:  # the shorter way round
            ms = s * -1.0
            for j in range(3, 7):
                out[i, j] = r * a[j] + ms * b[j]
        nrm = np.sqrt(out[i, 3] * out[i, 3] + out[i, 4] * out[i, 4] + out[i, 5] * out[i, 5] + out[i, 6] * out[i, 6])
        for j in range(3, 7):
            out[i, j] = out[i, j] / nrm


@njit(cache=True)
def couple_row(a, c, out):
    """``coupling.couple`` of one leader row ``a`` (7,) with ``T_obj`` (``c[K_T:K_T+3]``, its normalized
    quaternion ``c[K_Q:K_Q+4]``) into ``out`` (7,): the leader quaternion normalized, the offset rotated
    (``quat_rotate``), the Hamilton product, its normalization."""
    nrm = np.sqrt(a[3] * a[3] + a[4] * a[4] + a[5] * a[5] + a[6] * a[6])
    ux, uy, uz, w = a[3] / nrm, a[4] / nrm, a[5] / nrm, a[6] / nrm
    vx, vy, vz = c[K_T], c[K_T + 1], c[K_T + 2]
    tx, ty, tz = 2.0 * (uy * vz - uz * vy), 2.0 * (uz * vx - ux * vz), 2.0 * (ux * vy - uy * vx)
    out[0] = a[0] + ((vx + w * tx) + (uy * tz - uz * ty))
    out[1] = a[1] + ((vy + w * ty) + (uz * tx - ux * tz))
    out[2] = a[2] + ((vz + w * tz) + (ux * ty - uy * tx))
    bx, by, bz, bw = c[K_Q], c[K_Q + 1], c[K_Q + 2], c[K_Q + 3]
    qx = w * bx + ux * bw + uy * bz - uz * by
    qy = w * by - ux * bz + uy * bw + uz * bx
    qz = w * bz + ux * by - uy * bx + uz * bw
    qw = w * bw - ux * bx - uy * by - uz * bz
    n2 = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    out[3], out[4], out[5], out[6] = qx / n2, qy / n2, qz / n2, qw / n2


@njit(cache=True)
def renew_profile(x, q, key, phase, lead_t, lead_P, fol_t, fol_P, mode, h0, h1, coupling, consts, layout,
                  sample_offsets, poses):
    """``SpeedGovernor._renew_profile``: a new profile from ``phase`` and the joint angles ``q`` in ``x``: both
    arms' twists over its ticks (the leader sampled, the follower sampled or composed on it) and the held-speed
    demand.  ``poses``: scratch (2, >= n_profile + 1, 7)."""
    period, npro = consts[C_PERIOD], layout[I_NPROFILE]
    iq, itw, idem, nq = layout[I_IQ], layout[I_ITW], layout[I_IDEM], layout[I_NQ]
    end = _pmin(_pmax(lead_t[lead_t.shape[0] - 1], fol_t[fol_t.shape[0] - 1]), phase + consts[C_WINDOW])
    n = _pmin(_pmax(int(np.ceil((end - phase) / period)), 1), npro)
    m = n + 1
    times = np.empty(m)
    for i in range(m):
        times[i] = phase + sample_offsets[i]
    left_leads = consts[C_LEFT_LEADS] != 0.0
    li, fi = (0, 1) if left_leads else (1, 0)
    sample_into(lead_t, lead_P, times, m, poses[li])
    if mode == 1 and times[0] >= coupling[K_HOLD] - 1e-9 and times[m - 1] <= coupling[K_HOLD + 1] + 1e-9:
        for i in range(m):
            couple_row(poses[li, i], coupling, poses[fi, i])
    else:
        sample_into(fol_t, fol_P, times, m, poses[fi])
        if mode == 1:
            for i in range(m):
                if times[i] >= h0 and times[i] <= h1:
                    couple_row(poses[li, i], coupling, poses[fi, i])
    for j in range(4):
        x[5 + j] = key[j]
    x[9], x[10], x[11], x[12] = phase, float(n), 0.0, -1.0
    for j in range(nq):
        x[iq + j] = q[j]
    Vs = x[itw:idem].reshape((2, 6, npro))
    held_limit = consts[C_HELD_LIMIT]
    for k in range(n):
        top = 0.0
        for a in range(2):
            A, B = poses[a, k], poses[a, k + 1]
            vx, vy, vz = (B[0] - A[0]) / period, (B[1] - A[1]) / period, (B[2] - A[2]) / period
            # world_rotation_vector(q_a, q_b) = rotvec of q_b conj(q_a), then _rotvec_of's short way
            bx, by, bz, bw = B[3], B[4], B[5], B[6]
            ax, ay, az, aw = -A[3], -A[4], -A[5], A[6]
            rx = bw * ax + bx * aw + by * az - bz * ay
            ry = bw * ay - bx * az + by * aw + bz * ax
            rz = bw * az + bx * ay - by * ax + bz * aw
            rw = bw * aw - bx * ax - by * ay - bz * az
            if rw < 0:
                rx, ry, rz, rw = -rx, -ry, -rz, -rw
            sn = np.sqrt(rx * rx + ry * ry + rz * rz)
            if sn < 1e-8:
                factor = 2.0 / _npmax(rw, 1e-300)
            else:
                factor = (2.0 * np.arctan2(sn, rw)) / sn
            Vs[a, 0, k], Vs[a, 1, k], Vs[a, 2, k] = rx * factor / period, ry * factor / period, rz * factor / period
            Vs[a, 3, k], Vs[a, 4, k], Vs[a, 5, k] = vx, vy, vz
            if held_limit > 0.0:
                speed = np.sqrt(vx * vx + vy * vy + vz * vz)
                if a == 0 or speed > top:
                    top = speed
        t0 = times[k]
        if held_limit > 0.0 and t0 >= consts[C_HELD_A] and t0 <= consts[C_HELD_B]:
            x[idem + k] = top / held_limit
        else:
            x[idem + k] = 0.0
    for k in range(n, npro):
        x[idem + k] = 0.0


@njit(cache=True, inline="always")
def _npmax(a, b):
    """``np.maximum`` of two floats (NaN propagates)."""
    if a != a:
        return a
    return b if b > a else a


#: the packed tick's int array: the state layout (I_IQ..I_NQ), then where each of the float buffer's pieces
#: starts, then the arms' joint columns (2 x 6)
P_CONSTS, P_OFFSETS, P_SAMPLE, P_AHEAD, P_SLACK, P_R0, P_P0, P_AXES, P_RC, P_PC, P_VMAX, P_SCRATCH, P_POSES, \
    P_NSCRATCH, P_QCOLS = range(I_NQ + 1, I_NQ + 16)
P_N = P_QCOLS + 12
#: the pair's float array: the revision key (4), the follower's mode, its hold with margins (2), the coupling
R_KEY, R_MODE, R_H0, R_H1, R_COUPLING = 0, 4, 5, 6, 7
R_N = R_COUPLING + K_N


def pack_fixed(consts, layout, offsets, sample_offsets, ahead, slack, chains, vmax, n_profile):
    """(floats, ints): everything :func:`governor_tick_packed` takes that is fixed for a governor, in two arrays
    (each argument of a compiled call costs its type check: ten instead of twenty-seven)."""
    pieces = [consts, offsets, sample_offsets, ahead, slack, chains.R0, chains.p0, chains.axes, chains.Rc,
              chains.pc, vmax, np.zeros(20 + n_profile), np.zeros(2 * (n_profile + 1) * 7)]
    ints = np.zeros(P_N, np.int64)
    ints[:I_NQ + 1] = layout
    start = 0
    for k, piece in zip((P_CONSTS, P_OFFSETS, P_SAMPLE, P_AHEAD, P_SLACK, P_R0, P_P0, P_AXES, P_RC, P_PC, P_VMAX,
                         P_SCRATCH, P_POSES), pieces):
        ints[k] = start
        start += np.asarray(piece).size
    ints[P_NSCRATCH] = start
    ints[P_QCOLS:P_QCOLS + 12] = chains.q_cols.reshape(12)
    floats = np.concatenate([np.asarray(p, float).reshape(-1) for p in pieces])
    return floats, ints


@njit(cache=True)
def governor_tick_packed(x, q, pair, lead_t, lead_P, fol_t, fol_P, F, I, out):
    """:func:`governor_tick` on its packed arguments (:func:`pack_fixed`; ``pair``: see ``R_KEY``)."""
    npro = I[I_NPROFILE]
    n_slack = I[P_R0] - I[P_SLACK]
    consts = F[I[P_CONSTS]:I[P_OFFSETS]]
    offsets = F[I[P_OFFSETS]:I[P_SAMPLE]]
    sample_offsets = F[I[P_SAMPLE]:I[P_AHEAD]]
    ahead = F[I[P_AHEAD]:I[P_SLACK]]
    slack = F[I[P_SLACK]:I[P_SLACK] + n_slack]
    R0 = F[I[P_R0]:I[P_P0]].reshape((2, 3, 3))
    c_p0 = F[I[P_P0]:I[P_AXES]].reshape((2, 3))
    axes = F[I[P_AXES]:I[P_RC]].reshape((2, 6, 3))
    Rc = F[I[P_RC]:I[P_PC]].reshape((2, 6, 3, 3))
    pc = F[I[P_PC]:I[P_VMAX]].reshape((2, 6, 3))
    vmax = F[I[P_VMAX]:I[P_SCRATCH]].reshape((2, 6))
    scratch = F[I[P_SCRATCH]:I[P_POSES]]
    poses = F[I[P_POSES]:I[P_NSCRATCH]].reshape((2, npro + 1, 7))
    q_cols = I[P_QCOLS:P_QCOLS + 12].reshape((2, 6))
    governor_tick(x, q, pair[R_KEY:R_KEY + 4], lead_t, lead_P, fol_t, fol_P, int(pair[R_MODE]), pair[R_H0],
                  pair[R_H1], pair[R_COUPLING:R_COUPLING + K_N], consts, I[:I_NQ + 1], offsets, sample_offsets,
                  ahead, slack, R0, c_p0, axes, Rc, pc, q_cols, vmax, scratch, poses, out)
