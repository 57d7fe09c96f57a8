"""The paper's planner (Section 3.2, eqs. 19-20, corrected) and the follower's frame relation.

Frames: world = the leader's odometry frame (the mission is given in it); each agent's odometry
frame O_i with p_W = Rz(gamma_i) p_Oi + d_i; gripper frame Sigma_{e,i} (its yaw is the base's).
Units: m, rad, s.

Planner (every agent plans its own gripper, decentralised; eq. 20's first line with the agent
itself as the reference robot i):

    r_g = sum_{j != i} rho^i_j / N                                   (eq. 19, agent i's gripper frame)
    R_e,i^d = R_o^d Rz(gamma_grasp,i)                                (its gripper's desired attitude)
    p_e,i^d = p_o^d - R_e,i^d r_g                                    (eq. 20, rotated into the world)

with R_o^d, p_o^d the payload's desired pose (the mission, eqs. 38-39: `sim/mission.py` - the PE
swing about the leader's grasp point, optionally also about a horizontal axis, then the 0.1 m/s
transport) and gamma_grasp,i the gripper's yaw in the payload frame, known from the grasp layout
(the paper's assumption 3). Eq. 20 as printed subtracts r_g (a gripper-frame vector) from a world
position and adds the gripper-frame rho^i_j: both must be rotated into the world first (SPEC
"Seed errata"); with that, the j-line of eq. 20 and the i-line applied by robot j give the same
target, so each agent can use its own estimates. Velocities and accelerations follow from the
rigid motion: v = v_o - omega x (R r_g), a = a_o - alpha x r - omega x (omega x r), with alpha from
the mission by finite differences.

Frame relation (local odometry frames): a follower j knows its own gripper pose in O_j, its
estimates rho^j_0 (gripper frame) and psi^j_0 (R_e,j^T R_e,0 = Rz(psi^j_0)), and the leader's
broadcast gripper pose in the world. Then

    yaw of the leader's gripper in O_j = yaw_e,j + psi^j_0,   gamma_j = yaw_e,0^W - that
    p_e,0 in O_j = p_e,j + R_e,j rho^j_0,                      d_j = p_e,0^W - Rz(gamma_j) p_e,0^Oj

Both are constants of the episode, so `FrameEstimator` low-pass filters them (time constant
`time_constant` s) against the measurement noise. The leader's frame is the world frame.

Batches (issue 16): the trajectories and frames (`GripperTrajectory`, `OdometryFrame`,
`PayloadReference`) hold one agent's values or B rows (a leading axis on every field; scalars
become (B,) arrays), and the functions here broadcast over that leading axis. The stateful classes
take `batch: int | None = None` and `reset(rows=None)` ((B,) bool mask); `PayloadPlanner(...,
batch=K)` evaluates the mission at K per-team times at once (`Mission.at` vectorised, with its two
phases as masks).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.batching import check_batch as _check_batch, row_mask
from coop_aerial_env.sim.mission import (PHASE_PE, PHASE_TRANSPORT, Mission, PayloadReference, _modulate,
                                          swing_envelope)
from coop_aerial_env.sim.rotations import cross3
from coop_aerial_env.sim.scenario import initial_base_layout

__all__ = ["GripperTrajectory", "OdometryFrame", "FrameEstimator", "geometric_centroid", "grasp_yaws",
           "nominal_rho", "nominal_heading", "plan_gripper", "PayloadPlanner", "ReferenceSmoother"]


def _mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(..., 3, 3) @ (..., 3) -> (..., 3), broadcast."""
    return np.matmul(A, x[..., None])[..., 0]


def _wrap(a):
    """`rotations.wrap_angle`: angle(s) to (-pi, pi], rad."""
    return -((-a + np.pi) % (2.0 * np.pi) - np.pi)


