"""eps_rt.configcheck: every range of the run config at both its ends, each refusal naming its key.

Each bound here was found unpinned by a mutation round: moving it (an off-by-one, ``<`` for
``<=``, a check dropped, a message naming another key) passed every other config test.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from eps_rt.config import load_config
from eps_rt.errors import ConfigError


def _refusal(given: dict, **kwargs) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(given, env={}, **kwargs)
    return str(info.value)


@pytest.mark.parametrize(("given", "message"), [
    ({"service.duration_s": -0.5}, "service.duration_s = -0.5 (from flag): must be >= 0 s"),
    ({"service.status_rate_hz": 0.5},
     "service.status_rate_hz = 0.5 (from flag): must be within 1 Hz..the loop rate"),
    ({"service.status_rate_hz": 1000.5},
     "service.status_rate_hz = 1000.5 (from flag): must be within 1 Hz..the loop rate"),
    ({"service.sync_timeout_us": 1e6 + 1},
     "service.sync_timeout_us = 1000001.0 (from flag): must be within 0..1000000 us (a stop "
     "waits for the cycle)"),
    ({"service.sync_timeout_us": -1.0},
     "service.sync_timeout_us = -1.0 (from flag): must be within 0..1000000 us (a stop waits "
     "for the cycle)"),
    ({"service.controller": ""},
     "service.controller = '' (from flag): name an artifact or give a path"),
    ({"safety.ramp_time_s": 10.5},
     "safety.ramp_time_s = 10.5 (from flag): must be <= 10 s (SIGTERM and SAFE_STOP wait for "
     "the ramp to reach 0 Nm)"),
    ({"log.flush_interval_s": 1.5},
     "log.flush_interval_s = 1.5 (from flag): must be <= 1 s (a killed run loses at most 1 s)"),
    ({"log.compression": "gzip"}, "log.compression = 'gzip' (from flag): choose zstd, lz4 or none"),
    ({"log.ring_cycles": 255}, "log.ring_cycles = 255 (from flag): must be within 256..4194304"),
    ({"log.ring_cycles": 4194305},
     "log.ring_cycles = 4194305 (from flag): must be within 256..4194304"),
    ({"log.ring_frames": 255}, "log.ring_frames = 255 (from flag): must be within 256..4194304"),
    ({"log.ring_frames": 4194305},
     "log.ring_frames = 4194305 (from flag): must be within 256..4194304"),
    ({"limits.torque_limit_nm": -1.0}, "limits.torque_limit_nm = -1.0 (from flag): must be > 0"),
    # one resolution step (0.001 Nm) beyond the shipped DBC's +-10 Nm
    ({"limits.torque_limit_nm": 10.001},
     "limits.torque_limit_nm = 10.001 (from flag): beyond EPS_MotorTorqueCmd.MotorTorqueRequest's "
     "DBC range [-10, 10] Nm of the shipped eps.dbc"),
])
def test_a_value_out_of_range_is_refused_naming_its_key(given: dict, message: str) -> None:
    assert _refusal(given) == message


@pytest.mark.parametrize("key", ["limits.torque_limit_nm", "limits.rate_limit_nm_per_s",
                                 "safety.ramp_time_s", "safety.reference_timeout_s",
                                 "safety.recovery_s", "log.flush_interval_s"])
def test_zero_is_refused_where_a_value_must_be_positive(key: str) -> None:
    # a 0 s ramp divided the torque limit by zero; a 0 s flush interval closed a chunk per
    # message; a 0 Nm torque limit is a service that commands nothing
    assert _refusal({key: 0.0}) == f"{key} = 0.0 (from flag): must be > 0"


@pytest.mark.parametrize("given", [
    {"service.status_rate_hz": 1.0},
    {"service.status_rate_hz": 1000.0},                     # the loop rate itself
    {"service.sync_timeout_us": 0.0},
    {"service.sync_timeout_us": 1e6},
    {"service.duration_s": 0.0},
    {"safety.ramp_time_s": 10.0},
    {"log.flush_interval_s": 1.0},
    {"log.ring_cycles": 256, "log.ring_frames": 256},
    {"log.ring_cycles": 1 << 22, "log.ring_frames": 1 << 22},
    {"limits.rate_limit_nm_per_s": 40.0},                   # 4 Nm over 0.1 s: exactly 40 Nm/s
    {"limits.torque_limit_nm": 10.0006},    # the clamp's whole 0.001 Nm steps: 10.000 is sent
    {"rt.required": "affinity"},                            # rt.cpu = -1 pins: affinity is on
])
def test_the_ends_of_each_range_are_accepted(given: dict) -> None:
    config = load_config(given, env={})
    for key, value in given.items():
        if key != "rt.required":
            assert config[key] == value, key


def _bus_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bus.toml"
    path.write_text(f"[bus]\n{text}\n")
    return path


@pytest.mark.parametrize(("text", "message"), [
    ("bitrate = 0", "bus.bitrate = 0 (from file {path}): must be a positive integer [bit/s]"),
    ("bitrate = -500000",
     "bus.bitrate = -500000 (from file {path}): must be a positive integer [bit/s]"),
    ("bitrate = true", "bus.bitrate = True (from file {path}): must be a positive integer [bit/s]"),
    ("channel = true", "bus.channel = True (from file {path}): must be a string or number"),
])
def test_a_bad_bus_value_of_the_file_is_refused(tmp_path: Path, text: str, message: str) -> None:
    path = _bus_file(tmp_path, text)
    assert _refusal({}, file=path) == message.format(path=path)


def test_a_channel_number_of_the_file_is_passed_on(tmp_path: Path) -> None:
    # python-can's pcan/kvaser/ixxat channels are numbers
    assert load_config(file=_bus_file(tmp_path, "channel = 0"), env={}).bus == {"channel": 0}


def test_a_dbc_with_a_negative_factor_for_the_command_is_refused(tmp_path: Path) -> None:
    from eps_rt.resources import dbc_path

    shipped = '(0.001,0) [-10|10] "Nm" EPS_ECU'
    text = dbc_path().read_text()
    assert shipped in text
    reversed_dbc = tmp_path / "reversed.dbc"
    reversed_dbc.write_text(text.replace(shipped, '(-0.001,0) [-10|10] "Nm" EPS_ECU'))
    assert _refusal({"service.dbc": str(reversed_dbc)}) == (
        f"service.dbc = '{reversed_dbc}': EPS_MotorTorqueCmd.MotorTorqueRequest needs a positive "
        f"factor and an offset that is a whole number of it (factor -0.001, offset 0)")


def test_every_real_time_key_reaches_its_own_setting() -> None:
    """Each key with a value other than its default and other than its neighbours', so a
    setting fed from another key (or a constant) shows."""
    rt = load_config({"rt.sched_fifo": False, "rt.priority": 10, "rt.cpu": 0,
                      "rt.mlockall": True, "rt.timer_slack_ns": 50, "rt.gc_freeze": False,
                      "rt.spin_us": 120, "rt.required": "mlockall"}, env={}).rt()
    assert (rt.sched_fifo, rt.priority, rt.cpu, rt.mlockall, rt.timer_slack_ns, rt.gc_freeze,
            rt.spin_us, rt.required) == (False, 10, 0, True, 50, False, 120, ("mlockall",))


def test_the_loop_period_is_rounded_to_the_nearest_nanosecond() -> None:
    # 1500 Hz: 666666.67 ns, so 666667 (truncated, the loop would run 1 ns a cycle fast)
    assert load_config({"service.rate_hz": 1500.0}, env={}).period_ns == 666_667


def test_a_ramp_a_hair_too_steep_shows_both_slopes_apart() -> None:
    """4 Nm over 0.1 s needs 40 Nm/s; a rate limit of 39.9999999 was refused as 'needs 40
    Nm/s, above limits.rate_limit_nm_per_s = 40' (both at six digits): now shown in full."""
    assert _refusal({"limits.rate_limit_nm_per_s": 39.9999999}) == (
        "safety.ramp_time_s = 0.1 s (from default) needs 40.0 Nm/s, above "
        "limits.rate_limit_nm_per_s = 39.9999999 (from flag)")
    assert _refusal({"limits.rate_limit_nm_per_s": 10.0}) == (     # apart at :g: as before
        "safety.ramp_time_s = 0.1 s (from default) needs 40 Nm/s, above "
        "limits.rate_limit_nm_per_s = 10 (from flag)")


