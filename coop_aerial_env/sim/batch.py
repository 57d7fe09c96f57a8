"""K teams stepped together: the simulation core of every env in this package.

`TeamBatch` holds K teams (`World` or `TreeWorld`), `teams_per_client` of them in each PyBullet
client (`sim/client.py`: each team in its own slot, teams never collide with each other), and
steps them as one: per physics substep every team applies its actuation, then each client runs one
`stepSimulation`. Its state comes back as arrays over a leading batch axis (`BatchState`), every
per-agent field padded to M = the largest team's N agents. A lone env is a batch of one.

A team is bitwise the same in any slot, client or batch while it flies inside the slots' binade
(`sim/client.py`). `teams_per_client=1` gives every team its own client: exact isolation whatever
happens (a team blown far from its slot, or a non-finite state - Bullet's broadphase tree shares
bounding volumes between the bodies of a client).

Units SI, world frame z up, positions relative to each team's slot origin.
"""

from __future__ import annotations

import dataclasses
import itertools
import numbers

import numpy as np

from coop_aerial_env.sim.client import MAX_TEAMS_PER_CLIENT, PhysicsClient
from coop_aerial_env.sim.scenario import Scenario
from coop_aerial_env.sim.vehicle import VehicleParams, load_vehicle
from coop_aerial_env.sim.world import GRASP_MODELS, Actuation, PayloadState, TeamState, World, make_world


@dataclasses.dataclass
class BatchState:
    """The true state of K teams after a step, world frame (each team's), SI units.

    Per agent, (K, M, ...) with zero rows for absent agents (`mask`): position (3) base COM, m;
    quaternion (4) base attitude (x, y, z, w); rotation (3, 3) world <- base; linear_velocity (3),
    angular_velocity (3) world axes, m/s, rad/s; joint_position, joint_velocity (2) rad, rad/s;
    gripper_position (3), gripper_rotation (3, 3) world <- gripper, gripper_linear_velocity,
    gripper_angular_velocity (3) world axes. Per team: payload_position (K, 3) payload-frame origin,
    payload_rotation (K, 3, 3) world <- payload, payload_com (K, 3), payload_linear_velocity (COM)
    and payload_angular_velocity (K, 3) world axes; finite (K,) whether every value read is finite.
    """

    position: np.ndarray
    quaternion: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    joint_position: np.ndarray
    joint_velocity: np.ndarray
    gripper_position: np.ndarray
    gripper_rotation: np.ndarray
    gripper_linear_velocity: np.ndarray
    gripper_angular_velocity: np.ndarray
    payload_position: np.ndarray
    payload_rotation: np.ndarray
    payload_com: np.ndarray
    payload_linear_velocity: np.ndarray
    payload_angular_velocity: np.ndarray
    finite: np.ndarray

    def team(self, k: int, n: int) -> TeamState:
        """Team k's `TeamState` (its n agents; views, not copies)."""
        return TeamState(*(getattr(self, f.name)[k, :n] for f in dataclasses.fields(TeamState)))

    def payload(self, k: int) -> PayloadState:
        """Team k's `PayloadState` (views)."""
        return PayloadState(self.payload_position[k], self.payload_rotation[k], self.payload_com[k],
                            self.payload_linear_velocity[k], self.payload_angular_velocity[k])