def _rot_z(psi) -> np.ndarray:
    """(..., 3, 3) rotations by psi (...) rad about z (`rotations.rot_z`, broadcast)."""
    psi = np.asarray(psi, float)
    c, s = np.cos(psi), np.sin(psi)
    R = np.zeros(psi.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def _yaw_of(R: np.ndarray):
    """`rotations.yaw_of` of (..., 3, 3): the heading of the frame's x axis, rad."""
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def _scalar(x, batched: bool):
    return x if batched else float(x)


@dataclasses.dataclass
class GripperTrajectory:
    """Desired gripper motion at one time in one frame (world or an odometry frame):
    position (3,) m, velocity (3,) m/s, acceleration (3,) m/s^2 (that frame's axes); yaw, yaw_rate,
    yaw_acceleration (rad, rad/s, rad/s^2) about the vertical; pitch (rad, about the gripper's y:
    the payload's tilt seen by this gripper). B rows: (B, 3) and (B,)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float | np.ndarray
    yaw_rate: float | np.ndarray
    yaw_acceleration: float | np.ndarray
    pitch: float | np.ndarray = 0.0


@dataclasses.dataclass
class OdometryFrame:
    """An odometry frame relative to the world: p_W = Rz(yaw) p_O + translation (m, rad);
    translation (3,) and yaw a float, or (B, 3) and (B,)."""

    translation: np.ndarray
    yaw: float | np.ndarray

    def to_odometry(self, traj: GripperTrajectory) -> GripperTrajectory:
        """A world-frame trajectory expressed in this odometry frame (row by row)."""
        Rt = np.swapaxes(_rot_z(self.yaw), -1, -2)
        batched = np.ndim(self.yaw) > 0
        return GripperTrajectory(_mv(Rt, traj.position - self.translation), _mv(Rt, traj.velocity),
                                 _mv(Rt, traj.acceleration), _scalar(_wrap(traj.yaw - self.yaw), batched),
                                 traj.yaw_rate, traj.yaw_acceleration, traj.pitch)


def geometric_centroid(rho: np.ndarray) -> np.ndarray:
    """Eq. 19: r_g = sum_{j != i} rho^i_j / N, (3,) m, in agent i's gripper frame (rho (N, 3) with
    row i = 0); (B, 3) of (B, N, 3)."""
    rho = np.asarray(rho, dtype=float)
    if rho.ndim not in (2, 3) or rho.shape[-1] != 3:
        raise ValueError(f"rho must be shape (N, 3) or (B, N, 3), currently {rho.shape}")
    return rho.sum(axis=-2) / rho.shape[-2]


def grasp_yaws(scenario) -> np.ndarray:
    """(N,) yaw of each gripper in the payload frame, rad (the known layout: each vehicle faces its
    grasp point from outside the payload, `sim.scenario.initial_base_layout`)."""
    return initial_base_layout(scenario.payload)[1]


def nominal_rho(grasp_points: np.ndarray, yaws: np.ndarray, i) -> np.ndarray:
    """rho^i_j of the known layout for a level payload, (N, 3) m in gripper i's frame; i (B,)
    ints -> (B, N, 3)."""
    i = np.asarray(i)
    g = np.asarray(grasp_points, float)
    Rt = np.swapaxes(_rot_z(np.asarray(yaws, float)[i]), -1, -2)  # gripper i <- payload
    return np.matmul(Rt[..., None, :, :], (g - g[i][..., None, :])[..., None])[..., 0]


def nominal_heading(yaws: np.ndarray, i) -> np.ndarray:
    """psi^i_j of the known layout, (N,) rad (R_e,i^T R_e,j = Rz(gamma_j - gamma_i)); i (B,) ints
    -> (B, N)."""
    yaws = np.asarray(yaws, float)
    return _wrap(yaws - yaws[np.asarray(i)][..., None])


def plan_gripper(ref: PayloadReference, angular_acceleration: np.ndarray, centroid: np.ndarray,
                 grasp_yaw, grasp_rotation: np.ndarray | None = None) -> GripperTrajectory:
    """Eq. 20 (corrected): agent i's desired gripper trajectory in the world frame from the
    payload's desired motion `ref`, its angular acceleration (3,) rad/s^2, r_g (3,) in gripper i's
    frame (eq. 19) and gripper i's yaw in the payload frame (rad). grasp_rotation: rot_z(grasp_yaw)
    (3, 3), payload <- gripper, if the caller keeps it. B rows: every input with a leading axis B
    (ref's fields (B, 3), (B, 3, 3); grasp_yaw (B,)); the result's fields (B, 3) and (B,)."""
    Rz = _rot_z(grasp_yaw) if grasp_rotation is None else grasp_rotation
    R_e = np.matmul(ref.rotation, Rz)
    r = -_mv(R_e, np.asarray(centroid, float))  # from the payload origin to the gripper, world axes
    w, al = ref.angular_velocity, np.asarray(angular_acceleration, float)
    wr = cross3(w, r)
    pos = ref.position + r
    vel = ref.linear_velocity + wr
    acc = ref.linear_acceleration + cross3(al, r) + cross3(w, wr)
    batched = R_e.ndim == 3
    pitch = -np.arcsin(np.clip(R_e[..., 2, 0], -1.0, 1.0))
    return GripperTrajectory(pos, vel, acc, _scalar(_yaw_of(R_e), batched), _scalar(w[..., 2], batched),
                             _scalar(al[..., 2], batched), _scalar(pitch, batched))


def _same_mission(a, b) -> bool:
    """Two mission specs (dataclasses, ndarray fields among them) equal field by field."""
    if type(a) is not type(b):
        return False
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))


class PayloadPlanner:
    """The mission's payload reference with its angular acceleration (world frame).

    The mission is known to the leader and broadcast (`env.scenario.mission`): the leader evaluates
    it and every agent receives the same reference (memoised per time); `at(t)` returns
    (PayloadReference, alpha (3,) rad/s^2), alpha by a finite difference of the mission's angular
    velocity: the backward difference over the last step (the previous call), or a forward
    difference of step `h` s at the first call.

    batch=K: K teams, each at its own time: `at(t (K,))` returns the reference's fields with a
    leading axis K (phase (K,) ints) and alpha (K, 3); `reset(rows)` forgets the previous call of
    the teams in the (K,) mask (a new episode). scenarios: None (every team flies `scenario`) or
    the K teams' own scenarios (the randomised family's draws): one mission, per-team payloads -
    the PE swing turns about each team's leader grasp point, its tilt axis perpendicular to that
    team's leader -> centroid (`sim/mission.py`)."""

    def __init__(self, scenario, h: float = 1e-3, batch: int | None = None, scenarios=None):
        self.batch = _check_batch(batch)
        mission = Mission(scenario)  # what every team shares; the per-team pivots and tilt axes below
        self.h = float(h)
        m = scenario.mission
        self._pe_duration, self._speed = float(m.pe_duration), float(m.speed)
        self._mission_start, self._goal = mission.start, mission.goal  # world, m
        # eq. 38 as printed (sim/mission.py PrintedEq38Spec; default: +A sin, no drift, from `start`)
        self._start, self._drift = mission.transport_start, mission._drift
        self._drifts = bool(mission._drifts)
        delta = mission.goal - self._start
        self._direction = np.sign(delta)               # eq. 39: per axis toward the goal
        self._axis_time = np.abs(delta) / m.speed      # s after the PE phase at which each axis arrives
        self._w = 2 * np.pi * m.pe_frequency
        self._yaw_amp, self._tilt_amp = float(m.pe_yaw_amplitude), float(m.pe_tilt_amplitude)
        if mission._yaw_sign != 1.0:
            self._yaw_amp = mission._yaw_sign * self._yaw_amp
        self._ez = np.array([0.0, 0.0, 1.0])
        n = 1 if self.batch is None else self.batch
        missions = [mission] if scenarios is None else [Mission(sc) for sc in scenarios]
        if len(missions) not in (1, n):
            raise ValueError(f"scenarios must be None or the {n} teams' scenarios, got {len(missions)}")
        for other in missions:
            if not _same_mission(other.scenario.mission, scenario.mission):
                raise ValueError(f"every team must fly one mission: {other.scenario.mission!r} differs from "
                                 f"{scenario.mission!r}"[:400])
        # per team (1 or K rows): the PE swing's pivot (the leader's grasp point, world, m), tilt axis
        # and its Rodrigues' terms (S(u), S(u) S(u))
        self._pivot = np.array([m.pivot for m in missions])
        a = self._tilt_axis = np.array([m.tilt_axis for m in missions])
        z = np.zeros(len(a))
        k_tilt = np.stack([np.stack([z, -a[:, 2], a[:, 1]], 1), np.stack([a[:, 2], z, -a[:, 0]], 1),
                           np.stack([-a[:, 1], a[:, 0], z], 1)], axis=1)
        k_yaw = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        self._k_yaw, self._k_tilt = (k_yaw, k_yaw @ k_yaw), (k_tilt, k_tilt @ k_tilt)
        self._eye = np.eye(3)
        self._ramp = float(mission.pe_ramp)  # SmoothSwingSpec's ramp time (s); 0: the plain swings
        self._last_t = np.full(n, np.nan)   # the last call's time per team (memo)
        self._last = None                    # its (reference, alpha) (K-row arrays)
        self._prev_t = np.full(n, np.nan)   # the previous evaluated time per team (backward difference)
        self._prev_omega = np.zeros((n, 3))
        self._prev_phase = np.full(n, -1)

    def reset(self, rows=None) -> None:
        """Forget the previous calls of the teams in `rows` ((K,) bool; None: all)."""
        mask = row_mask(rows, len(self._last_t))
        self._last_t[mask] = np.nan
        self._prev_t[mask] = np.nan
        self._prev_phase[mask] = -1

    def at(self, t):
        """(PayloadReference, alpha) at time t s (K teams: t (K,))."""
        if self.batch is None:
            ref, alpha = self._at(np.array([float(t)]))
            return PayloadReference(ref.position[0], ref.rotation[0], ref.linear_velocity[0], ref.angular_velocity[0],
                                    ref.linear_acceleration[0], int(ref.phase[0])), alpha[0]
        t = np.asarray(t, float)
        if t.shape != (self.batch,):
            raise ValueError(f"t must be shape ({self.batch},), currently {t.shape}")
        return self._at(t)

    # ------------------------------------------------------------ the arithmetic, (K, ...) arrays
    def _at(self, t: np.ndarray):
        same = t == self._last_t
        if same.all():
            return self._last
        ref = self.reference(t)
        pe = ref.phase == PHASE_PE
        dt_prev = t - self._prev_t
        backward = pe & (self._prev_phase == ref.phase) & (dt_prev > 0.0) & (dt_prev <= 0.1)
        alpha = np.zeros((len(t), 3))
        if backward.any():
            alpha[backward] = (ref.angular_velocity[backward] - self._prev_omega[backward]) / dt_prev[backward, None]
        forward = pe & ~backward
        if forward.any():
            plus = self.reference(t[forward] + self.h, np.flatnonzero(forward))
            ok = plus.phase == PHASE_PE
            rows = np.flatnonzero(forward)[ok]
            alpha[rows] = (plus.angular_velocity[ok] - ref.angular_velocity[rows]) / self.h
        if same.any():  # a team asked again at its last time: the memoised answer
            last_ref, last_alpha = self._last
            ref = PayloadReference(*(np.where(same.reshape((-1,) + (1,) * (np.ndim(x) - 1)), y, x) for x, y in (
                (ref.position, last_ref.position), (ref.rotation, last_ref.rotation),
                (ref.linear_velocity, last_ref.linear_velocity), (ref.angular_velocity, last_ref.angular_velocity),
                (ref.linear_acceleration, last_ref.linear_acceleration), (ref.phase, last_ref.phase))))
            alpha = np.where(same[:, None], last_alpha, alpha)
        new = ~same
        self._prev_t[new], self._prev_phase[new] = t[new], ref.phase[new]
        self._prev_omega[new] = ref.angular_velocity[new]
        self._last_t = t.copy()
        self._last = (ref, alpha)
        return ref, alpha

    def reference(self, t: np.ndarray, teams=None) -> PayloadReference:
        """`Mission.at` for (P,) times at once (sim/mission.py: the PE swing, then the transport),
        fields with a leading axis P, phase (P,) ints; time p is team teams[p]'s (default: team p,
        or with one scenario for every team any number of times)."""
        k = len(t)
        if teams is None:
            teams = np.zeros(k, dtype=np.intp) if len(self._pivot) == 1 else np.arange(k)
        elif len(self._pivot) == 1:
            teams = np.zeros(k, dtype=np.intp)
        pe = t < self._pe_duration
        pos, rot = np.empty((k, 3)), np.empty((k, 3, 3))
        vel, omega, acc = np.zeros((k, 3)), np.zeros((k, 3)), np.zeros((k, 3))
        if pe.any():
            tp = t[pe]
            w, A, B = self._w, self._yaw_amp, self._tilt_amp
            wt, wt2 = w * tp, 2 * w * tp
            yaw, yaw_d, yaw_dd = A * np.sin(wt), A * w * np.cos(wt), -A * w * w * np.sin(wt)
            tilt, tilt_d, tilt_dd = B * np.sin(wt2), 2 * w * B * np.cos(wt2), -4 * w * w * B * np.sin(wt2)
            if self._ramp > 0.0:  # SmoothSwingSpec: both swings ramped in and out (sim/mission.py)
                env = swing_envelope(tp, self._pe_duration, self._ramp)
                yaw, yaw_d, yaw_dd = _modulate(yaw, yaw_d, yaw_dd, *env)
                tilt, tilt_d, tilt_dd = _modulate(tilt, tilt_d, tilt_dd, *env)
            sel = teams[pe]
            (K1, K11), (K2, K22) = self._k_yaw, (self._k_tilt[0][sel], self._k_tilt[1][sel])
            # rotation about u by a: I + sin a S(u) + (1 - cos a) S(u)^2
            r_yaw = self._eye + np.sin(yaw)[:, None, None] * K1 + (1 - np.cos(yaw))[:, None, None] * K11
            r_tilt = self._eye + np.sin(tilt)[:, None, None] * K2 + (1 - np.cos(tilt))[:, None, None] * K22
            R = r_yaw @ r_tilt
            ra = _mv(r_yaw, self._tilt_axis[sel])
            om = yaw_d[:, None] * self._ez + tilt_d[:, None] * ra
            # d(omega)/dt: yaw_dd ez + tilt_dd r_yaw a + tilt_d (yaw_d ez x r_yaw a)
            al = yaw_dd[:, None] * self._ez + tilt_dd[:, None] * ra + (tilt_d * yaw_d)[:, None] * cross3(self._ez, ra)
            pivot = self._pivot[sel]
            r = _mv(R, self._mission_start - pivot)
            v = cross3(om, r)
            pos[pe], rot[pe], vel[pe], omega[pe] = pivot + r, R, v, om
            if self._drifts:
                pos[pe], vel[pe] = pos[pe] + self._drift * tp[:, None], vel[pe] + self._drift
            acc[pe] = cross3(al, r) + cross3(om, v)
        tr = ~pe
        if tr.any():  # eq. 39: each axis moves at `speed` until it reaches the goal; level, no rotation
            tau = (t[tr] - self._pe_duration)[:, None]
            moving = tau < self._axis_time
            pos[tr] = np.where(moving, self._start + self._direction * self._speed * tau, self._goal)
            vel[tr] = np.where(moving, self._direction * self._speed, 0.0)
            rot[tr] = np.eye(3)
        return PayloadReference(pos, rot, vel, omega, acc, np.where(pe, PHASE_PE, PHASE_TRANSPORT))


