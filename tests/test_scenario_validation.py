"""Scenario validation gaps (issue 14, defect 8): each case below was accepted before and then broke
the episode within a few steps (or gave a bare UnicodeDecodeError / OverflowError); each is now a
ScenarioError naming the file, the key and the bad value. The limits are those of
`sim/scenario.py`'s module docstring; the last tests check that what sits just inside them builds
and flies, and that the randomised family's default ranges stay valid."""

from __future__ import annotations

import math

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.envs.random_family import RandomPayloadConfig, _draw_once, draw_payload
from coop_aerial_env.sim.scenario import (BUILTIN, MAX_COORDINATE, MAX_DURATION, MAX_PE_FREQUENCY, MAX_SPEED,
                                          MIN_LAYOUT_SPREAD, MIN_PAYLOAD_MASS, Scenario, ScenarioError,
                                          layout_spread, load_scenario, validate)

TEMPLATE = """
name = "case"
[payload]
grasp_points = {points}
mass = {mass}
com = {com}
thickness = {thickness}
width = 0.1
[mission]
start = {start}
goal = {goal}
{mission}
"""
BAR = "[[0.0, 0.4, 0.0], [0.0, -0.4, 0.0]]"


def _text(points=BAR, mass="0.5", com="[0.0, -0.2, 0.0]", thickness="0.03", start="[0.0, 0.6, 0.6]",
          goal="[1.2, 1.6, 0.6]", mission=""):
    return TEMPLATE.format(points=points, mass=mass, com=com, thickness=thickness, start=start, goal=goal,
                           mission=mission)


# case: (TOML text, substrings the message must hold besides the file name)
REFUSED = {
    # the payload's bottom face 0.25 m below the floor at the start (old: thrown up by the contact solver)
    "through_floor": (_text(thickness="1.5", start="[0.0, 0.6, 0.5]"), ["payload.thickness", "1.5", "-0.250"]),
    # level at the start, but the 20 deg PE tilt swings the far end of a 1.6 m bar into the floor
    "through_floor_tilt": (_text(points="[[0.0, 0.8, 0.0], [0.0, -0.8, 0.0]]", com="[0.0, 0.0, 0.0]",
                                 start="[0.0, 0.6, 0.4]", mission="pe_tilt_amplitude = 0.349"),
                           ["payload.thickness", "pe_tilt_amplitude"]),
    # 1 mg: the constraint grasp broke at step 3 (grasp_broken)
    "micro_mass": (_text(mass="1e-6"), ["payload.mass", "1e-06", "too light", str(MIN_PAYLOAD_MASS)]),
    "light_mass": (_text(mass="0.05"), ["payload.mass", "0.05", "too light"]),
    # four points 2 mm off a line (each > 5 cm from the centroid, the vehicles 0.6 m apart)
    "near_collinear": (_text(points="[[0.001, 0.9, 0.0], [-0.001, 0.3, 0.0], [0.001, -0.3, 0.0], "
                                    "[-0.001, -0.9, 0.0]]", com="[0.0, 0.0, 0.0]"),
                       ["payload.grasp_points", "collinear", "0.0008944", str(MIN_LAYOUT_SPREAD)]),
    "huge_duration": (_text(mission="duration = 1e12"), ["mission.duration", "1000000000000.0", f"{MAX_DURATION:g}"]),
    "huge_start": (_text(start="[1e9, 0.6, 0.6]"), ["mission.start", "1000000000.0", f"{MAX_COORDINATE:g}"]),
    "huge_start_z": (_text(start="[0.0, 0.6, 1e300]"), ["mission.start", "1e+300"]),
    "huge_goal": (_text(goal="[1e300, 1.6, 0.6]"), ["mission.goal", "1e+300"]),
    "huge_speed": (_text(mission="speed = 1e300"), ["mission.speed", "1e+300", f"{MAX_SPEED:g} m/s"]),
    "fast_speed": (_text(mission="speed = 5.0"), ["mission.speed", "5.0"]),
    "huge_pe_frequency": (_text(mission="pe_frequency = 1e300"), ["mission.pe_frequency", "1e+300",
                                                                  f"{MAX_PE_FREQUENCY:g} Hz"]),
    "fast_pe_frequency": (_text(mission="pe_frequency = 2.0"), ["mission.pe_frequency", "2.0"]),
    # a TOML integer beyond a float's range (old: a bare OverflowError)
    "huge_int_mass": (_text(mass="1" + "0" * 400), ["payload.mass", "1000000"]),
    "huge_int_start": (_text(start="[1" + "0" * 400 + ", 0.6, 0.6]"), ["mission.start"]),
}


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_refused_with_file_key_and_value(write_toml, case):
    text, needles = REFUSED[case]
    path = write_toml(text, f"{case}.toml")
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    for needle in [f"{case}.toml"] + needles:
        assert needle in msg, f"{case}: {needle!r} not in {msg!r}"
    with pytest.raises(ScenarioError, match=f"{case}.toml"):
        coop_aerial_env.parallel_env(scenario=path)


