"""Faults, disturbances and domain randomisation: what they are, their keys, their validation.

Every one is off by default. They come from the env's constructor (`disturbances={...}`,
`faults=[{...}, ...]`) or from the scenario file (a `[disturbances]` table and a `[[faults]]` array
of tables, the same keys; the constructor's, when given, replace the file's). Every key and value
is checked here; a `FaultError` (a ValueError) names the bad key or value, e.g.
`faults[1].efficiency must be in [0, 1], currently 1.5`. The env core applies them
(`FaultModel`, `envs/core.py`); docs/faults.md has the physics and the measured effects.

Times are the env's clock: a fault acts on the control steps whose time t (s, t = step index x dt
at the step's start for the actuation, at the measurement for the sensors and messages) lies in
[start, end) (end omitted: to the episode's end). A run with a fault is bit for bit the run without
it before `start` (tests/test_faults.py).

## Disturbances (`disturbances={...}`, `[disturbances]`)

| key | type | default | meaning |
|---|---|---|---|
| wind | 3 numbers | none | steady wind, m/s, world frame |
| gusts | number >= 0 | 0 | turbulence intensity sigma_u = sigma_v (m/s, rms); Dryden model below |
| start | number >= 0 | 0 | s, when the wind and gusts begin |
| randomize | table | none | domain randomisation of the vehicles, drawn per agent at every reset: relative half-ranges `mass` (base mass), `inertia` (every link's inertia, on top of its mass factor), `thrust` (the rotors' thrust constant; `thrust` mode), `arm_mass` (the arm links' masses), each in [0, 0.5]: factor uniform in [1 - r, 1 + r] |

Wind acts as quadratic aerodynamic drag on every vehicle and on the payload, F = 1/2 rho |v_rel|
(C_d A) v_rel with v_rel = wind - body velocity (world), rho = `AIR_DENSITY`; vehicles:
C_d A = `VEHICLE_DRAG_AREA` in every direction; the payload: C_d = `PAYLOAD_DRAG_COEFFICIENT` on
its projected areas along its own axes (x, y: thickness x extent; z: footprint area). The force is
computed from the state at the start of each control step and held over its substeps, at the
bodies' COMs (no aerodynamic moment).

Gusts: the Dryden turbulence model of MIL-F-8785C (low altitude, taken at its floor h = 10 ft =
3.05 m: L_w = 3.05 m, L_u = L_v = 23.0 m, sigma_w = 0.51 sigma_u) with the spectra

    Phi_u(w) = sigma_u^2 2 L_u / (pi V) / (1 + (L_u w / V)^2)
    Phi_v(w) = sigma_v^2 L_v / (pi V) (1 + 3 (L_v w / V)^2) / (1 + (L_v w / V)^2)^2   (w likewise)

(w in rad/s, one-sided), V = max(|wind|, `DRYDEN_MIN_AIRSPEED`) the speed at which the frozen
turbulence passes the team; u along the steady wind (x if none), v across it horizontally, w up.
Each component is the exact discrete-time sample of its shaping filter at the control rate (the
filter's state-space form, discretised with its noise covariance by Van Loan's method), started
from its stationary distribution: the samples have the spectrum's variance and correlation
exactly. One gust velocity per team (the field is taken uniform over the team's ~2 m, small against
L_u).

## Faults (`faults=[{...}]`, `[[faults]]`): `kind`, `start` (s, default 0), `end` (s, optional), and

| kind | keys | meaning |
|---|---|---|
| `rotor` | agent, rotor (0-3, front-left, front-right, rear-right, rear-left), efficiency in [0, 1] | that rotor gives efficiency x its commanded thrust (0: lost) |
| `comm` | agent (optional: every link), drop in [0, 1], delay (s, 0-1) | the messages agent `agent` sends (its `others` entries at every receiver) are lost with probability `drop` per step and/or arrive `delay` s late; a receiver keeps the last message it got |
| `sensor` | agent, channel, mode `"dropout"` or `"outliers"`, rate in [0, 1], scale (> 0, outliers) | on `channel` of the agent's measurements (`CHANNELS`): dropout holds the last value (each step with probability `rate`, default 1: frozen), outliers add +-`scale` to each component with probability `rate` per step |
| `payload_mass` | delta (kg), com (3 numbers, optional), probability (optional) | the payload gains `delta` kg (negative: loses) at `start`; its COM moves to `com` (payload frame, m; default unchanged). Drawn per episode (training through faults): `delta` and/or `start` given as a range `[low, high]` are drawn uniformly at every reset, and the step happens in an episode with `probability` (default 1) |
| `actuator` | agent, lag (s, >= 0), thrust_error (> -1) | every rotor of the agent follows its command through a first-order lag of time constant `lag` and gives (1 + thrust_error) x that thrust |

A drawn mass step is drawn from the team's fault generator at each reset (after the vehicles'
randomisation), so a seed reproduces it; the infos' `faults` and the ground truth show the drawn
values. An episode whose draw gave no step, or a step of `delta` at `start`, is bit for bit the
episode of the fixed fault with those values (tests/test_faults_drawn.py).

`rotor` and `actuator` need `action_mode="thrust"` (the `wrench` mode has no rotors). The
observation's `tau_applied` stays the commanded input (what the agent believes it applied); the
ground truth has the thrusts the rotors gave (`rotor_thrust`), the efficiencies, the wind and its
forces and, after a mass step, the new `payload_mass` and `payload_com_offset`. The mass step is
exact in mass, weight and inertia (scaled with the mass); a COM shift acts through its gravity
moment (the weight applied at the new COM), not through the inertia's change of reference point.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np

FAULT_KINDS = ("rotor", "comm", "sensor", "payload_mass", "actuator")
SENSOR_MODES = ("dropout", "outliers")
# a channel of the measurements: (0 = q, 1 = qdot; its components)
CHANNELS = {"position": (0, slice(0, 3)), "attitude": (0, slice(3, 6)), "joints": (0, slice(6, 8)),
            "velocity": (1, slice(0, 3)), "attitude_rate": (1, slice(3, 6)), "joint_rates": (1, slice(6, 8))}
RANDOMIZE_KEYS = ("mass", "inertia", "thrust", "arm_mass")
MAX_RANDOMIZE = 0.5
MAX_DELAY = 1.0              # s
MAX_WIND = 30.0              # m/s, per component
MAX_GUSTS = 10.0             # m/s rms
N_ROTORS = 4

AIR_DENSITY = 1.225          # kg/m^3, ISA sea level
VEHICLE_DRAG_AREA = 0.05     # m^2, C_d A of one vehicle (quadrotor frame, rotors, arm), every direction
PAYLOAD_DRAG_COEFFICIENT = 1.2  # flat plate
DRYDEN_ALTITUDE = 3.048      # m (10 ft, MIL-F-8785C's low-altitude floor)
DRYDEN_MIN_AIRSPEED = 1.0    # m/s


class FaultError(ValueError):
    """A fault or disturbance that cannot be applied; the message names the key and value."""


_COMMON = {"kind", "start", "end"}
_KEYS = {
    "rotor": ({"agent", "rotor", "efficiency"}, {"agent", "rotor", "efficiency"}),
    "comm": ({"agent", "drop", "delay"}, set()),
    "sensor": ({"agent", "channel", "mode", "rate", "scale"}, {"agent", "channel", "mode"}),
    "payload_mass": ({"delta", "com", "probability"}, {"delta"}),
    "actuator": ({"agent", "lag", "thrust_error"}, {"agent"}),
}
_DISTURBANCE_KEYS = {"wind", "gusts", "start", "randomize"}


@dataclasses.dataclass(frozen=True)
class Fault:
    """One fault (module docstring's table). agent None: every agent (comm only)."""

    kind: str
    start: float = 0.0
    end: float | None = None
    agent: int | None = None
    rotor: int | None = None
    efficiency: float = 1.0
    drop: float = 0.0
    delay: float = 0.0
    channel: str | None = None
    mode: str | None = None
    rate: float = 1.0
    scale: float = 0.0
    delta: float = 0.0
    com: tuple | None = None
    lag: float = 0.0
    thrust_error: float = 0.0
    probability: float = 1.0   # payload_mass: the chance the step happens in an episode
    delta_range: tuple | None = None  # payload_mass: (low, high) kg, drawn per episode
    start_range: tuple | None = None  # payload_mass: (low, high) s, drawn per episode
    source: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)  # the table given

    def active(self, t: float) -> bool:
        return self.start <= t and (self.end is None or t < self.end)

    @property
    def drawn(self) -> bool:
        """True for a fault drawn per episode (a range or a probability below 1): `draw` it."""
        return self.delta_range is not None or self.start_range is not None or self.probability < 1.0

    def draw(self, rng: np.random.Generator) -> "Fault | None":
        """This episode's fault: the fixed fault with `delta` and `start` drawn uniformly from their
        ranges, or None when it does not happen (probability). Draws from `rng` in a fixed order
        (occurrence, delta, start) whatever the outcome, so later draws do not depend on it; a fault
        that is not drawn is returned as it is, drawing nothing."""
        if not self.drawn:
            return self
        u, d, s = rng.uniform(), rng.uniform(), rng.uniform()
        if u >= self.probability:
            return None
        delta = self.delta if self.delta_range is None else self.delta_range[0] + d * (self.delta_range[1] - self.delta_range[0])
        start = self.start if self.start_range is None else self.start_range[0] + s * (self.start_range[1] - self.start_range[0])
        return dataclasses.replace(self, delta=float(delta), start=float(start), probability=1.0,
                                   delta_range=None, start_range=None)

    def describe(self) -> dict:
        """The fault's keys and values (the infos' entry): kind, since, and the kind's own keys."""
        keys = sorted((_KEYS[self.kind][0] - {"probability"}) | {"end"})
        d = {"kind": self.kind, "since": self.start}
        for k in keys:
            v = getattr(self, k)
            if v is not None:
                d[k] = list(v) if isinstance(v, tuple) else v
        return d