class FrameEstimator:
    """A follower's estimate of its odometry frame relative to the world (module docstring).

    Args: dt (s); time_constant (s) of the first-order low-pass on the raw frame estimates;
    is_leader (bool, or (B,) bool with `batch=B`): the leader's frame is the identity (world);
    batch: None (one agent) or B rows (`frame` then holds (B, 3), (B,)).
    """

    def __init__(self, dt: float, time_constant: float = 2.0, is_leader=False, batch: int | None = None):
        if not dt > 0 or not time_constant > 0:
            raise ValueError(f"dt and time_constant must be > 0 s, got {dt!r}, {time_constant!r}")
        self.batch = _check_batch(batch)
        n = 1 if self.batch is None else self.batch
        self.alpha = float(dt / (time_constant + dt))
        leader = np.asarray(is_leader, dtype=bool)
        self._leader = np.broadcast_to(leader, (n,)).copy()
        self.is_leader = bool(leader) if self.batch is None else self._leader
        self._t = np.zeros((n, 3))   # filtered translation (m), yaw (rad), samples folded in, per row
        self._yaw = np.zeros(n)
        self._n = np.zeros(n, dtype=np.int64)

    @property
    def frame(self) -> OdometryFrame:
        if self.batch is None:
            return OdometryFrame(self._t[0].copy(), float(self._yaw[0]))
        return OdometryFrame(self._t.copy(), self._yaw.copy())

    def reset(self, rows=None) -> None:
        mask = row_mask(rows, len(self._n))
        self._t[mask], self._yaw[mask], self._n[mask] = 0.0, 0.0, 0

    @staticmethod
    def raw(own_gripper_position, own_gripper_yaw, rho_to_leader, heading_to_leader, own_gripper_rotation,
            leader_position_world, leader_yaw_world) -> OdometryFrame:
        """One unfiltered frame estimate (module docstring); positions m, yaws rad;
        own_gripper_rotation (3, 3) odometry <- own gripper. Row by row for inputs with a leading
        axis B."""
        yaw_leader_o = own_gripper_yaw + heading_to_leader
        gamma = _wrap(leader_yaw_world - yaw_leader_o)
        p_leader_o = np.asarray(own_gripper_position, float) + _mv(np.asarray(own_gripper_rotation, float),
                                                                   np.asarray(rho_to_leader, float))
        d = np.asarray(leader_position_world, float) - _mv(_rot_z(gamma), p_leader_o)
        return OdometryFrame(d, _scalar(gamma, np.ndim(gamma) > 0))

    def update(self, raw: OdometryFrame | None) -> OdometryFrame:
        """Fold one raw estimate into the filtered frame of every follower row (None: no update);
        leader rows keep the identity."""
        if raw is not None:
            t, yaw = np.asarray(raw.translation, float), np.asarray(raw.yaw, float)
            if self.batch is None:
                t, yaw = t[None], yaw[None]
            self._update(t, yaw)
        return self.frame

    def _update(self, t: np.ndarray, yaw: np.ndarray) -> None:
        follower = ~self._leader
        n = self._n
        # average while few samples are in (fast start), then the fixed time constant
        a = np.maximum(self.alpha, 1.0 / (n + 1))
        first = n == 0
        dyaw = _wrap(yaw - self._yaw)
        new_t = np.where(first[:, None], t, (1 - a)[:, None] * self._t + a[:, None] * t)
        new_yaw = np.where(first, yaw, _wrap(self._yaw + a * dyaw))
        self._t = np.where(follower[:, None], new_t, self._t)
        self._yaw = np.where(follower, new_yaw, self._yaw)
        self._n = n + follower


