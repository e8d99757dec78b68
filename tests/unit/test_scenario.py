"""Tests for sitl_harness.scenario: the five Table I files, validation, overrides, lookup."""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

from fake_autopilot import simspeed
from sitl_harness.geo import GeoPoint, eq4_distance
from sitl_harness.guidance import GuidanceParams, LawVariant
from sitl_harness.scenario import (
    ENV_VAR,
    ControlMode,
    GpsLossPolicy,
    Scenario,
    ScenarioError,
    find_scenarios,
    load_scenario,
    parse_scenario,
    resolve_scenario,
)

REPO_SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"

# Table I and Sect. IV, as printed
A1 = (10.250546006300228, 105.96175657854099)
A2 = {
    1: (10.2504098802617, 105.961759458414),
    2: (10.2504039416131, 105.961756776205),
    3: (10.2503975401149, 105.961759260749),
    4: (10.2503953635649, 105.961757446757),
    5: (10.250394283607, 105.961755744337),
}
ROWS = {
    1: (15.504, 15.714, 1.34, 2.12e-06, 3.21e-07),
    2: (15.814, 16.037, 1.39, 2.07e-06, 3.67e-07),
    3: (16.791, 16.997, 1.21, 2.28e-06, 3.77e-07),
    4: (16.769, 16.985, 1.27, 2.15e-06, 3.11e-07),
    5: (16.889, 17.112, 1.30, 2.09e-06, 3.45e-07),
}


# --- a tiny TOML writer for the tests (tables of scalars / arrays, and [[faults]]) -----------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