@dataclasses.dataclass(frozen=True)
class Disturbances:
    """Wind (3,) m/s world, gust intensity m/s, start s, randomize {key: half-range}."""

    wind: tuple = (0.0, 0.0, 0.0)
    gusts: float = 0.0
    start: float = 0.0
    randomize: tuple = ()   # ((key, r), ...)

    @property
    def windy(self) -> bool:
        return any(self.wind) or self.gusts > 0.0

    @property
    def randomization(self) -> dict:
        return dict(self.randomize)

    @property
    def is_empty(self) -> bool:
        return not self.windy and not any(r for _, r in self.randomize)


# ------------------------------------------------------------------ validation
def _number(v, where: str, low=None, high=None, low_open=False) -> float:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
        raise FaultError(f"{where} must be a number, currently {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise FaultError(f"{where} must be finite, currently {v!r}")
    if low is not None and (x < low or (low_open and x == low)):
        raise FaultError(f"{where} must be {'>' if low_open else '>='} {low:g}" +
                         (f" and <= {high:g}" if high is not None else "") + f", currently {v!r}")
    if high is not None and x > high:
        raise FaultError(f"{where} must be <= {high:g}" + (f" and >= {low:g}" if low is not None else "") +
                         f", currently {v!r}")
    return x


def _integer(v, where: str, low: int, high: int) -> int:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral) or not low <= int(v) <= high:
        raise FaultError(f"{where} must be an integer in [{low}, {high}], currently {v!r}")
    return int(v)