class ReferenceSmoother:
    """A critically damped second-order tracking filter on one agent's world-frame gripper plan.

    The mission's velocity is discontinuous: the PE swing starts at its peak yaw rate (t = 0, the
    team at rest) and stops at t = pe_duration with a step of the yaw rate back to 0 (for two_bar
    the follower's gripper jumps between 0 and ~0.5 m/s). An underactuated vehicle must tilt to
    follow a velocity step and the feed-forward of a step is an impulse. Per component (position
    x, y, z and yaw) the filter state (x_f, v_f) follows the raw plan (x, v, a):

        a_f = a + omega^2 (x - x_f) + 2 omega (v - v_f)

    so a velocity step dv is followed with a peak acceleration of 2 omega dv (at the step, then
    decaying with time constant ~1/omega) instead of an impulse; on smooth
    parts the filtered plan converges to the raw one. It starts at the raw position with zero
    velocity (the team is at rest). Every agent filters its own plan with the same filter; the
    filter is linear, so the plans of a rigid payload stay consistent up to the filter's lag
    during rotations (millimetres for the PE swing at omega = 2 rad/s).

    Args: dt (s), omega (rad/s; `None` or 0 disables the filter), batch (None: one agent; B: B
    rows, trajectories with a leading axis B; `reset(rows)` restarts the rows of a (B,) mask).
    """

    def __init__(self, dt: float, omega: float | None = 2.0, batch: int | None = None):
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        if omega is not None and omega < 0:
            raise ValueError(f"omega must be >= 0 rad/s or None, got {omega!r}")
        self.batch = _check_batch(batch)
        self.dt, self.omega = float(dt), (float(omega) if omega else 0.0)
        n = 1 if self.batch is None else self.batch
        self._x = np.zeros((n, 4))  # filter state [x, y, z (m), yaw (rad)] and its rate, per row
        self._v = np.zeros((n, 4))
        self._started = np.zeros(n, dtype=bool)

    def reset(self, rows=None) -> None:
        self._started[row_mask(rows, len(self._started))] = False

    def __call__(self, traj: GripperTrajectory) -> GripperTrajectory:
        if self.omega == 0.0:
            return traj
        batched = self.batch is not None
        lead = (lambda a: np.asarray(a, float)) if batched else (lambda a: np.asarray(a, float)[None])
        x = np.concatenate([lead(traj.position), lead(traj.yaw)[:, None]], axis=1)
        v = np.concatenate([lead(traj.velocity), lead(traj.yaw_rate)[:, None]], axis=1)
        a = np.concatenate([lead(traj.acceleration), lead(traj.yaw_acceleration)[:, None]], axis=1)
        fresh = ~self._started
        if fresh.any():  # start at the raw plan, at rest
            self._x[fresh], self._v[fresh] = x[fresh], 0.0
            self._started[:] = True
        xf, vf = self._x, self._v
        # yaw continuous: the raw yaw is unwrapped next to the filtered one
        x[:, 3] = xf[:, 3] + _wrap(x[:, 3] - xf[:, 3])
        w = self.omega
        acc = a + (w * w) * (x - xf) + (2.0 * w) * (v - vf)
        yaw = _wrap(xf[:, 3])
        if batched:
            out = GripperTrajectory(xf[:, :3].copy(), vf[:, :3].copy(), acc[:, :3], yaw, vf[:, 3].copy(), acc[:, 3],
                                    traj.pitch)
        else:
            out = GripperTrajectory(xf[0, :3].copy(), vf[0, :3].copy(), acc[0, :3], float(yaw[0]), float(vf[0, 3]),
                                    float(acc[0, 3]), traj.pitch)
        # semi-implicit Euler step to the next control time
        self._v = vf = vf + acc * self.dt
        self._x = xf + vf * self.dt
        return out