def test_scenario_object_refused_with_its_name_key_and_value():
    bad = BUILTIN["two_bar"].with_mission(speed=1e300)
    bad = Scenario(name="fast_one", payload=bad.payload, mission=bad.mission)
    with pytest.raises(ScenarioError) as err:
        coop_aerial_env.parallel_env(scenario=bad)
    msg = str(err.value)
    assert "fast_one" in msg and "mission.speed" in msg and "1e+300" in msg, msg


def test_binary_file(tmp_path):
    path = tmp_path / "blob.toml"
    path.write_bytes(bytes(range(256)))
    with pytest.raises(ScenarioError) as err:  # old: UnicodeDecodeError
        load_scenario(path)
    msg = str(err.value)
    assert "blob.toml" in msg and "UTF-8" in msg and "0x80" in msg and "offset 128" in msg, msg


@pytest.mark.parametrize("codec", ["utf-16", "utf-32"])
def test_utf16_and_utf32_files(tmp_path, codec):
    path = tmp_path / f"{codec}.toml"
    path.write_text(_text(), encoding=codec)  # with a byte-order mark
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert f"{codec}.toml" in msg and codec.upper() in msg and "UTF-8" in msg, msg


def test_utf16_without_bom_and_nul_bytes(tmp_path):
    path = tmp_path / "le.toml"
    path.write_bytes(_text().encode("utf-16-le"))  # every other byte a NUL
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert "le.toml" in str(err.value) and "NUL" in str(err.value), str(err.value)


def test_utf8_bom_is_read(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + _text().encode())
    assert load_scenario(path).payload.mass == 0.5


def test_layout_spread():
    assert layout_spread(np.array([[0, 1, 0], [0, 0, 0], [0, -1, 0.0]])) == 0.0
    tri = BUILTIN["three_triangle"].payload.grasp_points
    # a regular N-gon of circumradius R: both singular values R sqrt(N / 2), so the spread is R / sqrt(2)
    assert layout_spread(tri) == pytest.approx(0.8 / math.sqrt(3) / math.sqrt(2))


def test_limits_themselves_are_accepted(write_toml):
    """Exactly at each bound is valid (the limits are inclusive)."""
    sc = load_scenario(write_toml(_text(
        mass=str(MIN_PAYLOAD_MASS), thickness="0.4", start="[0.0, 0.6, 0.3]",  # bottom at 0.3 - 0.2 = 0.1 m
        goal=f"[{MAX_COORDINATE}, -{MAX_COORDINATE}, {MAX_COORDINATE}]",
        mission=f"speed = {MAX_SPEED}\npe_frequency = {MAX_PE_FREQUENCY}\nduration = {MAX_DURATION}")))
    assert sc.payload.mass == MIN_PAYLOAD_MASS and sc.mission.speed == MAX_SPEED


@pytest.mark.parametrize("grasp", ["constraint", "tree"])
def test_lightest_payload_flies(make_env, grasp_errors, grasp):
    """At MIN_PAYLOAD_MASS the rigid grasp holds: 1 s of the scripted baseline on three_triangle,
    noise-free, worst grasp error under 0.5 mm (measured 0.21 mm with the constraint model)."""
    from baselines.policy import make_policy

    sc = BUILTIN["three_triangle"]
    sc = Scenario("light", payload=type(sc.payload)(sc.payload.grasp_points, MIN_PAYLOAD_MASS, sc.payload.com),
                  mission=sc.mission)
    env = make_env(scenario=sc, noise="none", grasp=grasp)
    policy = make_policy("paper", env)
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    worst = 0.0
    for _ in range(int(round(1.0 / env.dt))):
        obs, _, terms, truncs, infos = env.step(policy.act(obs))
        assert not any(terms.values()), infos["drone_0"].get("crash")
        worst = max(worst, float(grasp_errors(env).max()))
    assert worst < 5e-4, f"worst grasp error {worst * 1e3:.3f} mm"


def test_random_family_defaults_validate():
    """Every draw of the default ranges passes validate() at the first try (2,000 draws)."""
    cfg = RandomPayloadConfig()
    rng = np.random.default_rng(14)
    for _ in range(2000):
        validate(Scenario("random", _draw_once(rng, cfg), cfg.mission()))
    draw_payload(np.random.default_rng(0), cfg)


def test_random_family_refuses_a_mass_range_below_the_limit():
    """A range reaching below MIN_PAYLOAD_MASS would be silently truncated by rejection: refused."""
    with pytest.raises(ValueError, match=r"mass low must be >= 0\.1 kg.*0\.01"):
        RandomPayloadConfig(mass=(0.01, 0.5))
    assert RandomPayloadConfig(mass=(MIN_PAYLOAD_MASS, 0.5)).mass[0] == MIN_PAYLOAD_MASS