def _dump(raw: dict[str, Any]) -> str:
    lines: list[str] = []
    for key, val in raw.items():
        if not isinstance(val, dict | list) or (isinstance(val, list) and key != "faults"):
            lines.append(f"{key} = {_toml_value(val)}")
    for key, val in raw.items():
        if isinstance(val, dict):
            lines.append(f"[{key}]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in val.items())
        elif key == "faults" and isinstance(val, list):
            for entry in val:
                lines.append("[[faults]]")
                lines.extend(f"{k} = {_toml_value(v)}" for k, v in entry.items())
    return "\n".join(lines) + "\n"


def _base_raw() -> dict[str, Any]:
    return tomllib.loads((REPO_SCENARIOS / "flight_test_1.toml").read_text())


def _write(tmp_path: Path, raw: dict[str, Any], name: str = "flight_test_1.toml") -> Path:
    p = tmp_path / name
    p.write_text(_dump(raw))
    return p


def _set(raw: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    raw = copy.deepcopy(raw)
    section, key = dotted.split(".", 1)
    raw[section][key] = value
    return raw


def _del(raw: dict[str, Any], dotted: str) -> dict[str, Any]:
    raw = copy.deepcopy(raw)
    section, key = dotted.split(".", 1)
    del raw[section][key]
    return raw


def _error(tmp_path: Path, raw: dict[str, Any]) -> str:
    p = _write(tmp_path, raw)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    return str(ei.value)


# --- the five files -----------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_flight_test_files_load(n: int) -> None:
    sc = load_scenario(REPO_SCENARIOS / f"flight_test_{n}.toml")
    assert sc.name == f"flight_test_{n}"
    assert sc.paper.a1 == A1 and sc.paper.a2 == A2[n]  # exactly as printed
    p = sc.paper
    assert (
        p.setting_distance_m,
        p.actual_distance_m,
        p.orbital_error_pct,
        p.rmse_la_deg,
        p.rmse_lo_deg,
    ) == ROWS[n]
    assert sc.a1 == GeoPoint(*A1) and sc.a2 == GeoPoint(*A2[n])
    assert sc.guidance.variant is LawVariant.SOFT_LANDING
    expected = ControlMode.ATTITUDE if n in (1, 2, 4) else ControlMode.VELOCITY
    assert sc.mission.control is expected
    assert sc.environment.seed == n
    gp = sc.guidance_params()
    assert isinstance(gp, GuidanceParams) and gp.speed_m_s == sc.mission.speed_m_s
    assert gp.tilt_max_rad == pytest.approx(math.radians(sc.guidance.tilt_max_deg))
    assert sc.faults == ()
    assert sc.gps_loss.policy is GpsLossPolicy.HOVER
    assert sc.frame.length_m == pytest.approx(eq4_distance(sc.a1, sc.a2) / 1.0064, rel=5e-4)
    assert sc.track_timeout_s() == pytest.approx(2 * sc.frame.length_m / 2.0 + 10.0)
    assert sc.source is not None and sc.source.name == f"flight_test_{n}.toml"


def test_find_and_resolve() -> None:
    found = find_scenarios()
    for n in range(1, 6):
        assert f"flight_test_{n}" in found
    path = resolve_scenario("flight_test_3")
    assert path.name == "flight_test_3.toml"
    assert resolve_scenario("flight_test_3.toml").name == "flight_test_3.toml"
    assert load_scenario("flight_test_2").name == "flight_test_2"  # bare name
    assert resolve_scenario(str(REPO_SCENARIOS / "flight_test_4.toml")).is_file()
    with pytest.raises(ScenarioError) as ei:
        resolve_scenario("flight_test_9")
    msg = str(ei.value)
    assert msg.startswith("flight_test_9: unknown scenario")
    assert all(f"flight_test_{n}" in msg for n in range(1, 6))
    with pytest.raises(ScenarioError, match="no such scenario file"):
        resolve_scenario("/nonexistent/dir/x.toml")


def test_env_var_directory_searched_first(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    raw = _set(_base_raw(), "scenario.name", "shadow")
    _write(tmp_path, raw, "flight_test_1.toml")
    _write(tmp_path, _set(raw, "scenario.name", "custom"), "my_custom.toml")
    monkeypatch.setenv(ENV_VAR, str(tmp_path))
    assert find_scenarios()["my_custom"] == tmp_path / "my_custom.toml"
    assert load_scenario("flight_test_1").name == "shadow"
    assert load_scenario("my_custom").name == "custom"


def test_subdirectory_names(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "soak").mkdir()
    _write(tmp_path / "soak", _set(_base_raw(), "scenario.name", "soaky"), "s1.toml")
    monkeypatch.setenv(ENV_VAR, str(tmp_path))
    assert load_scenario(resolve_scenario("soak/s1")).name == "soaky"
    assert "s1" not in find_scenarios()


def test_round_trip_through_to_dict() -> None:
    sc = load_scenario(REPO_SCENARIOS / "flight_test_5.toml")
    again = parse_scenario(sc.to_dict(), "mem")
    assert again == sc


# --- validation -------------------------------------------------------------------------------


def test_example_message(tmp_path: Path) -> None:
    msg = _error(tmp_path, _set(_base_raw(), "mission.speed_m_s", -1))
    assert msg == "flight_test_1.toml: mission.speed_m_s: must be > 0, got -1"


@pytest.mark.parametrize(
    ("dotted", "value", "problem"),
    [
        # wrong type
        ("mission.speed_m_s", "fast", "expected a number, got str"),
        ("mission.altitude_m", True, "expected a number, got bool"),
        ("environment.seed", 7.5, "expected an integer, got float"),
        ("environment.seed", True, "expected an integer, got bool"),
        ("mission.control", 3, "expected a string, got int"),
        ("paper.a1", "10.25, 105.96", "expected [lat, lon]"),
        ("paper.a1", [10.25, 105.96, 0.0], "expected [lat, lon]"),
        ("scenario.name", "  ", "must not be empty"),
        # out of range / non-finite
        ("mission.speed_m_s", 0.0, "must be > 0, got 0.0"),
        ("mission.speed_m_s", 12.5, "must be <= 12, got 12.5"),
        ("mission.speed_m_s", float("nan"), "must be finite"),
        ("mission.altitude_m", 0.0, "must be > 0"),
        ("mission.altitude_m", 121.0, "must be <= 120"),
        ("mission.altitude_m", float("inf"), "must be finite"),
        ("mission.acceptance_radius_m", -0.1, "must be > 0"),
        ("mission.max_start_distance_m", 0.0, "must be > 0"),
        ("mission.max_start_distance_m", 1e6, "must be <= 100000"),
        ("guidance.omega_rad_s", 0.0, "must be > 0"),
        ("guidance.tilt_max_deg", 75.0, "must be <= 60"),
        ("environment.gps_noise_m", -0.01, "must be >= 0"),
        ("environment.gps_rate_hz", 0.0, "must be > 0"),
        ("environment.seed", -1, "must be >= 0"),
        ("timeouts.connect_s", 0.0, "must be > 0"),
        ("timeouts.track_s", -1.0, "must be >= 0"),
        # bad enum values
        (
            "mission.control",
            "joystick",
            "must be one of 'attitude', 'velocity', 'mission', got 'joystick'",
        ),
        ("guidance.variant", "bang_bang", "must be one of 'paper', 'boundary_layer'"),
        ("gps_loss.policy", "panic", "must be one of 'continue', 'hover', 'land', 'abort'"),
    ],
)
def test_bad_values(tmp_path: Path, dotted: str, value: Any, problem: str) -> None:
    msg = _error(tmp_path, _set(_base_raw(), dotted, value))
    assert msg.startswith(f"flight_test_1.toml: {dotted}: ")
    assert problem in msg


def test_the_seed_bound_is_the_command_lines(tmp_path: Path) -> None:
    """``environment.seed`` takes what ``--seed`` takes (``simspeed.parse_seed``), no more."""
    top = simspeed.SEED_LIMIT - 1
    assert simspeed.parse_seed(str(top)) == top
    assert (
        load_scenario(_write(tmp_path, _set(_base_raw(), "environment.seed", top))).environment.seed
        == top
    )
    with pytest.raises(ValueError):
        simspeed.parse_seed(str(top + 1))
    msg = _error(tmp_path, _set(_base_raw(), "environment.seed", top + 1))
    assert msg == f"flight_test_1.toml: environment.seed: must be <= {top}, got {top + 1}", msg


@pytest.mark.parametrize(
    ("index", "value", "problem"),
    [
        (0, 91.0, "must be <= 90"),
        (0, -90.5, "must be >= -90"),
        (1, 180.5, "must be <= 180"),
        (1, -181.0, "must be >= -180"),
        (0, float("nan"), "must be finite"),
        (1, "east", "expected a number"),
    ],
)
def test_bad_coordinates(tmp_path: Path, index: int, value: Any, problem: str) -> None:
    a1 = list(A1)
    a1[index] = value
    msg = _error(tmp_path, _set(_base_raw(), "paper.a1", a1))
    part = "lat" if index == 0 else "lon"
    assert msg.startswith(f"flight_test_1.toml: paper.a1[{index}] ({part}): ")
    assert problem in msg


def test_a1_equals_a2_and_too_close(tmp_path: Path) -> None:
    msg = _error(tmp_path, _set(_base_raw(), "paper.a2", list(A1)))
    assert msg.startswith("flight_test_1.toml: paper.a2: must differ from paper.a1")
    close = [A1[0] - 0.5 / 110_600.0, A1[1]]  # 0.5 m south
    msg = _error(tmp_path, _set(_base_raw(), "paper.a2", close))
    assert msg.startswith("flight_test_1.toml: paper.a2: A1->A2 is 0.5")
    assert "must be >= 1 m" in msg


@pytest.mark.parametrize(
    "a1, a2, loads",
    [
        ([-33.86, 151.21], [-33.86015, 151.21], True),  # south of the equator
        ([-16.5, 179.99995], [-16.5002, -179.99993], True),  # across the antimeridian
        ([89.98, 0.0], [89.98, 1.0], True),  # 2.2 km from the pole: flown
        ([89.995, 0.0], [89.995, 10.0], False),  # 556 m from the north pole
        ([-89.995, 0.0], [-89.995, 180.0], False),  # over the south pole
    ],
)
def test_anywhere_on_earth_and_refused_at_the_poles(
    tmp_path: Path, a1: list[float], a2: list[float], loads: bool
) -> None:
    raw = _set(_set(_base_raw(), "paper.a1", a1), "paper.a2", a2)
    if loads:
        sc = load_scenario(_write(tmp_path, raw))
        assert sc.a1.lat_deg == a1[0] and sc.a2.lon_deg == a2[1]
        assert 1.0 < sc.frame.length_m < 200.0
        return
    msg = _error(tmp_path, raw)
    pole = "north" if a1[0] > 0 else "south"
    assert msg.startswith("flight_test_1.toml: paper: A1->A2 passes ")
    assert f"m from the {pole} pole; lines within 1000 m of a pole are refused" in msg
    assert "\n" not in msg


def test_unknown_key_and_section(tmp_path: Path) -> None:
    msg = _error(tmp_path, _set(_base_raw(), "mission.sped_m_s", 2.0))
    assert msg.startswith("flight_test_1.toml: mission.sped_m_s: unknown key")
    assert "speed_m_s" in msg  # lists the known keys
    raw = _base_raw()
    raw["missoin"] = {"x": 1}
    assert _error(tmp_path, raw).startswith("flight_test_1.toml: missoin: unknown section")


@pytest.mark.parametrize(
    "dotted",
    [
        "scenario.name",
        "paper.a1",
        "paper.a2",
        "mission.altitude_m",
        "mission.speed_m_s",
        "mission.control",
        "guidance.omega_rad_s",
        "guidance.delta_rad_s",
    ],
)
def test_missing_required_key(tmp_path: Path, dotted: str) -> None:
    msg = _error(tmp_path, _del(_base_raw(), dotted))
    assert msg == f"flight_test_1.toml: {dotted}: missing required key"


def test_missing_section_and_optional_defaults(tmp_path: Path) -> None:
    raw = _base_raw()
    del raw["guidance"]
    assert _error(tmp_path, raw) == (
        "flight_test_1.toml: guidance: missing required section [guidance]"
    )
    raw = _base_raw()
    for section in ("environment", "timeouts", "gps_loss"):
        del raw[section]
    for key in ("setting_distance_m", "actual_distance_m", "orbital_error_pct"):
        del raw["paper"][key]
    del raw["guidance"]["variant"]
    sc = load_scenario(_write(tmp_path, raw))
    assert sc.paper.setting_distance_m is None
    assert sc.guidance.variant is LawVariant.SOFT_LANDING
    assert sc.environment.gps_noise_m == 0.02 and sc.timeouts.track_s == 0.0
    assert sc.gps_loss.policy is GpsLossPolicy.HOVER


def test_reaching_condition_is_checked(tmp_path: Path) -> None:
    msg = _error(tmp_path, _set(_base_raw(), "guidance.delta_rad_s", 3.0))
    assert msg.startswith("flight_test_1.toml: guidance.delta_rad_s: reaching condition")
    msg = _error(tmp_path, _set(_base_raw(), "guidance.omega_rad_s", 5.0))
    assert msg.startswith("flight_test_1.toml: guidance.omega_rad_s: must be < omega_max")


def test_hold_timeout_cross_check(tmp_path: Path) -> None:
    msg = _error(tmp_path, _set(_base_raw(), "mission.hold_s", 20.0))
    assert msg.startswith("flight_test_1.toml: timeouts.hold_s: must be >= mission.hold_s")


def test_invalid_toml(tmp_path: Path) -> None:
    p = tmp_path / "broken.toml"
    p.write_text("[scenario\nname = 1\n")
    with pytest.raises(ScenarioError, match=r"^broken.toml: invalid TOML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "absent.toml")


# --- faults -------------------------------------------------------------------------------------


def test_faults_parsed_with_free_keys(tmp_path: Path) -> None:
    raw = _base_raw()
    raw["faults"] = [
        {"kind": "gps_loss", "at_s": 12.5, "duration_s": 3.0},
        {"kind": "gps_jump", "at_along_fraction": 0.5, "duration_s": 0.0, "offset_m": [2.0, 0]},
        {"kind": "gps_noise", "at_stage": "track", "duration_s": 4.0, "sigma_m": 1.5},
    ]
    sc = load_scenario(_write(tmp_path, raw))
    assert [f.kind for f in sc.faults] == ["gps_loss", "gps_jump", "gps_noise"]
    assert sc.faults[0].trigger == ("at_s", 12.5) and sc.faults[0].params == {}
    assert sc.faults[1].trigger == ("at_along_fraction", 0.5)
    assert sc.faults[1].params == {"offset_m": [2.0, 0]}
    assert sc.faults[2].trigger == ("at_stage", "track")
    assert sc.faults[2].params == {"sigma_m": 1.5}


@pytest.mark.parametrize(
    ("entry", "key", "problem"),
    [
        ({"at_s": 1.0, "duration_s": 1.0}, "faults[0].kind", "missing required key"),
        ({"kind": "gps_loss", "at_s": 1.0}, "faults[0].duration_s", "missing required key"),
        ({"kind": "gps_loss", "duration_s": 1.0}, "faults[0]", "exactly one trigger"),
        (
            {"kind": "gps_loss", "at_s": 1.0, "at_stage": "track", "duration_s": 1.0},
            "faults[0]",
            "exactly one trigger",
        ),
        (
            {"kind": "gps_loss", "at_stage": "cruise", "duration_s": 1.0},
            "faults[0].at_stage",
            "must be one of",
        ),
        (
            {"kind": "gps_loss", "at_along_fraction": 1.5, "duration_s": 1.0},
            "faults[0].at_along_fraction",
            "must be <= 1",
        ),
        ({"kind": "gps_loss", "at_s": -2.0, "duration_s": 1.0}, "faults[0].at_s", "must be >= 0"),
        (
            {"kind": "gps_loss", "at_s": 1.0, "duration_s": 1.0, "sigma_m": float("inf")},
            "faults[0].sigma_m",
            "must be finite",
        ),
    ],
)
def test_bad_faults(tmp_path: Path, entry: dict[str, Any], key: str, problem: str) -> None:
    raw = _base_raw()
    raw["faults"] = [entry]
    msg = _error(tmp_path, raw)
    assert msg.startswith(f"flight_test_1.toml: {key}: ")
    assert problem in msg


# --- overrides --------------------------------------------------------------------------------


def test_overrides() -> None:
    sc = load_scenario(REPO_SCENARIOS / "flight_test_1.toml")
    new = sc.with_overrides(**{"mission.control": "velocity", "environment.seed": 7})
    assert isinstance(new, Scenario) and new is not sc
    assert new.mission.control is ControlMode.VELOCITY and new.environment.seed == 7
    assert sc.mission.control is ControlMode.ATTITUDE and sc.environment.seed == 1  # unchanged
    assert new.paper == sc.paper and new.source == sc.source
    flat = sc.with_overrides(seed=9, gps_noise_m=0.1, mission__speed_m_s=3.0)
    assert flat.environment.seed == 9 and flat.environment.gps_noise_m == 0.1
    assert flat.mission.speed_m_s == 3.0 and flat.guidance_params().speed_m_s == 3.0
    assert sc.with_overrides(variant="paper").guidance.variant is LawVariant.PAPER
    # None restores the default
    assert sc.with_overrides(**{"mission.start_offset_m": 2.0}).mission.start_offset_m == 2.0
    assert sc.with_overrides(start_offset_m=2.0).with_overrides(start_offset_m=None) == sc
    faulty = sc.with_overrides(faults=[{"kind": "gps_loss", "at_s": 5.0, "duration_s": 2.0}])
    assert len(faulty.faults) == 1 and faulty.faults[0].kind == "gps_loss"
    assert sc.with_overrides(**{"paper.a2": list(A2[2])}).a2 == GeoPoint(*A2[2])
    # a scenario built in memory (no raw TOML) can be overridden too
    assert dataclasses.replace(sc, raw={}).with_overrides(seed=3).environment.seed == 3


def test_bad_overrides() -> None:
    sc = load_scenario(REPO_SCENARIOS / "flight_test_1.toml")
    with pytest.raises(ScenarioError) as ei:
        sc.with_overrides(**{"mission.speed_m_s": -1})
    assert str(ei.value) == (
        "flight_test_1.toml (overrides): mission.speed_m_s: must be > 0, got -1"
    )
    with pytest.raises(ScenarioError, match=r"hold_s: ambiguous, use one of mission.hold_s"):
        sc.with_overrides(hold_s=3.0)
    with pytest.raises(ScenarioError, match=r"mission.sped_m_s: unknown key"):
        sc.with_overrides(**{"mission.sped_m_s": 3.0})
    with pytest.raises(ScenarioError, match=r"bogus: unknown key"):
        sc.with_overrides(bogus=3.0)
    with pytest.raises(ScenarioError, match=r"unknown section 'flight'"):
        sc.with_overrides(**{"flight.speed": 3.0})
    with pytest.raises(ScenarioError, match=r"guidance.delta_rad_s: reaching condition"):
        sc.with_overrides(speed_m_s=8.0)


# --- mission waypoints --------------------------------------------------------------------------


def _mission_raw(waypoints: Any) -> dict[str, Any]:
    return _set(_set(_base_raw(), "mission.control", "mission"), "mission.waypoints", waypoints)


def test_mission_waypoints_load_round_trip_and_lengthen_the_track_timeout(tmp_path: Path) -> None:
    """A mission flight may list intermediate waypoints: loaded as (lat, lon) pairs, kept by
    to_dict, and the derived track timeout counts the longer path."""
    line = load_scenario(REPO_SCENARIOS / "flight_test_1.toml")
    wp = (A1[0] - 5e-5, A1[1] + 5e-5)  # ~5.5 m south, ~5.5 m east of A1
    sc = load_scenario(_write(tmp_path, _mission_raw([list(wp)])))
    assert sc.mission.control == ControlMode.MISSION and sc.mission.waypoints == (wp,)
    assert parse_scenario(sc.to_dict(), "mem") == sc
    assert sc.to_dict()["mission"]["waypoints"] == [list(wp)]
    assert "waypoints" not in line.to_dict()["mission"], "a line flight's summary is unchanged"
    assert sc.path_length_m() > line.frame.length_m + 1.0
    assert line.path_length_m() == line.frame.length_m
    assert sc.track_timeout_s() > line.track_timeout_s()


@pytest.mark.parametrize(
    "waypoints, problem",
    [
        ("north", "mission.waypoints: expected an array of [lat, lon] pairs, got 'north'"),
        ([[10.25, 105.96, 5.0]], "mission.waypoints[0]: expected [lat, lon] (2 numbers)"),
        ([[10.25, 105.96], [91.0, 0.0]], "mission.waypoints[1][0] (lat): must be <= 90, got 91"),
        ([[10.25, 105.96]] * 101, "mission.waypoints: at most 100 waypoints, got 101"),
    ],
)
def test_bad_mission_waypoints(tmp_path: Path, waypoints: Any, problem: str) -> None:
    msg = _error(tmp_path, _mission_raw(waypoints))
    assert msg.startswith("flight_test_1.toml: ") and problem in msg, msg


def test_waypoints_are_refused_on_a_law_flight(tmp_path: Path) -> None:
    raw = _set(_base_raw(), "mission.waypoints", [[10.25, 105.96]])
    msg = _error(tmp_path, raw)
    assert msg.startswith("flight_test_1.toml: mission.waypoints: only a mission flight"), msg
    sc = load_scenario(_write(tmp_path, _mission_raw([[10.25, 105.96]])))
    with pytest.raises(ScenarioError, match=r"mission\.waypoints: only a mission flight"):
        sc.with_overrides(**{"mission.control": "velocity"})


def test_the_mission_baseline_flies_without_the_grant_ahead():
    """Its runner asks MAVSDK's Mission plugin whether the mission is done: MAVSDK's own state,
    outside the harness's held inbox, so only turn-taking keeps it reproducible."""
    from sitl_harness.mission import FlightOptions, pipelined

    sc = load_scenario(find_scenarios()["flight_test_3"])
    assert pipelined(sc, FlightOptions())
    assert not pipelined(sc, FlightOptions(pipeline=False))
    assert not pipelined(sc.with_overrides(**{"mission.control": "mission"}), FlightOptions())
