"""Config: every key has a default; flag > environment > file > default, pinned; errors name it."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from eps_rt.config import KEYS, env_name, load_config, read_toml
from eps_rt.errors import ConfigError
from eps_rt.rt import fifo_spin_limit_us
from eps_rt.safety import Fault


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "eps-rt.toml"
    path.write_text(text)
    return path


def test_defaults_cover_every_key_and_validate() -> None:
    config = load_config(env={})
    assert set(config.values) == set(KEYS)
    assert all(src == "default" for src in config.sources.values())
    assert config.rate_hz == 1000.0 and config.period_ns == 1_000_000
    safety = config.safety()
    assert safety.reference_timeout_ticks == 50          # 0.05 s at 1 kHz
    assert safety.latch == Fault.NAN_VALUE | Fault.BUS_OFF | Fault.INTERNAL


def test_order_is_flag_then_env_then_file_then_default(tmp_path: Path) -> None:
    path = write(tmp_path, "[service]\nrate_hz = 800\nreference = 'sine:1'\n"
                           "[limits]\ntorque_limit_nm = 3.0\n")
    env = {"EPS_RT_SERVICE_RATE_HZ": "600", "EPS_RT_LIMITS_TORQUE_LIMIT_NM": "2.5"}
    config = load_config({"service.rate_hz": 500}, file=path, env=env)
    assert config["service.rate_hz"] == 500.0 and config.sources["service.rate_hz"] == "flag"
    assert config["limits.torque_limit_nm"] == 2.5
    assert config.sources["limits.torque_limit_nm"] == "env EPS_RT_LIMITS_TORQUE_LIMIT_NM"
    assert config["service.reference"] == "sine:1"
    assert config.sources["service.reference"] == f"file {path}"
    assert config["safety.ramp_time_s"] == 0.1 and config.sources["safety.ramp_time_s"] == \
        "default"
    without_flag = load_config({"service.rate_hz": None}, file=path, env=env)
    assert without_flag["service.rate_hz"] == 600.0           # None: flag not given


def test_config_file_from_environment(tmp_path: Path) -> None:
    path = write(tmp_path, "[service]\nreference = 'step'\n")
    assert load_config(env={"EPS_RT_CONFIG": str(path)})["service.reference"] == "step"


def test_env_strings_are_parsed_by_the_key_type() -> None:
    env = {env_name("rt.sched_fifo"): "off", env_name("safety.latch"): "bus_off, internal",
           env_name("safety.stale_ticks"): "4"}
    config = load_config(env=env)
    assert config["rt.sched_fifo"] is False
    assert config["safety.latch"] == ["bus_off", "internal"]
    assert config["safety.stale_ticks"] == 4


@pytest.mark.parametrize(("text", "message"), [
    ("[service]\nrat_hz = 1\n", "unknown key 'service.rat_hz'"),
    ("[service]\nrate_hz = 'fast'\n", r"service.rate_hz = 'fast' \(from file .*\): not a number"),
    ("[service]\nrate_hz = 5000\n", r"service.rate_hz = 5000.0 \(from file .*\): must be within"),
    ("[rt]\nmlockall = 1\n", "rt.mlockall = 1 .*not a boolean"),
    ("[safety]\nlatch = ['gremlins']\n", "unknown fault 'gremlins'"),
    ("[safety]\nrecovery = 'maybe'\n", "safety.recovery = 'maybe'"),
    ("[rt]\nrequired = ['turbo']\n",
     r"rt.required = \['turbo'\] \(from file .*\): unknown setting 'turbo'"),
    ("[limits]\ntorque_limit_nm = 12\n",
     r"beyond EPS_MotorTorqueCmd.MotorTorqueRequest's DBC range \[-10, 10\] Nm of the shipped"),
    ("[bus]\nspeed = 1\n", "unknown key 'bus.speed'"),
    ("rate_hz = 1\n", "must be a \\[section\\] table"),
    ("[service\n", "not valid TOML"),
    # a float for a cycle count is refused, not truncated (2.5 -> 2)
    ("[safety]\nstale_ticks = 2.5\n",
     r"safety.stale_ticks = 2.5 \(from file .*\): not an integer$"),
    # TOML has nan: refused as such (service.duration_s has no range check that a NaN fails)
    ("[service]\nduration_s = nan\n", r"service.duration_s = nan \(from file .*\): not finite$"),
    ("[safety]\nlatch = [1]\n", r"safety.latch = \[1\] \(from file .*\): not a list of names$"),
    ("[service]\nreference = 5\n", r"service.reference = 5 \(from file .*\): not a string$"),
])
def test_bad_files_are_one_line_errors(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        load_config(file=write(tmp_path, text), env={})
    assert "\n" not in str(info.value)


def _dbc_with_request_range(tmp_path: Path, low: str, high: str) -> str:
    from eps_rt.resources import dbc_path

    text = dbc_path().read_text()
    shipped = '(0.001,0) [-10|10] "Nm" EPS_ECU'
    assert shipped in text
    path = tmp_path / f"range_{low}_{high}.dbc"
    path.write_text(text.replace(shipped, f'(0.001,0) [{low}|{high}] "Nm" EPS_ECU'))
    return str(path)


def test_the_torque_limit_must_fit_the_dbc_the_service_sends_with(tmp_path: Path) -> None:
    # a narrower DBC: 4 Nm (the default limit) could not be sent, refused before any frame
    narrow = _dbc_with_request_range(tmp_path, "-2", "2")
    with pytest.raises(ConfigError) as info:
        load_config({"service.dbc": narrow}, env={})
    assert str(info.value) == (f"limits.torque_limit_nm = 4.0 (from default): beyond "
                               f"EPS_MotorTorqueCmd.MotorTorqueRequest's DBC range [-2, 2] Nm "
                               f"of {narrow}")
    # up to the range's end is fine, also a hair beyond that the clamp's whole steps take back
    assert load_config({"service.dbc": narrow, "limits.torque_limit_nm": 2.0,
                        "safety.ramp_time_s": 0.2}, env={})["limits.torque_limit_nm"] == 2.0
    load_config({"service.dbc": narrow, "limits.torque_limit_nm": 2.0004,
                 "safety.ramp_time_s": 0.2}, env={})
    # one step beyond on one side only (an asymmetric range) is refused too
    lopsided = _dbc_with_request_range(tmp_path, "-1.5", "2")
    with pytest.raises(ConfigError, match=r"DBC range \[-1.5, 2\] Nm"):
        load_config({"service.dbc": lopsided, "limits.torque_limit_nm": 2.0,
                     "safety.ramp_time_s": 0.2}, env={})
    # a wider DBC carries 12 Nm, which the shipped one refuses
    wide = _dbc_with_request_range(tmp_path, "-20", "20")
    assert load_config({"service.dbc": wide, "limits.torque_limit_nm": 12.0,
                        "safety.ramp_time_s": 0.2}, env={})["limits.torque_limit_nm"] == 12.0


def test_an_unreadable_service_dbc_is_refused_naming_it(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"^service.dbc = '.*nope.dbc': "):
        load_config({"service.dbc": str(tmp_path / "nope.dbc")}, env={})


def test_ramp_steeper_than_rate_limit_is_rejected() -> None:
    with pytest.raises(ConfigError, match=r"needs 40 Nm/s, above limits.rate_limit_nm_per_s = 10"):
        load_config({"limits.rate_limit_nm_per_s": 10.0}, env={})


@pytest.mark.skipif(math.isinf(fifo_spin_limit_us(1e-3)),
                    reason="real-time throttling is off on this kernel: no bound applies")
def test_a_fifo_spin_past_half_the_period_is_refused_where_the_kernel_throttles() -> None:
    # 1 kHz: 500 us is the bound, inclusive; at 500 Hz the period is 2 ms, so 900 us passes;
    # a normal thread (sched_fifo off) is never throttled and may spin longer
    assert load_config({"rt.spin_us": 500}, env={})["rt.spin_us"] == 500
    with pytest.raises(ConfigError, match=r"rt.spin_us = 501 \(from flag\): must be <= 500 us"):
        load_config({"rt.spin_us": 501}, env={})
    assert load_config({"rt.spin_us": 900, "service.rate_hz": 500.0}, env={})["rt.spin_us"] == 900
    assert load_config({"rt.spin_us": 900, "rt.sched_fifo": False}, env={})["rt.spin_us"] == 900


def test_bus_table_fills_only_what_flags_and_environment_left(tmp_path: Path) -> None:
    path = write(tmp_path, "[bus]\ninterface = 'socketcan'\nchannel = 'can0'\nbitrate = 500000\n")
    assert load_config(file=path, env={}).bus == {"interface": "socketcan", "channel": "can0",
                                                  "bitrate": 500000}
    config = load_config(file=path, env={"CAN_CHANNEL": "vcan0"},
                         bus_given={"interface": "virtual"})
    assert config.bus == {"bitrate": 500000}


def test_missing_file_and_unknown_flag_key(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"config file .*nope.toml"):
        load_config(file=tmp_path / "nope.toml", env={})
    with pytest.raises(ConfigError, match=r"unknown config key 'service.speed'"):
        load_config({"service.speed": 1}, env={})


def test_example_config_lists_every_key_with_its_default() -> None:
    path = Path(__file__).resolve().parent.parent / "deploy" / "eps-rt.example.toml"
    flat = read_toml(path)
    assert {k for k in flat if not k.startswith("bus.")} == set(KEYS)
    for key, value in flat.items():
        if key in KEYS:
            default = KEYS[key][0]
            assert value == default, key


def test_reference_timeout_and_recovery_bounds_are_inclusive() -> None:
    config = load_config({"safety.reference_timeout_s": 1.0, "safety.recovery_s": 300.0}, env={})
    safety = config.safety()
    assert (safety.reference_timeout_ticks, safety.recovery_ticks) == (1000, 300_000)


@pytest.mark.parametrize(("key", "value", "bound"), [
    ("safety.reference_timeout_s", "1.001", "must be <= 1 s (safety policy: a CAN reference"),
    ("safety.recovery_s", "300.5", "must be <= 300 s (safety policy: a longer fault-free"),
])
def test_reference_timeout_and_recovery_beyond_their_bound(key: str, value: str,
                                                           bound: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(env={env_name(key): value})
    assert str(info.value).startswith(f"{key} = {float(value)!r} (from env {env_name(key)}): "
                                      f"{bound}")


def test_required_all_with_other_settings_says_all_stands_alone() -> None:
    with pytest.raises(ConfigError) as info:      # was: "unknown setting 'all'"
        load_config({"rt.required": "all,mlockall"}, env={})
    assert str(info.value) == ("rt.required = ['all', 'mlockall'] (from flag): 'all' stands "
                               "alone: it requires every real-time setting that is on; or "
                               "name the settings without it")


@pytest.mark.parametrize(("given", "message"), [
    ({"rt.required": "mlockall", "rt.mlockall": False},
     "rt.required = ['mlockall'] (from flag): requires mlockall, but rt.mlockall = False "
     "(from flag) turns it off"),
    ({"rt.required": "sched_fifo,affinity", "rt.cpu": -2},
     "rt.required = ['sched_fifo', 'affinity'] (from flag): requires affinity, but rt.cpu = -2 "
     "(from flag) turns it off"),
    ({"rt.required": "timer_slack", "rt.timer_slack_ns": 0},
     "rt.required = ['timer_slack'] (from flag): requires timer_slack, but rt.timer_slack_ns = "
     "0 (from flag) turns it off"),
    ({"rt.required": "all", "rt.sched_fifo": False, "rt.cpu": -2, "rt.mlockall": False,
      "rt.timer_slack_ns": 0, "rt.gc_freeze": False},
     "rt.required = ['all'] (from flag): every real-time setting is off, so nothing could be "
     "refused; turn one on or require none"),
])
def test_required_real_time_setting_that_is_off(given: dict, message: str) -> None:
    # a setting that is off is never tried, so never refused: the requirement passed silently
    with pytest.raises(ConfigError) as info:
        load_config(given, env={})
    assert str(info.value) == message


def test_required_all_means_the_settings_that_are_on(tmp_path: Path) -> None:
    path = write(tmp_path, "[rt]\nrequired = ['all']\ncpu = -2\n")
    rt = load_config(file=path, env={}).rt()
    assert rt.cpu == -2 and rt.required == ("sched_fifo", "affinity", "mlockall",
                                            "timer_slack", "gc")
    with pytest.raises(ConfigError, match=r"^rt.required = \['gc'\] \(from file .*\): requires "
                                          r"gc, but rt.gc_freeze = False \(from env "
                                          r"EPS_RT_RT_GC_FREEZE\) turns it off$"):
        load_config(file=write(tmp_path, "[rt]\nrequired = ['gc']\n"),
                    env={"EPS_RT_RT_GC_FREEZE": "0"})


@pytest.mark.parametrize(("text", "value"), [
    ("1", True), ("true", True), ("Yes", True), (" on ", True),
    ("0", False), ("FALSE", False), ("no", False), ("off", False)])
def test_boolean_words_from_the_environment(text: str, value: bool) -> None:
    assert load_config(env={env_name("rt.sched_fifo"): text})["rt.sched_fifo"] is value


@pytest.mark.parametrize(("given", "message"), [
    ({"env": {"EPS_RT_RT_SCHED_FIFO": "maybe"}},
     "rt.sched_fifo = 'maybe' (from env EPS_RT_RT_SCHED_FIFO): not a boolean"),
    ({"file": "[safety]\nstale_ticks = true\n"}, "safety.stale_ticks = True .*not an integer"),
    ({"file": "[service]\nrate_hz = true\n"}, "service.rate_hz = True .*not a number"),
    ({"env": {"EPS_RT_SERVICE_RATE_HZ": "inf"}},
     "service.rate_hz = 'inf' (from env EPS_RT_SERVICE_RATE_HZ): not finite"),
    ({"env": {"EPS_RT_SAFETY_STALE_TICKS": "2.5"}}, "safety.stale_ticks = '2.5' .*not an integer"),
])
def test_values_of_the_wrong_type_are_refused_naming_key_and_source(tmp_path: Path, given: dict,
                                                                    message: str) -> None:
    """A TOML boolean is no number (Python's bool is an int), inf is no rate."""
    file = write(tmp_path, given["file"]) if "file" in given else None
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_config(file=file, env=given.get("env", {}))


def test_list_entries_from_the_environment_skip_empty_items() -> None:
    config = load_config(env={env_name("safety.latch"): "bus_off, ,internal,"})
    assert config["safety.latch"] == ["bus_off", "internal"]


@pytest.mark.parametrize(("name", "section"), [("EPS_RT_SERVICE_RATEHZ", "service"),
                                               ("EPS_RT_LIMITS_TORQUE_LIMIT", "limits"),
                                               ("EPS_RT_RT_SPIN", "rt")])
def test_a_misspelt_environment_key_is_refused_like_a_misspelt_file_key(name: str,
                                                                        section: str) -> None:
    # before: ignored, and the service ran at the default (1000 Hz for RATEHZ=500)
    with pytest.raises(ConfigError) as info:
        load_config(env={name: "500"})
    keys = ", ".join(env_name(k) for k in KEYS if k.startswith(f"{section}."))
    assert str(info.value) == (f"environment variable {name}: no config key of that name "
                               f"(section {section}: {keys})")


@pytest.mark.parametrize(("name", "hint"), [
    ("EPS_RT_BUS_INTERFACE", "set CAN_INTERFACE"), ("EPS_RT_BUS_CHANNEL", "set CAN_CHANNEL"),
    ("EPS_RT_BUS_SPEED", "bus keys: interface, channel, bitrate, fd")])
def test_an_eps_rt_bus_variable_is_refused_with_python_cans_name(name: str, hint: str) -> None:
    """The config file has a [bus] table, so EPS_RT_BUS_INTERFACE looks like its variable by
    the EPS_RT_<SECTION>_<KEY> rule; but bus is no section of the keys, and the variable was
    ignored without a word (the service opened python-can's own choice of bus)."""
    with pytest.raises(ConfigError) as info:
        load_config(env={name: "socketcan"})
    assert str(info.value) == (f"environment variable {name}: the bus is python-can's, not "
                               f"an EPS_RT_ key ({hint})")


def test_other_eps_rt_environment_variables_are_not_config_keys() -> None:
    env = {"EPS_RT_REQUIRE_VM": "1", "EPS_RT_IN_VM": "1", "EPS_RT_VM_CACHE": "/tmp/x",
           "EPS_RT_ALLOW_UDP_MULTICAST": "1", "EPS_RT_SERVICE_RATE_HZ": "500"}
    config = load_config(env=env)
    assert config["service.rate_hz"] == 500.0
    assert config.sources["service.rate_hz"] == "env EPS_RT_SERVICE_RATE_HZ"


def test_the_default_spin_covers_the_wake_up_latency_within_the_fifo_bound() -> None:
    # 45 % of the period, at most 450 us (eps_rt.rt.default_spin_us): 450 at 1 kHz and at
    # 500 Hz, 225 at 2 kHz, always below the half period a SCHED_FIFO loop may spin
    for rate_hz, spin_us in ((1000.0, 450), (2000.0, 225), (500.0, 450), (1500.0, 300)):
        config = load_config({"service.rate_hz": rate_hz}, env={})
        assert config["rt.spin_us"] == spin_us, rate_hz
        assert config.rt().spin_us == spin_us
        assert spin_us <= 0.5 * 1e6 / rate_hz
    # -1 given is the default; any other value wins over it
    assert load_config({"rt.spin_us": -1}, env={})["rt.spin_us"] == 450
    assert load_config({"rt.spin_us": 200}, env={})["rt.spin_us"] == 200
    with pytest.raises(ConfigError) as info:
        load_config({"rt.spin_us": -2}, env={})
    assert str(info.value) == ("rt.spin_us = -2 (from flag): must be >= 0 us, or -1 for the "
                               "default (45 % of the period, at most 450 us)")


def test_torque_limits_the_dbc_cannot_carry_are_one_line_errors(tmp_path: Path) -> None:
    from eps_rt.resources import dbc_path

    # a huge limit: refused, not an OverflowError of the step count
    with pytest.raises(ConfigError, match=r"limits.torque_limit_nm = 1e\+306 \(from flag\): "
                                          r"beyond .*DBC range \[-10, 10\] Nm"):
        load_config({"limits.torque_limit_nm": 1e306, "safety.ramp_time_s": 1.0,
                     "limits.rate_limit_nm_per_s": 1e307}, env={})
    shipped = '16|16@1- (0.001,0) [-10|10] "Nm" EPS_ECU'
    text = dbc_path().read_text()
    assert shipped in text
    # 12 signed bits carry -2.048..2.047 Nm whatever range the DBC states: 4 Nm cannot be sent
    narrow_bits = tmp_path / "bits12.dbc"
    narrow_bits.write_text(text.replace(shipped, '16|12@1- (0.001,0) [-10|10] "Nm" EPS_ECU'))
    with pytest.raises(ConfigError, match=r"beyond .*DBC range \[-10, 10\] Nm, 12-bit of "):
        load_config({"service.dbc": str(narrow_bits)}, env={})
    assert load_config({"service.dbc": str(narrow_bits), "limits.torque_limit_nm": 2.0,
                        "safety.ramp_time_s": 0.2}, env={})["limits.torque_limit_nm"] == 2.0
    # an offset of half a step: the core's clamped 5.000 would go out as 5.0005
    offset = tmp_path / "offset.dbc"
    offset.write_text(text.replace(shipped, '16|16@1- (0.001,0.0005) [-10|10] "Nm" EPS_ECU'))
    with pytest.raises(ConfigError, match=r"needs a positive factor and an offset that is a "
                                          r"whole number of it \(factor 0.001, offset 0.0005\)"):
        load_config({"service.dbc": str(offset)}, env={})


def test_a_spin_of_a_whole_period_is_refused_without_sched_fifo_too() -> None:
    # eps-sim run and eps-rt hil refuse --spin-us >= the period (rt.spin_us_argument); the
    # service took rt.spin_us = 5000 at 1 kHz with sched_fifo off and its loop never slept
    off = {"rt.sched_fifo": False}
    assert load_config({"rt.spin_us": 999, **off}, env={})["rt.spin_us"] == 999
    for spin_us, rate_hz, period in ((1000, 1000.0, "1000 us at 1000 Hz"),
                                     (5000, 1000.0, "1000 us at 1000 Hz"),
                                     (2000, 500.0, "2000 us at 500 Hz")):
        with pytest.raises(ConfigError) as info:
            load_config({"rt.spin_us": spin_us, "service.rate_hz": rate_hz, **off}, env={})
        assert str(info.value) == (f"rt.spin_us = {spin_us} (from flag): must be below the "
                                   f"period ({period}): a spin of a whole period never sleeps "
                                   f"and keeps a core busy")
    assert load_config({"rt.spin_us": 1999, "service.rate_hz": 500.0, **off},
                       env={})["rt.spin_us"] == 1999


def test_every_safety_key_reaches_its_own_threshold() -> None:
    """Each key with a value of its own, so a threshold fed from another key shows; a time
    shorter than a cycle is one cycle, not 0 (0.0001 s at 1 kHz)."""
    config = load_config({"safety.stale_ticks": 2, "safety.timeout_ticks": 7,
                          "safety.reference_timeout_s": 0.0001, "safety.window_ticks": 50,
                          "safety.e2e_max_rejects": 4, "safety.bus_max_errors": 6,
                          "safety.max_consecutive_overruns": 8,
                          "safety.degraded_recover_ticks": 9, "safety.ramp_time_s": 0.2,
                          "safety.recovery": "auto", "safety.recovery_s": 2.5,
                          "safety.latch": "bus_off"}, env={})
    safety = config.safety()
    assert (safety.stale_ticks, safety.timeout_ticks, safety.reference_timeout_ticks,
            safety.window_ticks, safety.e2e_max_rejects, safety.bus_max_errors,
            safety.max_consecutive_overruns, safety.degraded_recover_ticks) == (
        2, 7, 1, 50, 4, 6, 8, 9)
    assert (safety.ramp_time_s, safety.recovery, safety.recovery_ticks) == (0.2, "auto", 2500)
    assert safety.latch == Fault.BUS_OFF


def test_a_bus_flag_not_given_leaves_the_files_bus_value(tmp_path: Path) -> None:
    """eps-rt run passes --fd as False when it is not given (store_true): the file's
    ``fd = true`` applies then, as its interface does when -i is None."""
    path = write(tmp_path, "[bus]\ninterface = 'virtual'\nfd = true\n")
    given = {"interface": None, "channel": None, "bitrate": None, "fd": False}
    assert load_config(file=path, env={}, bus_given=given).bus == {"interface": "virtual",
                                                                   "fd": True}


def test_a_configs_list_values_are_its_own() -> None:
    """A list default is copied into each config: changing one config's list changes
    neither the next config nor KEYS."""
    config = load_config(env={})
    config.values["safety.latch"].append("shutdown")
    config.values["rt.required"].append("gc")
    again = load_config(env={})
    assert again["safety.latch"] == ["nan_value", "bus_off", "internal"]
    assert again["rt.required"] == [] and KEYS["rt.required"][0] == []


@pytest.mark.parametrize(("key", "digits"), [("service.rate_hz", "1" + "0" * 400),
                                             ("service.duration_s", "1" + "0" * 400),
                                             ("service.duration_s", "-1" + "0" * 400)])
def test_a_toml_integer_beyond_the_float_range_is_a_one_line_refusal(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], key: str, digits: str) -> None:
    """TOML integers load as Python ints of any size: rate_hz = 1000...0 (401 digits) made
    math.isfinite raise OverflowError, a traceback of 'eps-rt run --config'."""
    from eps_rt.cli import main

    section, name = key.split(".")
    path = write(tmp_path, f"[{section}]\n{name} = {digits}\n")
    assert main(["run", "--config", str(path), "--print-config"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    negative = "a negative" if digits.startswith("-") else "an"
    assert captured.err == (f"error: {key} = {negative} integer of 401 digits (from file "
                            f"{path}): beyond the float64 range\n")


LONG = "1" + "0" * 400          # 401 digits


@pytest.mark.parametrize(("args", "env", "message"), [
    # a cross-key refusal of SafetyConfig (which writes the value in all its digits)
    (["--set", f"safety.stale_ticks={LONG}"], {},
     "safety.stale_ticks = an integer of 401 digits (from flag) exceeds safety.timeout_ticks "
     "= 10"),
    (["--set", f"safety.stale_ticks={LONG}0", "--set", f"safety.timeout_ticks={LONG}"], {},
     "safety.stale_ticks = an integer of 402 digits (from flag) exceeds safety.timeout_ticks "
     "= an integer of 401 digits"),
    (["--set", f"rt.priority={LONG}"], {},            # a refusal of RtConfig
     "rt.priority = an integer of 401 digits (from flag): must be within 1..99"),
    (["--set", f"log.ring_cycles=-{LONG}"], {},       # a range of configcheck
     "log.ring_cycles = a negative integer of 401 digits (from flag): must be within "
     "256..4194304"),
    (["--set", f"service.sync={LONG}"], {},           # a text that is no boolean
     "service.sync = a text of 401 digits (from flag): not a boolean (true/false)"),
    (["--set", f"service.rate_hz={LONG}"], {},        # float('1000...0') is inf, no 'inf'
     "service.rate_hz = a text of 401 digits (from flag): beyond the float64 range"),
    ([], {"EPS_RT_SAFETY_STALE_TICKS": "1" + "0" * 5000},
     "safety.stale_ticks = a text of 5001 digits (from env EPS_RT_SAFETY_STALE_TICKS): more "
     "digits than the 4300 Python reads"),
    # 20 digits (2**64 has 20) are still shown as they are
    (["--set", f"log.ring_frames={2 ** 64}"], {},
     f"log.ring_frames = {2 ** 64} (from flag): must be within 256..4194304"),
])
def test_a_long_integer_in_a_refusal_is_shown_by_its_length(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, args: list[str],
        env: dict[str, str], message: str) -> None:
    """A refusal of a 400-digit value printed all its digits, on one line hundreds of columns
    wide ('safety.stale_ticks = 1000...0 (from file F) exceeds safety.timeout_ticks = 10'):
    the key and the reason lost in a terminal. The value is now said by its length."""
    from eps_rt.cli import main

    for name, value in env.items():
        monkeypatch.setenv(name, value)
    assert main(["run", "--print-config", *args]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"error: {message}\n"


def test_a_long_integer_of_a_config_file_is_shown_by_its_length(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from eps_rt.cli import main

    path = write(tmp_path, f"[safety]\nstale_ticks = {LONG}\n")
    assert main(["run", "--config", str(path), "--print-config"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == (f"error: safety.stale_ticks = an integer of 401 digits (from file "
                            f"{path}) exceeds safety.timeout_ticks = 10\n")


def test_an_explicit_limit_equal_to_the_designed_one_is_no_warning() -> None:
    from eps_rt.config import take_designed_limits

    config = load_config({"limits.torque_limit_nm": 3.0}, env={})
    taken, warnings = take_designed_limits(config, {"torque_limit_nm": 3.0}, "pid (F)")
    assert warnings == [] and taken["limits.torque_limit_nm"] == 3.0
    assert taken.sources["limits.torque_limit_nm"] == "flag"


def test_a_limit_a_hair_above_the_designed_one_shows_both_apart() -> None:
    """3.0000001 Nm against a 3 Nm design was warned as '= 3 Nm ... is above the 3 Nm' (both
    at six digits, :g); where the short forms agree both are shown in full."""
    from eps_rt.config import take_designed_limits

    config = load_config({"limits.torque_limit_nm": 3.0000001}, env={})
    _, warnings = take_designed_limits(config, {"torque_limit_nm": 3.0}, "pid (F)")
    assert warnings == ["limits.torque_limit_nm = 3.0000001 Nm (from flag) is above the 3.0 Nm "
                        "that pid (F) was designed and checked at (its design.loop_limits)"]


@pytest.mark.parametrize("text", ["digits", "10digits", "1e3 digits", "twelve"])
def test_a_text_that_is_no_integer_is_not_called_too_many_digits(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, text: str) -> None:
    """The digit-limit refusal was chosen by 'digits' appearing in int()'s ValueError, whose
    message quotes the text: --set safety.stale_ticks=digits (or an env value '10digits') was
    refused as 'more digits than the 4300 Python reads', a text of no digits or two. Only a
    text of an integer's form is that; any other is 'not an integer', from a flag or the
    environment alike."""
    from eps_rt.cli import main

    assert main(["run", "--print-config", "--set", f"safety.stale_ticks={text}"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"error: safety.stale_ticks = {text!r} (from flag): not an integer\n"
    monkeypatch.setenv("EPS_RT_SAFETY_STALE_TICKS", text)
    assert main(["run", "--print-config"]) == 1
    assert capsys.readouterr().err == (f"error: safety.stale_ticks = {text!r} (from env "
                                       f"EPS_RT_SAFETY_STALE_TICKS): not an integer\n")