def _vector3(v, where: str, bound: float) -> tuple:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise FaultError(f"{where} must be 3 numbers, currently {v!r}") from None
    if isinstance(v, (str, bytes)) or a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(np.abs(a) > bound):
        raise FaultError(f"{where} must be 3 finite numbers within +-{bound:g}, currently {v!r}")
    return tuple(float(x) for x in a)


def parse_fault(raw, where: str, n_agents: int | None = None, payload_mass: float | None = None,
                action_mode: str | None = None) -> Fault:
    """A `Fault` from its table (a dict); `where` names it in errors ("faults[2]"). With `n_agents`,
    `payload_mass` and `action_mode` it is also checked against the env it goes into."""
    if isinstance(raw, Fault):
        raw = raw.source
    if not isinstance(raw, dict):
        raise FaultError(f"{where} must be a table (dict) with a 'kind', currently {raw!r}"[:300])
    kind = raw.get("kind")
    if kind not in FAULT_KINDS:
        raise FaultError(f"{where}.kind must be one of {FAULT_KINDS}, currently {kind!r}")
    allowed, required = _KEYS[kind]
    unknown = set(raw) - allowed - _COMMON
    if unknown:
        raise FaultError(f"{where}: unknown key(s) {sorted(unknown)} for kind {kind!r}; "
                         f"its keys are {sorted(allowed | _COMMON)}")
    missing = required - set(raw)
    if missing:
        raise FaultError(f"{where}: missing key(s) {sorted(missing)} for kind {kind!r}")
    v: dict = {"kind": kind}
    if kind == "payload_mass" and _is_range(raw.get("start")):
        v["start_range"] = _range(raw["start"], f"{where}.start", 0.0)
        v["start"] = v["start_range"][0]
    else:
        v["start"] = _number(raw.get("start", 0.0), f"{where}.start", 0.0)
    if raw.get("end") is not None:
        v["end"] = _number(raw["end"], f"{where}.end", 0.0)
        latest = v["start_range"][1] if "start_range" in v else v["start"]
        if v["end"] <= latest:
            raise FaultError(f"{where}.end must be after start ({latest:g} s), currently {raw['end']!r}")
    if "agent" in raw and raw["agent"] is not None:
        v["agent"] = _integer(raw["agent"], f"{where}.agent", 0, (n_agents or 8) - 1)
    if kind == "rotor":
        v["rotor"] = _integer(raw["rotor"], f"{where}.rotor", 0, N_ROTORS - 1)
        v["efficiency"] = _number(raw["efficiency"], f"{where}.efficiency", 0.0, 1.0)
    elif kind == "comm":
        if "drop" not in raw and "delay" not in raw:
            raise FaultError(f"{where}: a comm fault needs 'drop' and/or 'delay'")
        v["drop"] = _number(raw.get("drop", 0.0), f"{where}.drop", 0.0, 1.0)
        v["delay"] = _number(raw.get("delay", 0.0), f"{where}.delay", 0.0, MAX_DELAY)
    elif kind == "sensor":
        if raw["channel"] not in CHANNELS:
            raise FaultError(f"{where}.channel must be one of {tuple(CHANNELS)}, currently {raw['channel']!r}")
        if raw["mode"] not in SENSOR_MODES:
            raise FaultError(f"{where}.mode must be one of {SENSOR_MODES}, currently {raw['mode']!r}")
        v["channel"], v["mode"] = raw["channel"], raw["mode"]
        v["rate"] = _number(raw.get("rate", 1.0), f"{where}.rate", 0.0, 1.0)
        if raw["mode"] == "outliers":
            if "scale" not in raw or "rate" not in raw:
                raise FaultError(f"{where}: mode 'outliers' needs 'scale' and 'rate'")
            v["scale"] = _number(raw["scale"], f"{where}.scale", 0.0, 1.0e3, low_open=True)
        elif "scale" in raw:
            raise FaultError(f"{where}: 'scale' is for mode 'outliers', not {raw['mode']!r}")
    elif kind == "payload_mass":
        if _is_range(raw["delta"]):
            v["delta_range"] = _range(raw["delta"], f"{where}.delta", -1.0e3, 1.0e3)
            v["delta"] = v["delta_range"][0]
        else:
            v["delta"] = _number(raw["delta"], f"{where}.delta", -1.0e3, 1.0e3)
        if "probability" in raw:
            v["probability"] = _number(raw["probability"], f"{where}.probability", 0.0, 1.0)
        if raw.get("com") is not None:
            v["com"] = _vector3(raw["com"], f"{where}.com", 10.0)
        if payload_mass is not None and payload_mass + v["delta"] < 0.1 * payload_mass:  # the lightest it can be
            raise FaultError(f"{where}.delta {v['delta']:g} kg leaves the {payload_mass:g} kg payload lighter than "
                             f"10 % of its mass")
    elif kind == "actuator":
        if "lag" not in raw and "thrust_error" not in raw:
            raise FaultError(f"{where}: an actuator fault needs 'lag' and/or 'thrust_error'")
        v["lag"] = _number(raw.get("lag", 0.0), f"{where}.lag", 0.0, 10.0)
        v["thrust_error"] = _number(raw.get("thrust_error", 0.0), f"{where}.thrust_error", -1.0, 10.0, low_open=True)
    if kind in ("rotor", "actuator") and action_mode is not None and action_mode != "thrust":
        raise FaultError(f"{where}: a {kind!r} fault acts on rotors, which need action_mode='thrust', "
                         f"currently {action_mode!r}")
    return Fault(**v, source=dict(raw))


