"""Scenarios: the payload a team carries and the mission it flies.

A scenario is a `Scenario` (payload + mission). Two are built in, from the paper's Section 5.1
(`two_bar`, `three_triangle`); others come from a TOML file with the keys below. N, the number of
agents, is the number of grasp points (2 to 8); agent i grasps point i; agent 0 leads.

```toml
name = "my_task"
[payload]
grasp_points = [[0.0, 0.4, 0.0], [0.0, -0.4, 0.0]]  # m, payload frame, about the geometric centroid
mass = 0.5              # kg
com = [0.0, -0.2, 0.0]  # m, offset of the centre of mass from the geometric centroid
thickness = 0.03        # m
width = 0.1             # m, only for a two-point bar (its extent across the grasp line)
[mission]
start = [0.0, 0.6, 0.6] # m, world: the payload frame's origin (geometric centroid) at t = 0
goal = [1.2, 1.6, 0.6]  # m, world
speed = 0.1             # m/s per axis, eq. 39 (each axis stops at the goal)
pe_duration = 5.0       # s, persistent-excitation phase before transport
duration = 25.0         # s, episode length
# optional: the PE manoeuvre (eq. 38: yaw swing about the leader's grasp point)
pe_yaw_amplitude = 0.5235987755982988  # rad (30 deg)
pe_frequency = 0.2      # Hz
pe_tilt_amplitude = 0.0 # rad; > 0 adds a swing about a horizontal axis, which makes rho_z observable
```

The payload frame: origin at the geometric centroid (the mean of the grasp points, eq. 19), z up,
grasp points at z = 0 (the paper's flat-surface payload, assumption of Section 4.2). Its footprint
is the convex hull of the grasp points, or a bar of `width` for two points. Bad values are refused
with a `ScenarioError` (a ValueError) that names the file, the key and the value.

Limits (`validate`), each one the env or the physics needs (measured figures: issue 14):

| key | limit | why |
|---|---|---|
| payload.mass | >= `MIN_PAYLOAD_MASS` (0.1 kg) | PyBullet's constraint solver loses the rigid grasp on a payload much lighter than a vehicle (1.9 kg): three_triangle, noise-free baseline, 3 s: worst grasp error 0.21 mm at 0.1 kg, 0.45 mm at 0.05, 3.6 mm at 0.01, 25 mm at 0.001 kg; "grasp_broken" at step 3-5 below 1e-4 kg |
| payload.mass | team thrust >= `MIN_THRUST_MARGIN` (1.3) x the weight of team + payload | N x 4 rotors x max_thrust (`sim/vehicle.py`) must lift everything with a margin for control |
| payload.grasp_points (N >= 3) | RMS distance from their best-fit line >= `MIN_LAYOUT_SPREAD` (5 cm) | the smallest singular value of the centred layout / sqrt(N): the force shares (eqs. 8-10) and the COM across the line divide by it; the footprint must also hold the 4 cm COM block (`sim/payload.py`) |
| payload.thickness | the payload's lowest point >= `FLOOR_CLEARANCE` (5 cm) above the floor at the start, the goal and through the PE tilt | a payload started through the floor is thrown up by the contact solver |
| mission.start, goal | every coordinate within +-`MAX_COORDINATE` (10 km) | 1e9 m: float rounding tilts the team over in 0.2 s; 1e300: NaN reference |
| mission.speed | <= `MAX_SPEED` (2 m/s) | eq. 39 is a velocity step: the baseline flies 2 m/s, tilts past 60 deg at 5 m/s |
| mission.pe_frequency | <= `MAX_PE_FREQUENCY` (1 Hz) | eq. 38's "slow" swing (0.2 Hz): 1 Hz is flown, 2 Hz tilts the team over in 0.5 s; 1e300 Hz: a NaN reference at step 1 |
| mission.duration | <= `MAX_DURATION` (1 h) | the env memoises the reference of every step of an episode (~1 kB each) |
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from coop_aerial_env.sim.faults import Disturbances, FaultError, parse_disturbances, parse_faults
from coop_aerial_env.sim.vehicle import GRAVITY, VehicleParams, load_vehicle

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

MIN_AGENTS, MAX_AGENTS = 2, 8
MIN_THRUST_MARGIN = 1.3  # team max thrust / team-plus-payload weight below which a scenario is refused
VEHICLE_CLEARANCE = 0.4  # m, least distance between two vehicles' base centres at the start
ARM_REACH = 0.2          # m, horizontal distance base COM -> gripper at the nominal arm configuration
MIN_PAYLOAD_MASS = 0.1   # kg (module docstring: the constraint solver's grasp error below it)
MIN_LAYOUT_SPREAD = 0.05  # m, RMS distance of N >= 3 grasp points from their best-fit line
FLOOR_CLEARANCE = 0.05   # m, the payload's lowest point above the floor (the env's payload floor crash height)
MAX_COORDINATE = 1.0e4   # m, |x|, |y|, |z| of mission.start and mission.goal
MAX_SPEED = 2.0          # m/s, mission.speed
MAX_PE_FREQUENCY = 1.0   # Hz, mission.pe_frequency
MAX_DURATION = 3600.0    # s, mission.duration


class ScenarioError(ValueError):
    """A scenario that cannot be built; the message names the offending key."""


@dataclasses.dataclass(frozen=True)
class PayloadSpec:
    """The payload, in its own frame (origin at the geometric centroid, z up). SI units.

    grasp_points: (N, 3) grasp points, m. mass: kg. com: (3,) COM offset from the centroid, m.
    thickness: m. width: m (two-point bar only).
    """

    grasp_points: np.ndarray
    mass: float
    com: np.ndarray
    thickness: float = 0.03
    width: float = 0.1

    @property
    def n_points(self) -> int:
        return len(self.grasp_points)

    def footprint(self) -> np.ndarray:
        """(K, 2) counter-clockwise vertices of the footprint polygon in the payload frame, m."""
        pts = self.grasp_points[:, :2]
        if self.n_points == 2:
            a, b = pts
            u = (b - a) / np.linalg.norm(b - a)
            n = np.array([-u[1], u[0]]) * self.width / 2
            return np.array([a - n, b - n, b + n, a + n])
        return convex_hull(pts)


@dataclasses.dataclass(frozen=True)
class MissionSpec:
    """The mission, in the world frame (= the leader's odometry frame). SI units, rad, Hz."""

    start: np.ndarray
    goal: np.ndarray
    speed: float = 0.1
    pe_duration: float = 5.0
    duration: float = 25.0
    pe_yaw_amplitude: float = math.radians(30.0)
    pe_frequency: float = 0.2
    pe_tilt_amplitude: float = 0.0


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A payload and its mission; `disturbances` and `faults` (`sim/faults.py`: a `Disturbances` or
    None, a tuple of `Fault`s) from the file's `[disturbances]` and `[[faults]]` tables, off by
    default."""

    name: str
    payload: PayloadSpec
    mission: MissionSpec
    disturbances: "Disturbances | None" = None
    faults: tuple = ()

    @property
    def n_agents(self) -> int:
        return self.payload.n_points

    def with_mission(self, **changes) -> "Scenario":
        """A copy with some mission fields replaced (e.g. `pe_tilt_amplitude=0.15`)."""
        return dataclasses.replace(self, mission=dataclasses.replace(self.mission, **changes))


def convex_hull(points: np.ndarray) -> np.ndarray:
    """(K, 2) counter-clockwise convex hull of (M, 2) points (monotone chain)."""
    pts = sorted(map(tuple, np.asarray(points, dtype=float)))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-12:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-12:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def inside_polygon(point: np.ndarray, polygon: np.ndarray, tol: float = 1e-9) -> bool:
    """True if a 2-D point lies inside (or on) a counter-clockwise convex polygon."""
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        if (b[0] - a[0]) * (point[1] - a[1]) - (b[1] - a[1]) * (point[0] - a[0]) < -tol:
            return False
    return True


def initial_base_layout(payload: PayloadSpec) -> tuple[np.ndarray, np.ndarray]:
    """Where each vehicle sits at the start, in the payload frame.

    Agent i's base is ARM_REACH beyond grasp point i, horizontally away from the centroid, facing
    it (SPEC: "the agents fly beside the payload, each facing its grasp point").
    Returns (N, 2) horizontal base positions (m) and (N,) yaws (rad), payload frame.
    """
    pts = payload.grasp_points[:, :2]
    out = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    yaw = np.arctan2(-out[:, 1], -out[:, 0])
    return pts + ARM_REACH * out, yaw


def layout_spread(points: np.ndarray) -> float:
    """RMS distance (m) of (N, 2|3) points from their best-fit line in the horizontal plane: the
    smallest singular value of the centred (N, 2) layout / sqrt(N). 0 for collinear points."""
    xy = np.asarray(points, dtype=float)[:, :2]
    xy = xy - xy.mean(axis=0)
    return float(np.linalg.svd(xy, compute_uv=False)[-1] / math.sqrt(len(xy)))


def lowest_point(payload: PayloadSpec, mission: MissionSpec) -> float:
    """A lower bound (m, world z) of the payload's lowest point over the mission: its bottom face at
    the start and at the goal, and through the PE tilt (`sim/mission.py`: a swing of up to
    pe_tilt_amplitude about the horizontal axis through the leader's grasp point, perpendicular to the
    leader-to-centroid direction) a footprint vertex at horizontal distance d from that axis drops
    by d sin(amplitude)."""
    half = payload.thickness / 2
    g0 = payload.grasp_points[0, :2]
    inward = -g0 / np.linalg.norm(g0)
    d = float(np.max(np.abs((payload.footprint() - g0) @ inward)))
    drop = d * math.sin(min(mission.pe_tilt_amplitude, math.pi / 2)) if mission.pe_duration > 0 else 0.0
    return float(min(mission.start[2] - half - drop, mission.goal[2] - half))


def validate(scenario: Scenario, vehicle: VehicleParams | None = None) -> Scenario:
    """Check a scenario's physics and the limits of the module docstring; raise ScenarioError
    naming the key and its value. Returns the scenario."""
    vehicle = vehicle or load_vehicle()
    p, m = scenario.payload, scenario.mission
    g = np.asarray(p.grasp_points)
    if g.ndim != 2 or g.shape[1] != 3:
        raise ScenarioError(f"payload.grasp_points must be shape (N, 3), currently {g.shape}")
    if not MIN_AGENTS <= len(g) <= MAX_AGENTS:
        raise ScenarioError(
            f"payload.grasp_points: {len(g)} points given, a team needs {MIN_AGENTS} to {MAX_AGENTS}"
        )
    if not np.all(np.isfinite(g)):
        raise ScenarioError(f"payload.grasp_points must be finite, currently {g.tolist()}")
    if np.any(np.abs(g[:, 2]) > 1e-9):
        raise ScenarioError(f"payload.grasp_points: z must be 0 (flat payload), currently {g[:, 2].tolist()}")
    if np.any(np.abs(g) > MAX_COORDINATE):
        raise ScenarioError(f"payload.grasp_points must lie within {MAX_COORDINATE:g} m, currently {g.tolist()}")
    centroid = g.mean(axis=0)
    if np.linalg.norm(centroid) > 1e-3:
        raise ScenarioError(
            f"payload.grasp_points must be given about their centroid; their mean is {centroid.tolist()} m"
        )
    near = float(np.min(np.linalg.norm(g[:, :2], axis=1)))
    if near < 0.05:
        raise ScenarioError(
            f"payload.grasp_points: grasp point {int(np.argmin(np.linalg.norm(g[:, :2], axis=1)))} lies "
            f"{near:.4f} m from the centroid (at least 0.05 m needed); points {g.tolist()}"
        )
    for key, v in (("mass", p.mass), ("thickness", p.thickness), ("width", p.width)):
        if not isinstance(v, (int, float, np.floating, np.integer)) or isinstance(v, bool):
            raise ScenarioError(f"payload.{key} must be a number, currently {v!r}")
    if not (np.isfinite(p.mass) and p.mass > 0):
        raise ScenarioError(f"payload.mass must be > 0 kg, currently {p.mass}")
    if p.mass < MIN_PAYLOAD_MASS:
        raise ScenarioError(
            f"payload.mass: {p.mass} kg is too light: at least {MIN_PAYLOAD_MASS} kg (the simulated rigid grasp "
            f"of a payload much lighter than a {vehicle.mass:.2f} kg vehicle breaks; sim/scenario.py)"
        )
    if not (np.isfinite(p.thickness) and p.thickness > 0):
        raise ScenarioError(f"payload.thickness must be > 0 m, currently {p.thickness}")
    if not (np.isfinite(p.width) and p.width > 0):
        raise ScenarioError(f"payload.width must be > 0 m, currently {p.width}")
    com = np.asarray(p.com)
    if com.shape != (3,) or not np.all(np.isfinite(com)):
        raise ScenarioError(f"payload.com must be 3 finite numbers, currently {com.tolist()}")
    if abs(com[2]) > p.thickness / 2:
        raise ScenarioError(f"payload.com: z = {com[2]} m lies outside the payload's thickness {p.thickness} m")
    if len(g) >= 3:
        spread = layout_spread(g)
        if spread < MIN_LAYOUT_SPREAD:
            raise ScenarioError(
                f"payload.grasp_points are (nearly) collinear: their RMS distance from the best-fit line is "
                f"{spread:.4g} m, at least {MIN_LAYOUT_SPREAD} m needed for N >= 3 (the force shares and the COM "
                f"estimate across the line divide by it); points {g.tolist()}"
            )
    if not inside_polygon(com[:2], p.footprint()):
        raise ScenarioError(f"payload.com {com.tolist()} m lies outside the payload's footprint")
    bases, _ = initial_base_layout(p)
    for i in range(len(g)):
        for j in range(i + 1, len(g)):
            d = float(np.linalg.norm(bases[i] - bases[j]))
            if d < VEHICLE_CLEARANCE:
                raise ScenarioError(
                    f"payload.grasp_points: the vehicles of agents {i} and {j} would be {d:.3f} m apart "
                    f"(at least {VEHICLE_CLEARANCE} m needed)"
                )
    weight = (len(g) * vehicle.mass + p.mass) * GRAVITY
    margin = len(g) * vehicle.max_total_thrust / weight
    if margin < MIN_THRUST_MARGIN:
        raise ScenarioError(
            f"payload.mass: {p.mass} kg is too heavy: the team's maximum thrust "
            f"{len(g) * vehicle.max_total_thrust:.1f} N is {margin:.2f} x the weight {weight:.1f} N of team "
            f"plus payload; at least {MIN_THRUST_MARGIN} x is needed"
        )
    for key in ("start", "goal"):
        v = np.asarray(getattr(m, key))
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ScenarioError(f"mission.{key} must be 3 finite numbers, currently {v.tolist()}")
        if np.any(np.abs(v) > MAX_COORDINATE):
            raise ScenarioError(
                f"mission.{key} must lie within {MAX_COORDINATE:g} m of the origin on every axis, currently {v.tolist()}"
            )
        if v[2] < 0.3:
            raise ScenarioError(f"mission.{key}: z = {v[2]} m is too low (at least 0.3 m above the floor)")
    for key in ("speed", "duration", "pe_frequency", "pe_duration", "pe_yaw_amplitude", "pe_tilt_amplitude"):
        v = getattr(m, key)
        if not isinstance(v, (int, float, np.floating, np.integer)) or isinstance(v, bool):
            raise ScenarioError(f"mission.{key} must be a number, currently {v!r}")
    for key in ("speed", "duration", "pe_frequency"):
        v = getattr(m, key)
        if not (np.isfinite(v) and v > 0):
            raise ScenarioError(f"mission.{key} must be > 0, currently {v}")
    for key in ("pe_duration", "pe_yaw_amplitude", "pe_tilt_amplitude"):
        v = getattr(m, key)
        if not (np.isfinite(v) and v >= 0):
            raise ScenarioError(f"mission.{key} must be >= 0, currently {v}")
    for key, limit, unit in (("speed", MAX_SPEED, "m/s"), ("pe_frequency", MAX_PE_FREQUENCY, "Hz"),
                             ("duration", MAX_DURATION, "s")):
        v = getattr(m, key)
        if v > limit:
            raise ScenarioError(f"mission.{key} must be <= {limit:g} {unit}, currently {v}")
    if m.pe_duration >= m.duration:
        raise ScenarioError(f"mission.pe_duration {m.pe_duration} s must be shorter than mission.duration {m.duration} s")
    if m.pe_yaw_amplitude > math.radians(60) or m.pe_tilt_amplitude > math.radians(20):
        raise ScenarioError(
            "mission.pe_yaw_amplitude must be <= 60 deg and mission.pe_tilt_amplitude <= 20 deg, currently "
            f"{math.degrees(m.pe_yaw_amplitude):.1f} and {math.degrees(m.pe_tilt_amplitude):.1f} deg"
        )
    low = lowest_point(p, m)
    if low < FLOOR_CLEARANCE:
        raise ScenarioError(
            f"payload.thickness: {p.thickness} m puts the payload's lowest point at z = {low:.3f} m (mission.start "
            f"z = {m.start[2]} m, mission.goal z = {m.goal[2]} m, pe_tilt_amplitude {m.pe_tilt_amplitude} rad); "
            f"it must stay at least {FLOOR_CLEARANCE} m above the floor"
        )
    return scenario


_TRIANGLE_SIDE = 0.8
_TRI_R = _TRIANGLE_SIDE / math.sqrt(3.0)  # circumradius, m

BUILTIN: dict[str, Scenario] = {
    "two_bar": Scenario(
        name="two_bar",
        payload=PayloadSpec(
            grasp_points=np.array([[0.0, 0.4, 0.0], [0.0, -0.4, 0.0]]),
            mass=0.5,
            com=np.array([0.0, -0.2, 0.0]),
            thickness=0.03,
            width=0.1,
        ),
        mission=MissionSpec(start=np.array([0.0, 0.6, 0.6]), goal=np.array([1.2, 1.6, 0.6])),
    ),
    "three_triangle": Scenario(
        name="three_triangle",
        payload=PayloadSpec(
            grasp_points=np.array(
                [[-_TRI_R / 2, -0.4, 0.0], [-_TRI_R / 2, 0.4, 0.0], [_TRI_R, 0.0, 0.0]]
            ),
            mass=0.5,
            com=np.array([0.1, 0.1, 0.0]),
            thickness=0.03,
        ),
        mission=MissionSpec(start=np.array([0.23, 0.4, 0.6]), goal=np.array([1.73, 1.9, 0.6])),
    ),
}

_PAYLOAD_KEYS = {"grasp_points", "mass", "com", "thickness", "width"}
_MISSION_KEYS = {f.name for f in dataclasses.fields(MissionSpec)}
_REQUIRED_PAYLOAD = {"grasp_points", "mass", "com"}
_REQUIRED_MISSION = {"start", "goal"}


def _vec(table: dict, key: str, section: str) -> np.ndarray:
    try:
        return np.asarray(table[key], dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ScenarioError(f"{section}.{key} must be numbers, currently {table[key]!r}") from exc


def _num(table: dict, key: str, section: str) -> float:
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(f"{section}.{key} must be a number, currently {v!r}")
    try:
        return float(v)
    except OverflowError:  # a TOML integer beyond a float's range
        raise ScenarioError(f"{section}.{key} must be a finite number, currently {v!r}") from None


def scenario_from_dict(raw: dict, source: str = "<dict>") -> Scenario:
    """Build and validate a scenario from the TOML layout above; ScenarioError names the bad key."""
    if not isinstance(raw, dict):
        raise ScenarioError(f"{source}: a scenario must be a table (dict), currently {type(raw).__name__}")
    unknown = set(raw) - {"name", "payload", "mission", "disturbances", "faults"}
    if unknown:
        raise ScenarioError(f"{source}: unknown key(s) {sorted(unknown)}; expected name, [payload], [mission], "
                            "[disturbances], [[faults]]")
    for section, keys, required in (
        ("payload", _PAYLOAD_KEYS, _REQUIRED_PAYLOAD),
        ("mission", _MISSION_KEYS, _REQUIRED_MISSION),
    ):
        table = raw.get(section)
        if not isinstance(table, dict):
            raise ScenarioError(f"{source}: missing table [{section}]")
        bad = set(table) - keys
        if bad:
            raise ScenarioError(f"{source}: unknown key(s) {sorted(section + '.' + k for k in bad)}")
        missing = required - set(table)
        if missing:
            raise ScenarioError(f"{source}: missing key(s) {sorted(section + '.' + k for k in missing)}")
    pt, mt = raw["payload"], raw["mission"]
    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: name must be a non-empty string, currently {name!r}")
    try:
        payload = PayloadSpec(
            grasp_points=_vec(pt, "grasp_points", "payload"),
            mass=_num(pt, "mass", "payload"),
            com=_vec(pt, "com", "payload"),
            **{k: _num(pt, k, "payload") for k in ("thickness", "width") if k in pt},
        )
        mission = MissionSpec(
            start=_vec(mt, "start", "mission"),
            goal=_vec(mt, "goal", "mission"),
            **{k: _num(mt, k, "mission") for k in _MISSION_KEYS - {"start", "goal"} if k in mt},
        )
        scenario = validate(Scenario(name=name, payload=payload, mission=mission))
        try:
            disturbances = parse_disturbances(raw.get("disturbances"))
            faults = parse_faults(raw.get("faults"), n_agents=scenario.n_agents, payload_mass=scenario.payload.mass)
        except FaultError as exc:
            raise ScenarioError(str(exc)) from None
        if disturbances is not None or faults:
            scenario = dataclasses.replace(scenario, disturbances=disturbances, faults=faults)
        return scenario
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def load_scenario(scenario: "str | Path | Scenario") -> Scenario:
    """A built-in name, the path of a TOML file, or a Scenario (validated and returned)."""
    if isinstance(scenario, Scenario):
        try:
            return validate(scenario)
        except ScenarioError as exc:
            raise ScenarioError(f"scenario {scenario.name!r}: {exc}") from None
    text = str(scenario)
    if text in BUILTIN:
        return BUILTIN[text]
    path = Path(text)
    if path.suffix != ".toml" or not path.is_file():
        raise ScenarioError(
            f"scenario {text!r} is neither a built-in ({', '.join(BUILTIN)}) nor an existing .toml file"
        )
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    try:
        raw = tomllib.loads(_decode_toml(data, path))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return scenario_from_dict(raw, source=str(path))


_BOMS = ((b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe\x00\x00", "UTF-32"), (b"\xfe\xff", "UTF-16"),
         (b"\xff\xfe", "UTF-16"))


def _decode_toml(data: bytes, path: Path) -> str:
    """A TOML file's text (TOML is UTF-8; a UTF-8 byte-order mark is dropped); a ScenarioError names
    the file and the offending bytes of a binary or non-UTF-8 file."""
    for bom, codec in _BOMS:
        if data.startswith(bom):
            raise ScenarioError(
                f"{path}: the file is {codec}-encoded (byte-order mark {data[:len(bom)].hex(' ')}); a TOML "
                f"scenario must be UTF-8 text"
            )
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"{path}: not UTF-8 text (a binary file?): byte 0x{data[exc.start]:02x} at offset {exc.start} "
            f"cannot be decoded; a TOML scenario must be UTF-8 text"
        ) from None
    if "\x00" in text:
        raise ScenarioError(
            f"{path}: not a text file: a NUL byte at offset {data.index(0)}; a TOML scenario must be UTF-8 text"
        )
    return text