def test_a_dbc_without_a_stated_range_is_bounded_by_its_bits(tmp_path: Path) -> None:
    """[0|0] states no range (cantools: None): the 16 signed bits of 0.001 Nm carry
    +-32.767 Nm, so the 4 Nm default passes and 40 Nm is refused naming the bits (a missing
    minimum taken as 0 refused every negative command)."""
    from eps_rt.resources import dbc_path

    shipped = '(0.001,0) [-10|10] "Nm" EPS_ECU'
    text = dbc_path().read_text()
    assert shipped in text
    open_range = tmp_path / "norange.dbc"
    open_range.write_text(text.replace(shipped, '(0.001,0) [0|0] "Nm" EPS_ECU'))
    assert load_config({"service.dbc": str(open_range)}, env={})["limits.torque_limit_nm"] == 4.0
    assert _refusal({"service.dbc": str(open_range), "limits.torque_limit_nm": 40.0,
                     "safety.ramp_time_s": 1.0}) == (
        f"limits.torque_limit_nm = 40.0 (from flag): beyond "
        f"EPS_MotorTorqueCmd.MotorTorqueRequest's DBC range [-inf, inf] Nm, 16-bit of "
        f"{open_range}")


@pytest.mark.parametrize(("env", "message"), [
    ({"EPS_RT_SAFETY_STALE_TICKS": "0"},
     "safety.stale_ticks = 0 (from env EPS_RT_SAFETY_STALE_TICKS): must be an integer >= 1"),
    ({"EPS_RT_SAFETY_STALE_TICKS": "20"},
     "safety.stale_ticks = 20 (from env EPS_RT_SAFETY_STALE_TICKS) exceeds "
     "safety.timeout_ticks = 10"),
    ({"EPS_RT_SAFETY_MAX_CONSECUTIVE_OVERRUNS": "-1"},
     "safety.max_consecutive_overruns = -1 (from env EPS_RT_SAFETY_MAX_CONSECUTIVE_OVERRUNS): "
     "must be an integer >= 0"),
    ({"EPS_RT_SAFETY_RECOVERY": "sometimes"},
     "safety.recovery = 'sometimes' (from env EPS_RT_SAFETY_RECOVERY): choose never or auto"),
    ({"EPS_RT_SAFETY_LATCH": "bus_off,gremlins"},
     "safety.latch = ['bus_off', 'gremlins'] (from env EPS_RT_SAFETY_LATCH): unknown fault "
     "'gremlins' (known: "),
    ({"EPS_RT_RT_PRIORITY": "100"},
     "rt.priority = 100 (from env EPS_RT_RT_PRIORITY): must be within 1..99"),
    ({"EPS_RT_RT_CPU": "-3"},
     "rt.cpu = -3 (from env EPS_RT_RT_CPU): a CPU number, -1 (auto) or -2 (leave)"),
    ({"EPS_RT_RT_TIMER_SLACK_NS": "-1"},
     "rt.timer_slack_ns = -1 (from env EPS_RT_RT_TIMER_SLACK_NS): must be >= 0"),
    ({"EPS_RT_RT_REQUIRED": "turbo"},
     "rt.required = ['turbo'] (from env EPS_RT_RT_REQUIRED): unknown setting 'turbo' (known: "),
])
def test_the_safety_and_real_time_checks_name_the_source_too(env: dict, message: str) -> None:
    """The state machine's and the real-time settings' own checks (SafetyConfig, RtConfig,
    parse_faults) named key and value but not where the value came from, as every other
    refusal of the run config does: a unit file's Environment= and a config file looked
    alike ('safety.stale_ticks = 0: must be an integer >= 1')."""
    with pytest.raises(ConfigError) as info:
        load_config(env=env)
    assert str(info.value).startswith(message)