def _is_range(v) -> bool:
    return isinstance(v, (list, tuple)) or (isinstance(v, np.ndarray) and v.ndim == 1)


def _range(v, where: str, low: float, high: float | None = None) -> tuple:
    """(low, high) from a 2-list of numbers within [low, high] (high None: no upper bound), low <= high;
    else a FaultError."""
    if len(v) != 2:
        raise FaultError(f"{where} must be a number or a range [low, high], currently {v!r}")
    a, b = (_number(x, f"{where}[{i}]", low, high) for i, x in enumerate(v))
    if b < a:
        raise FaultError(f"{where} must be a range [low, high] with low <= high, currently {v!r}")
    return (a, b)


def parse_faults(raw, where: str = "faults", **context) -> tuple:
    """A tuple of `Fault`s from a list of tables (None or [] -> ())."""
    if raw is None:
        return ()
    if isinstance(raw, (dict, str, bytes)) or not hasattr(raw, "__iter__"):
        raise FaultError(f"{where} must be a list of tables (dicts), currently {raw!r}"[:300])
    return tuple(parse_fault(f, f"{where}[{i}]", **context) for i, f in enumerate(raw))


def parse_disturbances(raw, where: str = "disturbances") -> Disturbances | None:
    """`Disturbances` from a table (None -> None)."""
    if raw is None:
        return None
    if isinstance(raw, Disturbances):
        return raw
    if not isinstance(raw, dict):
        raise FaultError(f"{where} must be a table (dict), currently {raw!r}"[:300])
    unknown = set(raw) - _DISTURBANCE_KEYS
    if unknown:
        raise FaultError(f"{where}: unknown key(s) {sorted(unknown)}; its keys are {sorted(_DISTURBANCE_KEYS)}")
    v: dict = {}
    if "wind" in raw:
        v["wind"] = _vector3(raw["wind"], f"{where}.wind", MAX_WIND)
    if "gusts" in raw:
        v["gusts"] = _number(raw["gusts"], f"{where}.gusts", 0.0, MAX_GUSTS)
    if "start" in raw:
        v["start"] = _number(raw["start"], f"{where}.start", 0.0)
    if "randomize" in raw:
        r = raw["randomize"]
        if not isinstance(r, dict):
            raise FaultError(f"{where}.randomize must be a table of {RANDOMIZE_KEYS}, currently {r!r}"[:300])
        bad = set(r) - set(RANDOMIZE_KEYS)
        if bad:
            raise FaultError(f"{where}.randomize: unknown key(s) {sorted(bad)}; its keys are {list(RANDOMIZE_KEYS)}")
        v["randomize"] = tuple((k, _number(r[k], f"{where}.randomize.{k}", 0.0, MAX_RANDOMIZE))
                               for k in RANDOMIZE_KEYS if k in r)
    return Disturbances(**v)


