"""The transport env's constructor arguments, as one Markdown table: the env's docstring
(`transport.py`) and the factories' (`coop_aerial_env.parallel_env`, `help()`) both show it.
Imports nothing, so that the package's import stays light."""

import math

ARGUMENTS_TABLE = """\
| parameter | type | default | description |
|---|---|---|---|
| scenario | str, Path or Scenario | `"two_bar"` | built-in name or a TOML file (`sim/scenario.py`) |
| action_mode | str | `"thrust"` | `"thrust"` or `"wrench"` |
| noise | str or float | `"paper"` | `"none"`, `"paper"` or a scale of the paper's stds |
| frames | str | `"local"` | `"local"` odometry frames or `"shared"` (all = world) |
| frame_ranges | FrameRanges | 1 m xy, 0.2 m z, pi yaw | ranges of the followers' frame offsets |
| render_mode | str or None | None | `"rgb_array"` (TinyRenderer) or `"human"` (PyBullet GUI) |
| physics_hz | float | 240 | physics rate; at 240 Hz the constraint grasp's error stays at 0.008-0.021 mm on both missions (docs/results.md, "Defaults, measured") |
| control_hz | float | 120 | step rate; a divisor of physics_hz. At 48 Hz the arm's PD loop hits its discrete-time limit |
| render_size | (int, int) | (640, 480) | rgb_array frame width, height |
| grasp | str | `"tree"` | how the rigid grasps are simulated: "tree" (the team as one multibody tree rooted at the payload: exactly rigid, 3-7x cheaper physics; `sim/tree_world.py`) or "constraint" (one PyBullet fixed constraint per grasp, 200 solver iterations; SPEC's reference model) |
| infos | str | `"full"` | `"full"`: per-agent dicts (obs_slices, time, frame offset, the active faults, ground truth, state_true; reward_terms and crash on steps). `"minimal"`: numeric arrays only, the same keys at reset and every step - `time` (), `crash_code` () (0 none, 1 non_finite, 2 floor, 3 tilt, 4 grasp_broken), `reward_terms` (5,) (healthy, position, attitude, control, crash); no ground truth is computed (for TorchRL and other spec-from-reset libraries) |
| obs_dtype | str | `"float64"` | `"float64"` or `"float32"` observations (float32 for float32 networks, e.g. TorchRL's; the estimators and the baseline always read the float64 values, `core_observations()`) |
| max_cycles | int or None | None | cap the episode at this many steps (truncation), below the mission's duration / dt |
| disturbances | dict or None | None (the scenario file's `[disturbances]`, else none) | `{"wind": [vx, vy, vz] (m/s, world), "gusts": sigma (m/s, Dryden turbulence), "start": s, "randomize": {...}}`; keys, models and limits in `sim/faults.py` and docs/faults.md |
| start_perturbation | (float, float) | (0.0, 0.0) | (position m, yaw rad): each episode starts with the whole team and payload moved rigidly from the scenario's start by a uniform offset in [-position, position]^3 (world) and turned by a uniform yaw in [-yaw, yaw] about the payload centroid's vertical, drawn from the reset's seed (after the odometry frames: (0, 0) leaves every seed's episode as it was); the mission's reference still starts at the scenario's start, so the team first closes the offset; at most (0.5 m, pi) |
| faults | list of dicts or None | None (the scenario file's `[[faults]]`, else none) | each `{"kind": "rotor" / "comm" / "sensor" / "payload_mass" / "actuator", "start": s, "end": s, ...}`; keys in `sim/faults.py`; the active ones in `infos[agent]["faults"]`, their truth in the ground truth |
"""


START_PERTURBATION_LIMITS = (0.5, math.pi)  # m, rad: the largest half-widths `start_perturbation` takes


def check_start_perturbation(value) -> tuple[float, float]:
    """`start_perturbation` as (position m, yaw rad): every episode starts with the whole team and
    payload moved rigidly from the scenario's start by a uniform offset in [-position, position]^3
    (world) and turned by a uniform yaw in [-yaw, yaw] about the vertical through the payload's
    centroid, drawn from the episode's seed after the odometry frames. ValueError naming the value
    unless it is two finite numbers in [0, START_PERTURBATION_LIMITS]."""
    try:
        pos, yaw = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"start_perturbation must be (position m, yaw rad), currently {value!r}") from None
    lim_p, lim_y = START_PERTURBATION_LIMITS
    if not (math.isfinite(pos) and math.isfinite(yaw) and 0.0 <= pos <= lim_p and 0.0 <= yaw <= lim_y):
        raise ValueError(f"start_perturbation must be (position in [0, {lim_p}] m, yaw in [0, pi] rad), "
                         f"currently {value!r}")
    return pos, yaw


def start_perturbation_from_text(text: str, option: str = "--start-perturbation") -> tuple[float, float]:
    """A command line's 'position,yaw' (m, rad) as a checked `start_perturbation`."""
    try:
        pair = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        pair = ()
    if len(pair) != 2:
        raise ValueError(f"{option} must be two numbers 'position,yaw' (m, rad), currently {text!r}")
    return check_start_perturbation(pair)