# quat_to_matrix: entry k of R (row-major) is K[k] (q_a q_b + S[k] q_c q_d), plus 1 on the
# diagonal, with (a, b) = _QA[k], (c, d) = _QB[k] as flat indices 4 a + b of q q^T
_QA = np.array([5, 1, 2, 1, 0, 6, 2, 6, 0])      # yy, xy, xz, xy, xx, yz, xz, yz, xx
_QB = np.array([10, 11, 7, 11, 10, 3, 7, 3, 5])  # zz, zw, yw, zw, zz, xw, yw, xw, yy
_QS = np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])
_QK = np.array([-2.0, 2.0, 2.0, 2.0, -2.0, 2.0, 2.0, 2.0, -2.0])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations of (..., 4) unit quaternions (x, y, z, w); each one's numbers do not
    depend on the batch around it."""
    f = q.reshape(-1, 4)
    outer = (f[:, :, None] * f[:, None, :]).reshape(-1, 16)
    r = _QK * (outer[:, _QA] + _QS * outer[:, _QB])
    r[:, ::4] += 1.0
    return r.reshape(q.shape[:-1] + (3, 3))


def matvec(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """r @ v for stacks (..., 3, 3) and (..., 3) (numpy's matmul: each product's numbers are the
    same whatever the stack's size, tests/test_vector_env.py)."""
    return (r @ v[..., None])[..., 0]


def tmatvec(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """r^T @ v for stacks (..., 3, 3) and (..., 3)."""
    return (v[..., None, :] @ r)[..., 0, :]


matmul = np.matmul


def state_from_rows(links: np.ndarray, joints: np.ndarray, payload: np.ndarray, m: int, origins: np.ndarray,
                    com_offset: np.ndarray, axes_t: np.ndarray, mask: np.ndarray | None) -> BatchState:
    """`BatchState` of K teams from `World.raw_rows`' values stacked: links (K 2M, 13), joints
    (K M nj, 2), payload (K, 13); origins (K, 3) the slot origins, com_offset (K, 3) and axes_t
    (K, 3, 3) each payload's COM (payload frame) and principal axes transposed; mask (K, M) the
    present agents (None: all)."""
    k = len(payload)
    links = links.reshape(k, 2 * m, 13)
    joints = joints.reshape(k, m, -1, 2)
    finite = np.isfinite(links).all(axis=(1, 2)) & np.isfinite(joints).all(axis=(1, 2, 3)) \
        & np.isfinite(payload).all(axis=1)
    origin = origins[:, None, :]
    pos, gp, com = links[:, :m, 0:3] - origin, links[:, m:, 0:3] - origin, payload[:, 0:3] - origins
    quats = np.concatenate([links[:, :, 3:7], payload[:, None, 3:7]], axis=1)
    rot = quat_to_matrix(quats)  # bases, grippers, payload inertial frame
    if mask is not None:  # absent agents: zero rows (not minus the slot origin; zero quaternions give I)
        rot[:, :2 * m] *= np.concatenate([mask, mask], axis=1)[:, :, None, None]
        pos *= mask[:, :, None]
        gp *= mask[:, :, None]
    prot = rot[:, 2 * m] @ axes_t  # world <- payload = (world <- inertial) principal_axes^T
    ppos = com - matvec(prot, com_offset)
    return BatchState(pos, links[:, :m, 3:7], rot[:, :m], links[:, :m, 7:10], links[:, :m, 10:13],
                      joints[..., 0], joints[..., 1], gp, rot[:, m:2 * m], links[:, m:, 7:10], links[:, m:, 10:13],
                      ppos, prot, com, payload[:, 7:10], payload[:, 10:13], finite)


def team_state_of(world: World) -> TeamState:
    """One world's `TeamState` read now (slot-relative)."""
    rows, joints, payload = world.raw_rows()
    st = state_from_rows(np.array(rows), np.array(joints), np.array(payload)[None], world.n_agents,
                         world.origin[None], world.payload_body.com[None], world.payload_body.principal_axes.T[None],
                         None)
    return st.team(0, world.n_agents)


class TeamBatch:
    """K teams in shared PyBullet clients (module docstring).

    Args:
        scenarios: K scenarios, one per team (the same object K times for a uniform batch).
        grasp: "tree" or "constraint" (`sim/world.py`).
        physics_hz, control_hz: as `World`.
        teams_per_client: teams per PyBullet client, 1 to 256.
        gui: team 0's client opens PyBullet's GUI (K = 1 only).
        visuals: the clients build visual shapes (`PhysicsClient`); False where nothing renders.
        pad_to: M, the agent slots of the state arrays (default: the largest N).
    """

    def __init__(self, scenarios: list[Scenario], grasp: str = "tree", physics_hz: float = 240.0,
                 control_hz: float = 120.0, teams_per_client: int = 16, gui: bool = False,
                 vehicle: VehicleParams | None = None, pad_to: int | None = None, visuals: bool = True):
        if grasp not in GRASP_MODELS:
            raise ValueError(f"grasp must be one of {GRASP_MODELS}, currently {grasp!r}")
        if (isinstance(teams_per_client, bool) or not isinstance(teams_per_client, numbers.Integral)
                or not 1 <= teams_per_client <= MAX_TEAMS_PER_CLIENT):
            raise ValueError(f"teams_per_client must be an integer in [1, {MAX_TEAMS_PER_CLIENT}], "
                             f"currently {teams_per_client!r}")
        if not scenarios:
            raise ValueError("a TeamBatch needs at least one scenario")
        if gui and len(scenarios) > 1:
            raise ValueError(f"the GUI shows one team; this batch has {len(scenarios)}")
        self.grasp, self.teams_per_client = grasp, int(teams_per_client)
        self.physics_hz, self.control_hz = float(physics_hz), float(control_hz)
        self.vehicle = vehicle or load_vehicle()
        self.num_teams = len(scenarios)
        self.n_max = int(pad_to if pad_to is not None else max(s.n_agents for s in scenarios))
        self.clients: list[PhysicsClient] = []
        self.worlds: list[World] = []
        self._wrenched = False  # some world holds a payload_wrench
        try:
            for k, scenario in enumerate(scenarios):
                slot = k % self.teams_per_client
                if slot == 0:
                    self.clients.append(PhysicsClient(1.0 / self.physics_hz, gui=gui, visuals=visuals))
                self.worlds.append(self._world(scenario, k))
        except Exception:
            self.close()
            raise
        w0 = self.worlds[0]
        self.substeps, self.dt, self.physics_dt = w0.substeps, w0.dt, w0.physics_dt
        self._refresh()

    def _world(self, scenario: Scenario, k: int) -> World:
        return make_world(scenario, self.grasp, physics_hz=self.physics_hz, control_hz=self.control_hz,
                          vehicle=self.vehicle, client=self.clients[k // self.teams_per_client],
                          slot=k % self.teams_per_client)

    def _refresh(self) -> None:
        """Per-team constants after a team is (re)built: the agent counts, the slot origins and
        each payload's COM offset and principal axes (for the payload pose)."""
        self.n_agents = np.array([w.n_agents for w in self.worlds])
        if self.n_agents.max() > self.n_max:
            raise ValueError(f"a team has {self.n_agents.max()} agents, more than the batch's {self.n_max} slots")
        self.mask = np.arange(self.n_max)[None, :] < self.n_agents[:, None]  # (K, M)
        self.origins = np.array([w.origin for w in self.worlds])  # (K, 3)
        self._com = np.array([w.payload_body.com for w in self.worlds])  # (K, 3), payload frame
        self._axes_t = np.array([w.payload_body.principal_axes.T for w in self.worlds])  # (K, 3, 3)
        self._uniform = bool(np.all(self.n_agents == self.n_max))

    def rebuild(self, k: int, scenario: Scenario) -> None:
        """Replace team k by a team of `scenario` in the same slot (the randomised family's new draw)."""
        old = self.worlds[k]
        old.close()
        self.worlds[k] = self._world(scenario, k)
        self._refresh()

    # ------------------------------------------------------------------ run
    def step(self, force: np.ndarray, torque: np.ndarray, joint_torque: np.ndarray, force_in_world: bool,
             reset: np.ndarray | None = None, payload_wrench: np.ndarray | None = None) -> None:
        """One control period of every team: force, torque (K, M, 3) and joint_torque (K, M, 2) as
        `Actuation`'s, held over the substeps. Teams with `reset[k]` take no actuation and are put
        back to their initial configuration after the substeps (the physics steps them with the
        others meanwhile; the reset overwrites all of it). payload_wrench (K, 6): an external force
        and torque on each payload's COM, world axes (`World.payload_wrench`), or None."""
        live = [k for k in range(self.num_teams) if reset is None or not reset[k]]
        worlds = [self.worlds[k] for k in live]
        fl, tl, jl = force.tolist(), torque.tolist(), joint_torque.tolist()  # Python floats, once
        if payload_wrench is not None or self._wrenched:
            rows, on = (payload_wrench.tolist(), set(live)) if payload_wrench is not None else (None, ())
            for k, w in enumerate(self.worlds):
                w.payload_wrench = rows[k] if k in on else None
            self._wrenched = payload_wrench is not None
        for k, w in zip(live, worlds):
            n = w.n_agents
            w.begin_lists(Actuation(force[k, :n], torque[k, :n], joint_torque[k, :n], force_in_world),
                          fl[k][:n], tl[k][:n], jl[k][:n])
        for i in range(self.substeps):
            for w in worlds:
                w.apply_substep(i == 0)
            for c in self.clients:
                c.step()
            for w in worlds:
                w.end_substep()
        for w in worlds:
            w.finish_step()
        if reset is not None:
            for k in np.flatnonzero(reset):
                self.worlds[k].reset()

    def reset(self, teams) -> None:
        """Put teams (indices) back to their initial configuration, without stepping the physics."""
        for k in teams:
            self.worlds[k].reset()

    def record_grasp_wrench(self, on: bool) -> None:
        for w in self.worlds:
            w.record_grasp_wrench(on)

    # ------------------------------------------------------------------ read
    def read(self) -> BatchState:
        """Every team's state now (`BatchState`)."""
        rows, joints, payload = [], [], []
        for w in self.worlds:
            r, j, pl = w.raw_rows(self.n_max)
            rows += r
            joints += j
            payload.append(pl)
        flat = itertools.chain.from_iterable  # np.fromiter of the flattened tuples: 2-3x np.array's speed
        links = np.fromiter(flat(rows), float, 13 * len(rows))
        joint_values = np.fromiter(flat(joints), float, 2 * len(joints))
        payload_values = np.fromiter(flat(payload), float, 13 * len(payload)).reshape(len(payload), 13)
        return state_from_rows(links, joint_values, payload_values, self.n_max, self.origins, self._com,
                               self._axes_t, None if self._uniform else self.mask)

    def close(self) -> None:
        for w in self.worlds:
            w.close()
        for c in self.clients:
            c.close()