def check_for_env(faults: tuple, n_agents: int, payload_mass: float, action_mode: str) -> None:
    """Re-check parsed faults against the env they go into (agents, payload mass, action mode)."""
    for i, f in enumerate(faults):
        parse_fault(f, f"faults[{i}]", n_agents=n_agents, payload_mass=payload_mass, action_mode=action_mode)


# ------------------------------------------------------------------ Dryden turbulence
def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small dense matrices)."""
    norm = float(np.abs(a).sum(axis=1).max())
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    b = a / (2.0 ** s)
    out, term = np.eye(len(a)), np.eye(len(a))
    for k in range(1, 24):
        term = term @ b / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def _shaping_filter(length: float, airspeed: float, second_order: bool):
    """(A, B, C): the unit-variance Dryden shaping filter (u: first order; v, w: second order) driven
    by unit-intensity white noise, state-space form."""
    t = length / airspeed
    if not second_order:
        a, b, c = np.array([[-1.0 / t]]), np.array([[1.0]]), np.array([[1.0]])
    else:  # (1 + sqrt(3) T s) / (1 + T s)^2
        a = np.array([[0.0, 1.0], [-1.0 / t ** 2, -2.0 / t]])
        b = np.array([[0.0], [1.0]])
        c = np.array([[1.0 / t ** 2, math.sqrt(3.0) / t]])
    # stationary covariance P: A P + P A^T + B B^T = 0 (solved as a linear system)
    n = len(a)
    lhs = np.kron(np.eye(n), a) + np.kron(a, np.eye(n))
    p = np.linalg.solve(lhs, -(b @ b.T).reshape(-1)).reshape(n, n)
    return a, b, c / math.sqrt(float((c @ p @ c.T)[0, 0])), p


def dryden_discrete(length: float, airspeed: float, dt: float, second_order: bool):
    """The exact discrete-time form of a unit-variance Dryden component at step dt:
    x' = Ad x + L e (e standard normal), y = C x; returns (Ad, L, C, chol of stationary P)."""
    a, b, c, p = _shaping_filter(length, airspeed, second_order)
    n = len(a)
    vl = np.zeros((2 * n, 2 * n))  # Van Loan: expm([[-A, B B^T], [0, A^T]] dt)
    vl[:n, :n], vl[:n, n:], vl[n:, n:] = -a, b @ b.T, a.T
    e = _expm(vl * dt)
    ad = e[n:, n:].T
    qd = ad @ e[:n, n:]
    qd = 0.5 * (qd + qd.T)
    return ad, np.linalg.cholesky(qd + 1e-300 * np.eye(n)), c, np.linalg.cholesky(p)


