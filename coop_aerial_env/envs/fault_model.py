"""The faults and disturbances of `sim/faults.py` applied over a batch of K teams (`envs/core.py`).

`FaultModel` holds, per team, a random generator of its own - derived at every reset from the state
of the team's episode generator (read, not advanced), so the noise and odometry streams are those
of a run without faults, a seed reproduces everything, and a copy (which replays its episode with
a new generator of the same state, `envs/lifecycle.py`) draws what the original draws - and the state the faults carry
(rotor lags, the messages each receiver holds, frozen sensor values, the gust filters, the
payload's current mass). The core calls it at four places of a step, each a no-op while no fault
is active: the rotor thrusts (`rotor_thrusts`), the external forces before the physics
(`external`), the measurements (`measure`) and the messages (`deliver`). Arrays over the batch are
(K, M, ...) as in the core; world axes, SI units.
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.sim.faults import (AIR_DENSITY, CHANNELS, PAYLOAD_DRAG_COEFFICIENT, RANDOMIZE_KEYS,
                                        VEHICLE_DRAG_AREA, Disturbances, DrydenGusts)
from coop_aerial_env.sim.rotations import cross3
from coop_aerial_env.sim.vehicle import GRAVITY

_FAULT_TAG = 0x0FA17  # mixed into the faults' seed: a stream apart from the episode's


def _payload_areas(scenario) -> np.ndarray:
    """(3,) projected areas of the payload along its x, y, z axes, m^2 (the footprint's extents)."""
    spec = scenario.payload
    poly = spec.footprint()
    x0, y0 = poly.min(axis=0)
    x1, y1 = poly.max(axis=0)
    xs, ys = poly[:, 0], poly[:, 1]
    area = 0.5 * abs(float(np.dot(xs, np.roll(ys, -1)) - np.dot(ys, np.roll(xs, -1))))
    return np.array([(y1 - y0) * spec.thickness, (x1 - x0) * spec.thickness, area])


class FaultModel:
    """Faults and disturbances of K teams (module docstring).

    Args:
        faults: the parsed `Fault`s (every team's).
        disturbances: the parsed `Disturbances` or None.
        n_teams, m: K and M (agent slots); n_agents (K,); dt: the control period, s.
        scenarios: each team's `Scenario` (payload mass, COM, areas).
    """

    def __init__(self, faults: tuple, disturbances: Disturbances | None, n_teams: int, m: int,
                 n_agents: np.ndarray, dt: float, scenarios: list):
        self.faults, self.dist = tuple(faults), disturbances or Disturbances()
        self.k, self.m, self.dt = n_teams, m, dt
        self.n_agents = np.asarray(n_agents)
        self.rngs = [np.random.default_rng(_FAULT_TAG) for _ in range(n_teams)]
        self.by_kind = {kind: [f for f in self.faults if f.kind == kind] for kind in
                        ("rotor", "comm", "sensor", "payload_mass", "actuator")}
        self.set_scenarios(scenarios)
        wind = np.asarray(self.dist.wind, dtype=float)
        self.wind_steady = wind
        self.gusts = DrydenGusts(self.dist.gusts, wind, dt) if self.dist.gusts > 0 else None
        self._gust_state: list = [None] * n_teams
        self.wind = np.zeros((n_teams, 3))          # the wind velocity of the last step, world, m/s
        self.wind_force = np.zeros((n_teams, m, 3))  # on the vehicles, N
        self.payload_force = np.zeros((n_teams, 3))  # on the payload, N
        self.efficiency = np.ones((n_teams, m, 4))
        self._lag = np.full((n_teams, m, 4), np.nan)  # rotor thrust states (actuator lag), N
        self._lag_on = np.zeros((n_teams, m), dtype=bool)
        # each team's mass steps of this episode, aligned with by_kind["payload_mass"]: the fixed ones, the
        # drawn ones as drawn at its reset (None: a drawn step that does not happen in this episode)
        self._mass_draws = [[None if f.drawn else f for f in self.by_kind["payload_mass"]] for _ in range(n_teams)]
        self.mass_active = np.zeros(n_teams, dtype=bool)
        self._mass_set: list = [None] * n_teams  # the payload mass PyBullet has (None: the scenario's)
        # domain randomisation: per agent (mass, inertia, thrust, arm_mass) factors of this episode
        r = self.dist.randomization
        self._half_ranges = np.array([r.get(key, 0.0) for key in RANDOMIZE_KEYS])
        self.vehicle_factors = np.ones((n_teams, m, 4))
        # comm: the message each receiver holds from each sender, and the recent messages sent
        self._delays = 0
        for f in self.by_kind["comm"]:
            self._delays = max(self._delays, int(round(f.delay / dt)))
        self._sent = None      # (_delays + 1, K, M, 8): the last messages sent, oldest first
        self._held = None      # (K, M receiver, M sender, 8)
        self._frozen = np.zeros((n_teams, m, 2, 8))  # sensor dropout: the last measurements

    def set_scenarios(self, scenarios: list) -> None:
        self.scenarios = list(scenarios)
        self.payload_mass = np.array([float(s.payload.mass) for s in scenarios])
        self.payload_com = np.array([np.asarray(s.payload.com, dtype=float) for s in scenarios])
        self.payload_areas = np.array([_payload_areas(s) for s in scenarios])

    # ------------------------------------------------------------ episodes
    def reseed(self, k: int, episode_rng: np.random.Generator) -> None:
        """Team k's fault generator for the episode it starts: seeded from the episode generator's
        state, which reading does not advance (its state, not the object: a copy's replay has
        another object in the same state)."""
        st = episode_rng.bit_generator.state
        words = [_FAULT_TAG]
        for v in st["state"].values():
            if isinstance(v, (int, np.integer)):
                words += [int(v) & 0xFFFFFFFF, (int(v) >> 32) & 0xFFFFFFFF, (int(v) >> 64) & 0xFFFFFFFF,
                          (int(v) >> 96) & 0xFFFFFFFF]
        self.rngs[k] = np.random.default_rng(words)

    def reset(self, k: int, world) -> None:
        """Team k starts an episode: every fault's state back to nominal (the payload's mass too)."""
        if self._mass_set[k] is not None:
            world.set_payload_mass(None)
        self.mass_active[k], self._mass_set[k] = False, None
        self._lag_on[k] = False
        self._lag[k] = np.nan
        self.efficiency[k] = 1.0
        self.wind[k], self.wind_force[k], self.payload_force[k] = 0.0, 0.0, 0.0
        self._gust_state[k] = None
        if self._half_ranges.any():  # new vehicles: their factors drawn, PyBullet's links changed
            n = int(self.n_agents[k])
            f = 1.0 + self.rngs[k].uniform(-1.0, 1.0, (n, 4)) * self._half_ranges
            self.vehicle_factors[k] = 1.0
            self.vehicle_factors[k, :n] = f
            world.set_vehicle_dynamics(f[:, [0, 1, 3]])
        if any(f.drawn for f in self.by_kind["payload_mass"]):  # this episode's mass steps (after the vehicles)
            self._mass_draws[k] = [f.draw(self.rngs[k]) for f in self.by_kind["payload_mass"]]

    def _mass_faults(self, k: int) -> list:
        """Team k's mass steps of this episode (those that happen)."""
        return [f for f in self._mass_draws[k] if f is not None]

    # ------------------------------------------------------------ actuation
    def rotor_thrusts(self, rotors: np.ndarray, steps: np.ndarray, max_thrust: float) -> np.ndarray:
        """(K, M, 4) the thrusts the rotors give (N) for the commanded `rotors`, at the steps' start
        times; `efficiency` keeps each rotor's factor."""
        thrust = self._half_ranges[2] > 0
        if not (self.by_kind["rotor"] or self.by_kind["actuator"] or thrust):
            return rotors
        t = steps * self.dt
        eff = np.ones((self.k, self.m, 4))
        for f in self.by_kind["rotor"]:
            on = np.array([f.active(x) for x in t])
            eff[on, f.agent, f.rotor] *= f.efficiency
        self.efficiency = eff
        out = rotors
        if self.by_kind["actuator"]:
            scale = np.ones((self.k, self.m))
            alpha = np.ones((self.k, self.m))
            lagged = np.zeros((self.k, self.m), dtype=bool)
            for f in self.by_kind["actuator"]:
                on = np.array([f.active(x) for x in t])
                scale[on, f.agent] *= 1.0 + f.thrust_error
                if f.lag > 0:
                    lagged[on, f.agent] = True
                    alpha[on, f.agent] = np.minimum(alpha[on, f.agent], 1.0 - np.exp(-self.dt / f.lag))
            # the rotor's thrust state: follows the command while no lag acts (so a lag starts from
            # the thrust of the step before); an episode's first step starts at the command
            fresh = np.isnan(self._lag)
            self._lag[fresh] = rotors[fresh]
            self._lag = np.where(lagged[..., None], self._lag + alpha[..., None] * (rotors - self._lag), rotors)
            self._lag_on = lagged
            if lagged.any() or (scale != 1.0).any():
                out = self._lag * scale[..., None]
        if self.by_kind["rotor"] and (eff != 1.0).any():
            out = out * eff
        if thrust:
            out = out * self.vehicle_factors[..., 2:3]
        return out

    def external(self, state, steps: np.ndarray, world_of) -> tuple:
        """Before the physics of a step: the payload-mass events, and (K, M, 3) forces on the
        vehicles and (K, 6) force and torque on the payload (world axes), from the wind's drag and
        a shifted COM's gravity moment; (None, None) when nothing acts."""
        t = steps * self.dt
        vehicle = payload = None
        for k in range(self.k) if self.by_kind["payload_mass"] else ():  # mass steps: where one starts or ends
            want = any(f.active(t[k]) for f in self._mass_faults(k))
            mass = self.current_mass(k, t[k]) if want else None
            if mass != self._mass_set[k]:
                world_of(k).set_payload_mass(mass)
                self.mass_active[k], self._mass_set[k] = want, mass
        if self.dist.windy:
            windy = t >= self.dist.start
            wind = np.zeros((self.k, 3))
            for k in np.flatnonzero(windy):
                wind[k] = self.wind_steady
                if self.gusts is not None:
                    if self._gust_state[k] is None:
                        self._gust_state[k] = self.gusts.initial(self.rngs[k])
                    wind[k] = wind[k] + self.gusts.advance(self._gust_state[k], self.rngs[k])
            self.wind = wind
            if windy.any():
                rel = wind[:, None, :] - state.linear_velocity
                speed = np.sqrt((rel * rel).sum(axis=2, keepdims=True))
                vehicle = (0.5 * AIR_DENSITY * VEHICLE_DRAG_AREA) * speed * rel
                vehicle[~windy] = 0.0
                prel = wind - state.payload_linear_velocity
                pspeed = np.sqrt((prel * prel).sum(axis=1, keepdims=True))
                r = state.payload_rotation
                local = (prel[:, None, :] @ r)[:, 0, :] * self.payload_areas  # payload axes, times areas
                pf = (0.5 * AIR_DENSITY * PAYLOAD_DRAG_COEFFICIENT) * pspeed * (r @ local[..., None])[..., 0]
                pf[~windy] = 0.0
                payload = np.zeros((self.k, 6))
                payload[:, 0:3] = pf
                self.wind_force, self.payload_force = vehicle.copy(), pf.copy()
        if self.mass_active.any():
            for k in np.flatnonzero(self.mass_active):
                com = self.current_com(k, t[k])
                shift = com - self.payload_com[k]
                if np.any(shift):
                    if payload is None:
                        payload = np.zeros((self.k, 6))
                    weight = np.array([0.0, 0.0, -GRAVITY * self.current_mass(k, t[k])])
                    arm = state.payload_rotation[k] @ shift
                    payload[k, 3:6] = cross3(arm, weight)
        return vehicle, payload

    def current_mass(self, k: int, t: float) -> float:
        return float(self.payload_mass[k] + sum(f.delta for f in self._mass_faults(k) if f.active(t)))

    def current_com(self, k: int, t: float) -> np.ndarray:
        com = self.payload_com[k]
        for f in self._mass_faults(k):
            if f.active(t) and f.com is not None:
                com = np.asarray(f.com, dtype=float)
        return com

    # ------------------------------------------------------------ measurements and messages
    def measure(self, qm: np.ndarray, qdm: np.ndarray, steps: np.ndarray, teams: np.ndarray) -> None:
        """Sensor faults on the measurements (K, M, 8) q and qdot, in place, for `teams` (K,) bool."""
        faults = self.by_kind["sensor"]
        if not faults:
            return
        t = steps * self.dt
        frozen = self._frozen
        for f in faults:
            which, sl = CHANNELS[f.channel]
            target = qm if which == 0 else qdm
            for k in np.flatnonzero(teams):
                if f.agent >= self.n_agents[k] or not f.active(t[k]):
                    continue
                rng = self.rngs[k]
                width = sl.stop - sl.start
                if f.mode == "outliers":
                    hit = rng.random(width) < f.rate
                    sign = np.where(rng.random(width) < 0.5, -1.0, 1.0)
                    target[k, f.agent, sl] += hit * sign * f.scale
                else:
                    hold = f.rate >= 1.0 or rng.random() < f.rate
                    if hold and t[k] > f.start - 1e-12 and steps[k] > 0:
                        target[k, f.agent, sl] = frozen[k, f.agent, which, sl]
        for k in np.flatnonzero(teams):
            frozen[k, :, 0], frozen[k, :, 1] = qm[k], qdm[k]

    def deliver(self, comm: np.ndarray, steps: np.ndarray, fresh: np.ndarray, teams: np.ndarray) -> np.ndarray:
        """(K, M receiver, M sender, 8): the message each receiver holds after this step, from
        `comm` (K, M, 8) just sent; `fresh` (K,) teams starting an episode (they receive
        everything at once), `teams` (K,) the teams updated (others keep their state)."""
        k_, m = self.k, self.m
        if self._held is None:
            self._held = np.broadcast_to(comm[:, None], (k_, m, m, 8)).copy()
            self._sent = np.broadcast_to(comm, (self._delays + 1, k_, m, 8)).copy()
        rows = np.flatnonzero(teams)
        self._sent[:-1, rows] = self._sent[1:, rows]
        self._sent[-1, rows] = comm[rows]
        for k in np.flatnonzero(fresh & teams):  # a new episode: no message is late or lost yet
            self._sent[:, k] = comm[k]
            self._held[k] = comm[k][None]
        t = steps * self.dt
        for k in np.flatnonzero(teams & ~fresh):
            cand = np.broadcast_to(comm[k][None], (m, m, 8)).copy()
            drop = np.zeros(m)
            for f in self.by_kind["comm"]:
                if not f.active(t[k]):
                    continue
                senders = range(m) if f.agent is None else [f.agent]
                d = int(round(f.delay / self.dt))
                for j in senders:
                    if d:
                        cand[:, j] = self._sent[-1 - d, k, j]
                    drop[j] = 1.0 - (1.0 - drop[j]) * (1.0 - f.drop)
            if drop.any():
                lost = self.rngs[k].random((m, m)) < drop[None, :]
                cand[lost] = self._held[k][lost]
            self._held[k] = cand
        return self._held

    # ------------------------------------------------------------ truth and infos
    def truth(self, k: int, step: int, n: int) -> dict:
        """Team k's fields of the ground truth at step `step` (its n agents): payload_mass and
        payload_com_offset (after a mass step), rotor_efficiency (n, 4), wind (3,) m/s, wind_force
        (n, 3) and payload_wind_force (3,) N, world."""
        t = step * self.dt
        out = {"rotor_efficiency": self.efficiency[k, :n].copy(), "wind": self.wind[k].copy(),
               "vehicle_factors": self.vehicle_factors[k, :n].copy(),
               "wind_force": self.wind_force[k, :n].copy(), "payload_wind_force": self.payload_force[k].copy()}
        if any(f.active(t) for f in self._mass_faults(k)):
            out["payload_mass"] = self.current_mass(k, t)
            out["payload_com_offset"] = self.current_com(k, t).copy()
        return out

    def active(self, k: int, step: int, n: int) -> list:
        """Per agent of team k, the faults active at step `step` (dicts: kind, since, keys), the
        disturbances as kind "wind"."""
        t = step * self.dt
        out = [[] for _ in range(n)]
        draws = iter(self._mass_draws[k])
        for f in (next(draws) if f.kind == "payload_mass" else f for f in self.faults):  # mass steps as drawn
            if f is not None and f.active(t):
                d = f.describe()
                for i in (range(n) if f.agent is None else [f.agent] if f.agent < n else []):
                    out[i].append(d)
        if self._half_ranges.any():
            for i in range(n):
                out[i].append({"kind": "randomize", "since": 0.0,
                               **dict(zip(RANDOMIZE_KEYS, self.vehicle_factors[k, i].tolist()))})
        if self.dist.windy and t >= self.dist.start:
            d = {"kind": "wind", "since": self.dist.start, "wind": list(self.dist.wind), "gusts": self.dist.gusts}
            for i in range(n):
                out[i].append(d)
        return out


__all__ = ["FaultModel"]