@pytest.mark.parametrize("limit", [1e-300, 0.0009])
def test_a_torque_limit_below_one_command_step_is_refused(limit: float) -> None:
    # the core clamps to whole 1 mNm steps of MotorTorqueRequest: such a limit was accepted
    # and the service commanded 0 Nm for ever, without a word
    assert _refusal({"limits.torque_limit_nm": limit}) == (
        f"limits.torque_limit_nm = {limit!r} (from flag): below one step of "
        f"EPS_MotorTorqueCmd.MotorTorqueRequest (0.001 Nm in the shipped eps.dbc): every "
        f"command would be 0 Nm")
    assert load_config({"limits.torque_limit_nm": 0.001}, env={})[
        "limits.torque_limit_nm"] == 0.001


@pytest.mark.parametrize(("key", "largest", "message"), [
    ("rt.cpu", 2 ** 31 - 2, "no CPU number (sched_setaffinity takes up to 2147483646)"),
    ("rt.timer_slack_ns", 2 ** 64 - 1,
     "must be <= 18446744073709551615 ns (prctl's unsigned long)"),
])
def test_a_cpu_or_timer_slack_the_os_call_cannot_take_is_refused(
        capsys: pytest.CaptureFixture[str], key: str, largest: int, message: str) -> None:
    """rt.cpu = 2**31 passed the config and ended 'eps-rt run' in a traceback (OverflowError
    'CPU number too large' of os.sched_setaffinity); rt.timer_slack_ns = 2**64 passed too and
    ctypes.c_ulong wrapped it to 0, which prctl takes as 'the default slack', reported as
    applied. Both are refused before the run now; the largest value the call takes passes."""
    from eps_rt.cli import main

    assert load_config({key: largest}, env={})[key] == largest
    assert main(["run", "--print-config", "--set", f"{key}={largest + 1}"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"error: {key} = {largest + 1} (from flag): {message}\n"
