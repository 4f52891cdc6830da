"""Scenario files: signals, shipped scenarios, manoeuvre scenarios, errors."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from bench_sim.scenarios import builtin_scenarios, load_scenario, scenario_from_mapping
from eps_rt.errors import ConfigError
from eps_rt.manoeuvres import MANOEUVRES

SHIPPED = ("hold", "steer_step_20deg", "rack_force_500n", "sine_steering_0.5hz_80kph",
           "road_profile", "step_1nm_reference", "sensor_faults")


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def test_every_shipped_scenario_loads() -> None:
    assert set(SHIPPED) <= set(builtin_scenarios())
    for name in SHIPPED:
        scenario = load_scenario(name)
        assert scenario.name == name
        assert math.isfinite(scenario.driver_angle_rad(0.5))
        assert math.isfinite(scenario.rack_force_n(0.5))


def test_hold_is_zero_everywhere_and_publishes_no_reference() -> None:
    """What the shipped 'hold' file says (driver at 0 rad, no rack force, no reference); the
    loads-test above asserted only finite values."""
    scenario = load_scenario("hold")
    for t in (0.0, 0.5, 7.3, 100.0):
        assert scenario.driver_angle_rad(t) == 0.0 and scenario.rack_force_n(t) == 0.0
    assert scenario.reference is None and scenario.reference_nm(0.5) is None
    assert not scenario.faults


def test_step_1nm_reference_publishes_the_step_manoeuvre_then_holds_1_nm() -> None:
    scenario = load_scenario("step_1nm_reference")
    m = MANOEUVRES["step_1nm"]
    t = np.linspace(0.0, m.duration_s, 53)
    assert [scenario.reference_nm(x) for x in t] == pytest.approx(list(m.reference_nm(t)))
    assert scenario.reference_nm(0.05) == 0.0 and scenario.reference_nm(0.5) == 1.0
    assert scenario.reference_nm(60.0) == 1.0                  # held after the manoeuvre
    assert scenario.driver_angle_rad(0.5) == 0.0 and scenario.rack_force_n(0.5) == 0.0


def test_step_in_degrees_with_raised_cosine_rise(tmp_path: Path) -> None:
    scenario = load_scenario(_write(tmp_path, """
        [driver_angle]
        kind = "step"
        amplitude = 20.0
        unit = "deg"
        t_step_s = 0.1
        rise_s = 0.02
    """))
    assert scenario.driver_angle_rad(0.0999) == 0.0
    assert scenario.driver_angle_rad(0.11) == pytest.approx(math.radians(10.0))
    # raised cosine, not a ramp: at a quarter of the rise (1 - cos(pi/4)) / 2 of the step
    assert scenario.driver_angle_rad(0.105) == pytest.approx(
        math.radians(20.0) * (1 - math.cos(math.pi / 4)) / 2, rel=1e-9)
    assert scenario.driver_angle_rad(0.5) == pytest.approx(math.radians(20.0))
    assert scenario.rack_force_n(0.5) == 0.0
    assert scenario.reference is None and scenario.reference_nm(0.5) is None


def test_table_road_profile_interpolates_and_holds(tmp_path: Path) -> None:
    scenario = load_scenario(_write(tmp_path, """
        [rack_force]
        kind = "table"
        t_s = [0.0, 1.0, 2.0]
        values = [0.0, 400.0, -200.0]
    """))
    assert scenario.rack_force_n(0.25) == pytest.approx(100.0)
    assert scenario.rack_force_n(1.5) == pytest.approx(100.0)
    assert scenario.rack_force_n(5.0) == pytest.approx(-200.0)


def test_random_road_has_the_configured_rms_and_is_reproducible() -> None:
    scenario = load_scenario("road_profile")
    t = np.arange(0.0, 60.0, 0.002)
    force = np.array([scenario.rack_force_n(x) for x in t])
    assert np.sqrt(np.mean(force**2)) == pytest.approx(150.0, rel=0.15)
    assert abs(np.mean(force)) < 30.0
    again = load_scenario("road_profile")
    assert again.rack_force_n(1.234) == scenario.rack_force_n(1.234)


def test_manoeuvre_scenarios_drive_exactly_the_manoeuvre_signals() -> None:
    for name, m in MANOEUVRES.items():
        scenario = load_scenario(name, publish_reference=True) if name not in builtin_scenarios() \
            else None
        if scenario is None:
            continue
        t = np.linspace(0.0, m.duration_s, 37)
        assert [scenario.driver_angle_rad(x) for x in t] == pytest.approx(
            list(m.driver_angle_rad(t)))
        assert [scenario.rack_force_n(x) for x in t] == pytest.approx(list(m.rack_force_n(t)))
        assert [scenario.reference_nm(x) for x in t] == pytest.approx(list(m.reference_nm(t)))
        assert scenario.duration_s == m.duration_s


def test_shipped_disturbance_files_match_their_manoeuvres() -> None:
    for name in ("steer_step_20deg", "rack_force_500n", "sine_steering_0.5hz_80kph"):
        scenario, m = load_scenario(name), MANOEUVRES[name]
        t = np.linspace(0.0, m.duration_s, 41)
        assert [scenario.driver_angle_rad(x) for x in t] == pytest.approx(
            list(m.driver_angle_rad(t)))
        assert [scenario.rack_force_n(x) for x in t] == pytest.approx(list(m.rack_force_n(t)))
        assert scenario.start == "on_reference"
    assert load_scenario("steer_step_20deg").driver_angle_rad(0.5) == pytest.approx(
        math.radians(20.0))
    assert load_scenario("rack_force_500n").rack_force_n(0.5) == pytest.approx(500.0)


def test_signals_hold_their_value_after_the_duration() -> None:
    scenario = load_scenario("sine_steering_0.5hz_80kph")
    assert scenario.driver_angle_rad(100.0) == scenario.driver_angle_rad(4.0)


def test_faults_in_a_scenario_file() -> None:
    faults = load_scenario("sensor_faults").faults
    assert [f.kind for f in faults] == ["drop", "corrupt_crc", "bus_silence"]
    assert faults[2].t_start_s == 3.0 and faults[2].t_end_s == 3.2


@pytest.mark.parametrize(("text", "words"), [
    ('[driver_angle]\nkind = "jump"\n', ["kind", "jump"]),
    ('[driver_angle]\nkind = "step"\namplitude = 1\nheight = 2\n', ["unknown key", "height"]),
    ('[driver_angle]\nkind = "step"\n', ["missing key", "amplitude"]),
    ('[driver_angle]\nkind = "constant"\nvalue = "x"\n', ["value", "number"]),
    ('[rack_force]\nkind = "constant"\nvalue = 1\nunit = "deg"\n', ["unit"]),
    ('[reference]\nkind = "constant"\nvalue = 1\nperiod_s = 0.05\n', ["period_s", "100 Hz"]),
    ('start = "later"\n', ["start", "later"]),
    ('colour = 1\n', ["unknown key", "colour"]),
    ('[[faults]]\nkind = "drop"\nrate = 7\n', ["rate", "outside"]),
    ('[rack_force]\nkind = "table"\nt_s = [1, 0]\nvalues = [0, 1]\n', ["increasing"]),
    ('[driver_angle\n', ["not valid TOML"]),
    ('[driver_angle]\nkind = "table"\nt_s = [0, 1]\nvalues = [0, nan]\n',
     ["'values'", "finite", "nan"]),
    ('[rack_force]\nkind = "table"\nt_s = [0, inf]\nvalues = [0, 1]\n', ["'t_s'", "finite"]),
    ('[rack_force]\nkind = "table"\nt_s = [true, 2]\nvalues = [0, 1]\n', ["'t_s'", "True"]),
    ('[rack_force]\nkind = "road"\nrms = 100\nseed = -1\n', ["'seed'", ">= 0"]),
    ('[rack_force]\nkind = "road"\nrms = 100\nn = 2.5\n', ["'n'", "integer"]),
    ('[rack_force]\nkind = "road"\nrms = 100\nn = 100000000\n', ["'n'", "1000"]),
    ('[[faults]]\nkind = "drop"\nt_start_s = nan\n', ["faults[0]", "'t_start_s'", "nan"]),
    ('start = "on_reference"\n[reference]\nkind = "constant"\nvalue = 1\n',
     ["on_reference", "[reference]"]),
])
def test_bad_scenario_files_name_file_and_key(tmp_path: Path, text: str,
                                              words: list[str]) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    for word in words:
        assert word in message


def test_unknown_scenario_name_lists_the_known_ones() -> None:
    with pytest.raises(ConfigError, match=r"unknown scenario 'nowhere'.*hold.*step_1nm"):
        load_scenario("nowhere")


def test_unknown_scenario_name_lists_each_known_name_once() -> None:
    # steer_step_20deg is a shipped scenario and a manoeuvre: it was listed twice
    from eps_rt.manoeuvres import MANOEUVRES

    with pytest.raises(ConfigError) as info:
        load_scenario("nowhere")
    known = str(info.value).split("one of: ")[1].rstrip(")").split(", ")
    assert sorted(known) == sorted(set(builtin_scenarios()) | set(MANOEUVRES))
    assert len(known) == len(set(known))


@pytest.mark.parametrize("text", ["", "\n# a comment, no key yet\n"])
def test_a_scenario_file_without_any_key_is_refused(tmp_path: Path, text: str) -> None:
    # before: every key has a default, so an empty file ran as `hold` under its file name
    path = tmp_path / "steer_left.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(info.value) == (f"scenario '{path}' has no keys (empty): give at least its name "
                               f"and the [driver_angle] / [rack_force] signals (see "
                               f"bench_sim/data/scenarios/hold.toml), or --scenario hold")


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"scenario '.*absent.toml' not found"):
        load_scenario(tmp_path / "absent.toml")


def test_defaults_when_a_signal_table_is_absent() -> None:
    scenario = scenario_from_mapping({"name": "x"}, "inline")
    assert scenario.driver_angle_rad(1.0) == 0.0 and scenario.rack_force_n(1.0) == 0.0
    assert scenario.start == "immediate" and scenario.duration_s is None


@pytest.mark.parametrize(("text", "line"), [
    # each was read and ignored: the run went on without what the file said
    ('[driver_angle]\nkind = "constant"\nvalue = 0.1\nperiod_s = 0.5\n',
     "[driver_angle]: unknown key 'period_s' for kind constant (known: value; period_s is a "
     "key of [reference] only)"),
    ('[rack_force]\nkind = "step"\namplitude = 500\nperiod_s = 0.002\n',
     "[rack_force]: unknown key 'period_s' for kind step (known: amplitude, offset, rise_s, "
     "t_step_s; period_s is a key of [reference] only)"),
    ('[driver_angle]\nkind = "manoeuvre"\nmanoeuvre = "steer_step_20deg"\nunit = "deg"\n',
     "[driver_angle]: 'unit' is not for kind manoeuvre (the manoeuvre's driver_angle signal "
     "is in rad already)"),
    ('description = 5\n[driver_angle]\nkind = "constant"\nvalue = 0\n',
     ": 'description' must be a string, got 5"),
    ('[rack_force]\nkind = "manoeuvre"\nmanoeuvre = "nope"\n',
     "[rack_force]: unknown manoeuvre 'nope' (known: "),
])
def test_scenario_keys_nothing_reads_are_refused(tmp_path: Path, text: str, line: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path} {line}".replace(f"{path} :", f"{path}:"))


def test_a_reference_keeps_its_publishing_period(tmp_path: Path) -> None:
    path = _write(tmp_path, '[reference]\nkind = "constant"\nvalue = 1.0\nperiod_s = 0.005\n')
    scenario = load_scenario(path)
    assert scenario.reference_period_s == 0.005 and scenario.reference_nm(3.0) == 1.0


def test_a_sharp_step_with_an_offset_is_at_its_full_value_from_its_own_instant(
        tmp_path: Path) -> None:
    scenario = load_scenario(_write(tmp_path, """
        [rack_force]
        kind = "step"
        amplitude = 3.0
        offset = 2.0
        t_step_s = 0.25
    """))
    assert [scenario.rack_force_n(t) for t in (0.0, 0.2499, 0.25, 1.0)] == [2.0, 2.0, 5.0, 5.0]


def test_a_sine_starts_at_its_offset_at_t_start_with_its_frequency(tmp_path: Path) -> None:
    """2 N at 5 Hz from 0.1 s about 1 N: 1 N before, 3 N a quarter period in, 1 N at half."""
    scenario = load_scenario(_write(tmp_path, """
        [rack_force]
        kind = "sine"
        amplitude = 2.0
        frequency_hz = 5.0
        t_start_s = 0.1
        offset = 1.0
    """))
    values = [scenario.rack_force_n(t) for t in (0.0, 0.05, 0.1, 0.15, 0.2, 0.25)]
    assert values == pytest.approx([1.0, 1.0, 1.0, 3.0, 1.0, -1.0], abs=1e-12)


def test_a_table_in_degrees_is_converted_and_a_duration_holds_it(tmp_path: Path) -> None:
    """A 10 deg/s ramp cut at duration 1 s: 10 deg from then on."""
    scenario = load_scenario(_write(tmp_path, """
        duration_s = 1.0
        [driver_angle]
        kind = "table"
        unit = "deg"
        t_s = [0.0, 10.0]
        values = [0.0, 100.0]
    """))
    assert scenario.driver_angle_rad(0.5) == pytest.approx(math.radians(5.0), rel=1e-12)
    assert scenario.driver_angle_rad(5.0) == pytest.approx(math.radians(10.0), rel=1e-12)


def test_a_road_load_has_a_one_over_f_amplitude_spectrum(tmp_path: Path) -> None:
    """Two sines at 1 and 4 Hz: amplitudes 4 : 1, scaled so the rms is 100 N."""
    scenario = load_scenario(_write(tmp_path, """
        [rack_force]
        kind = "road"
        rms = 100.0
        f_min_hz = 1.0
        f_max_hz = 4.0
        n = 2
    """))
    t = np.arange(1000) / 1000.0
    spectrum = np.abs(np.fft.rfft([scenario.rack_force_n(x) for x in t])) * 2 / len(t)
    a1 = 100.0 / math.sqrt(0.5 * (1.0 + 1.0 / 16.0))
    assert spectrum[1] == pytest.approx(a1, rel=1e-9)
    assert spectrum[4] == pytest.approx(a1 / 4.0, rel=1e-9)


def test_a_manoeuvres_speed_is_published_in_km_per_h() -> None:
    from bench_sim.scenarios import scenario_from_manoeuvre

    assert scenario_from_manoeuvre("sine_steering_0.5hz_80kph").vehicle_speed_kph == \
        pytest.approx(80.0, rel=1e-12)


@pytest.mark.parametrize(("text", "line"), [
    ('[reference]\nkind = "constant"\nvalue = 1\nperiod_s = 0.015\n',
     "period_s = 0.015 outside (0, 0.01]"),
    ("duration_s = 0\n", "duration_s = 0.0 must be > 0"),
    ('[rack_force]\nkind = "step"\namplitude = 1\nrise_s = -0.1\n', "rise_s = -0.1 must be >= 0"),
    ('[rack_force]\nkind = "table"\nt_s = [0, 0, 1]\nvalues = [0, 1, 2]\n',
     "'t_s' must be strictly increasing"),
])
def test_out_of_range_scenario_settings_are_refused(tmp_path: Path, text: str,
                                                    line: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(line)):
        load_scenario(_write(tmp_path, text))