def dryden_parameters(gusts: float) -> tuple:
    """(L_u, L_v, L_w) m and (sigma_u, sigma_v, sigma_w) m/s at `DRYDEN_ALTITUDE` (MIL-F-8785C)."""
    h_ft = DRYDEN_ALTITUDE / 0.3048
    base = 0.177 + 0.000823 * h_ft
    l_uv = DRYDEN_ALTITUDE / base ** 1.2
    return (l_uv, l_uv, DRYDEN_ALTITUDE), (gusts, gusts, gusts * base ** 0.4)


class DrydenGusts:
    """Gust velocities of K teams (world axes, m/s) from the Dryden filters (module docstring)."""

    def __init__(self, gusts: float, wind: np.ndarray, dt: float):
        speed = float(np.linalg.norm(wind[:2])) if np.any(wind[:2]) else 0.0
        self.airspeed = max(float(np.linalg.norm(wind)), DRYDEN_MIN_AIRSPEED)
        heading = math.atan2(wind[1], wind[0]) if speed > 0 else 0.0
        c, s = math.cos(heading), math.sin(heading)
        self.axes = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # world <- (u, v, w)
        lengths, sigmas = dryden_parameters(gusts)
        self.sigmas = np.array(sigmas)
        self.filters = [dryden_discrete(length, self.airspeed, dt, second_order=(i > 0))
                        for i, length in enumerate(lengths)]

    def initial(self, rng: np.random.Generator) -> list:
        """A state per component drawn from its stationary distribution."""
        return [chol @ rng.standard_normal(len(chol)) for (_, _, _, chol) in self.filters]

    def advance(self, states: list, rng: np.random.Generator) -> np.ndarray:
        """Step the states one dt (in place); the new gust velocity (3,), world axes."""
        out = np.empty(3)
        for i, (ad, lq, c, _) in enumerate(self.filters):
            states[i] = ad @ states[i] + lq @ rng.standard_normal(len(ad))
            out[i] = float((c @ states[i])[0]) * self.sigmas[i]
        return self.axes @ out


__all__ = ["Fault", "Disturbances", "FaultError", "FAULT_KINDS", "CHANNELS", "parse_fault", "parse_faults",
           "parse_disturbances", "check_for_env", "DrydenGusts", "dryden_discrete", "dryden_parameters"]
