"""Scenarios: the built-ins are the SPEC's, TOML files with 4 and 6 grasp points build and hover,
and malformed files are refused with a ScenarioError naming the key."""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.sim.scenario import BUILTIN, ScenarioError, load_scenario

HOVER_S = 3.0
GRASP_TOL = 1e-3  # m


def test_builtin_scenarios_are_the_specs():
    bar = BUILTIN["two_bar"]
    np.testing.assert_allclose(bar.payload.grasp_points, [[0, 0.4, 0], [0, -0.4, 0]])
    assert bar.payload.mass == 0.5
    np.testing.assert_allclose(bar.payload.com, [0, -0.2, 0])
    np.testing.assert_allclose(bar.mission.start, [0, 0.6, 0.6])
    np.testing.assert_allclose(bar.mission.goal, [1.2, 1.6, 0.6])
    tri = BUILTIN["three_triangle"]
    np.testing.assert_allclose(tri.payload.grasp_points, [[-0.2309, -0.4, 0], [-0.2309, 0.4, 0], [0.4619, 0, 0]],
                               atol=1e-4)
    sides = [np.linalg.norm(tri.payload.grasp_points[i] - tri.payload.grasp_points[(i + 1) % 3]) for i in range(3)]
    np.testing.assert_allclose(sides, 0.8, atol=1e-9)
    assert tri.payload.mass == 0.5
    np.testing.assert_allclose(tri.payload.com, [0.1, 0.1, 0])
    np.testing.assert_allclose(tri.mission.start, [0.23, 0.4, 0.6])
    np.testing.assert_allclose(tri.mission.goal, [1.73, 1.9, 0.6])
    for sc in (bar, tri):
        assert (sc.mission.speed, sc.mission.pe_duration) == (0.1, 5.0)


@pytest.mark.parametrize("fname, n", [("four_square.toml", 4), ("six_hexagon.toml", 6)])
def test_toml_scenario_builds_and_hovers(make_env, hover, grasp_errors, data_dir, fname, n):
    env = make_env(scenario=data_dir / fname, noise="none")
    assert env.n == n and env.possible_agents == [f"drone_{i}" for i in range(n)]
    assert env.observation_space("drone_0").shape == (24 + 8 * (n - 1) + 15,)
    assert env.grasp_points.shape == (n, 3)
    worst, height = [], []

    def record(*_):
        worst.append(grasp_errors(env).max())
        height.append(env.world.payload_state().position[2])

    hover(env, HOVER_S, on_step=record)
    assert len(worst) == int(round(HOVER_S / env.dt))
    assert max(worst) < GRASP_TOL, f"{fname}: worst grasp error {max(worst) * 1e3:.3f} mm"
    # the team carries it: the tracker's integral picks the load up after a sag of ~0.25 m in the
    # first 2 s (measured on every scenario), so only a fall is refused here
    assert min(height) > env.scenario.mission.start[2] - 0.35, f"payload fell to z = {min(height):.3f} m"


BASE = """
name = "case"
[payload]
grasp_points = {points}
mass = {mass}
com = {com}
thickness = 0.03
width = 0.1
{extra_payload}
[mission]
start = [0.0, 0.6, 0.6]
goal = [1.2, 1.6, 0.6]
{extra_mission}
{extra_top}
"""
BAR = "[[0.0, 0.4, 0.0], [0.0, -0.4, 0.0]]"
TRI = "[[-0.2309401, -0.4, 0.0], [-0.2309401, 0.4, 0.0], [0.4618802, 0.0, 0.0]]"


def _text(points=BAR, mass="0.5", com="[0.0, -0.2, 0.0]", extra_payload="", extra_mission="", extra_top=""):
    text = BASE.format(points=points, mass=mass, com=com, extra_payload=extra_payload, extra_mission=extra_mission,
                       extra_top="")
    return extra_top + "\n" + text if extra_top else text


MALFORMED = {
    "one_point": (_text(points="[[0.0, 0.4, 0.0]]"), ["payload.grasp_points", "1"]),
    "no_points": (_text(points="[]"), ["payload.grasp_points"]),
    "com_off_bar": (_text(com="[0.2, 0.0, 0.0]"), ["payload.com", "footprint"]),
    "com_off_triangle": (_text(points=TRI, com="[0.5, 0.5, 0.0]"), ["payload.com", "footprint"]),
    "zero_mass": (_text(mass="0.0"), ["payload.mass"]),
    "negative_mass": (_text(mass="-0.5"), ["payload.mass"]),
    "mass_not_a_number": (_text(mass='"heavy"'), ["payload.mass"]),
    "unknown_payload_key": (_text(extra_payload='colour = "red"'), ["payload.colour"]),
    "unknown_mission_key": (_text(extra_mission="speeed = 0.2"), ["mission.speeed"]),
    "unknown_top_key": (_text(extra_top="foo = 1"), ["foo"]),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_scenario_names_the_key(write_toml, case):
    text, needles = MALFORMED[case]
    path = write_toml(text, f"{case}.toml")
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    for needle in needles:
        assert needle in str(err.value), f"{case}: {needle!r} not in {str(err.value)!r}"
    # the env refuses it the same way
    with pytest.raises(ScenarioError):
        coop_aerial_env.parallel_env(scenario=path)


def test_missing_key_is_named(write_toml):
    text = _text().replace("mass = 0.5\n", "")
    with pytest.raises(ScenarioError, match=r"payload\.mass"):
        load_scenario(write_toml(text))


def test_bad_toml_syntax(write_toml):
    path = write_toml(_text(mass=""), "broken.toml")  # "mass = " with no value
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert "not valid TOML" in msg and "broken.toml" in msg, msg
    assert "line" in msg, f"the position of the syntax error is not reported: {msg}"


def test_too_heavy_payload_reports_thrust_margin(write_toml):
    """2 vehicles of 1.9 kg with 4 x 10 N rotors each: 80 N of thrust; 3 kg of payload makes the
    weight (2 x 1.9 + 3) x 9.81 = 66.7 N, a margin of 1.20 < 1.3."""
    with pytest.raises(ScenarioError) as err:
        load_scenario(write_toml(_text(mass="3.0")))
    msg = str(err.value)
    for needle in ("payload.mass", "too heavy", "80.0 N", "66.7 N", "1.20", "1.3"):
        assert needle in msg, f"{needle!r} not in {msg!r}"
    # just under the limit is accepted: (80 / 1.3) / 9.81 - 3.8 = 2.47 kg
    assert load_scenario(write_toml(_text(mass="2.4"), "ok.toml")).payload.mass == 2.4


def test_scenario_error_is_a_value_error():
    assert issubclass(ScenarioError, ValueError)


def test_bad_scenario_name():
    with pytest.raises(ScenarioError) as err:
        load_scenario("no_such_scenario")
    assert "no_such_scenario" in str(err.value) and "two_bar" in str(err.value)
    with pytest.raises(ScenarioError, match="no_such_scenario"):
        coop_aerial_env.parallel_env(scenario="no_such_scenario")
    with pytest.raises(ScenarioError, match="missing.toml"):
        load_scenario("does/not/exist/missing.toml")
