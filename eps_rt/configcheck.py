"""Which values of the ``eps-rt run`` configuration are acceptable: ranges, policy bounds and
the checks between keys (the torque limit against the DBC, the ramp against the rate limit,
the spin against the period, ``rt.required`` against the settings that are on).

Kept apart from :mod:`eps_rt.config`, which says what the keys are and where each value comes
from (flags, environment, file, defaults); :func:`eps_rt.config.load_config` calls
:func:`validate_bus` and :func:`validate_config` on what it resolved. Every refusal is a
:class:`~eps_rt.errors.ConfigError` naming the key, the value and its source.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from eps_rt.errors import ConfigError, shown, shown_apart
from eps_rt.rt import default_spin_us, fifo_spin_limit_us

if TYPE_CHECKING:
    from eps_rt.config import Config

MAX_RAMP_TIME_S = 10.0
"""Longest accepted ``safety.ramp_time_s`` [s]: a stop waits until the ramp reaches 0 Nm."""
# The two bounds below are safety policy, not physics: values a bench engineer would accept.
MAX_REFERENCE_TIMEOUT_S = 1.0
"""Longest accepted ``safety.reference_timeout_s`` [s]. EPS_TorqueReference comes at 100 Hz or
faster (dbc/eps.dbc); 1 s is 100 missed frames at the slowest rate and 1000 cycles of the 1 kHz
torque loop tracking a stale reference. Beyond that the reference is lost, not late, and a
timeout that long (1e9 s) means the service never stops on a lost supervisor."""
MAX_RECOVERY_S = 300.0
"""Longest accepted ``safety.recovery_s`` [s]. The automatic re-arm of ``safety.recovery =
"auto"`` is for faults that clear by themselves (a supervisor restarted, a burst of bus
errors); a wait of more than a few minutes is no automatic recovery any more, and whoever wants
none says ``safety.recovery = "never"``."""

MAX_CPU = 2 ** 31 - 2
"""Largest ``rt.cpu`` os.sched_setaffinity takes (it raises OverflowError above INT_MAX - 1)."""
MAX_TIMER_SLACK_NS = 2 ** 64 - 1
"""Largest ``rt.timer_slack_ns`` prctl(PR_SET_TIMERSLACK) takes (an unsigned long)."""


def validate_bus(bus: Mapping[str, Any], file: Any) -> None:
    """Types of the ``[bus]`` keys of a config file (python-can would pass them on unchecked)."""
    expected = {"interface": (str, "a string"), "channel": ((str, int), "a string or number"),
                "bitrate": (int, "a positive integer [bit/s]"), "fd": (bool, "true or false")}
    for key, value in bus.items():
        kind, what = expected[key]
        bad_type = (isinstance(value, bool) and kind is not bool) or not isinstance(value, kind)
        if bad_type or (key == "bitrate" and value <= 0):
            raise ConfigError(f"bus.{key} = {shown(value)} (from file {file}): must be {what}")


def validate_config(config: Config) -> None:
    """Refuse a value out of range or inconsistent with another (ConfigError naming the key,
    the value and its source); fills in ``rt.spin_us = -1`` as the default of the rate."""
    v, src = config.values, config.sources

    def bad(key: str, why: str) -> ConfigError:
        return ConfigError(f"{key} = {shown(v[key])} (from {src[key]}): {why}")

    if not 500.0 <= v["service.rate_hz"] <= 2000.0:
        raise bad("service.rate_hz", "must be within 500..2000 Hz")
    if v["service.duration_s"] < 0:
        raise bad("service.duration_s", "must be >= 0 s")
    if not 1.0 <= v["service.status_rate_hz"] <= v["service.rate_hz"]:
        raise bad("service.status_rate_hz", "must be within 1 Hz..the loop rate")
    if not 0 <= v["service.sync_timeout_us"] <= 1e6:  # a cycle, and so a stop, waits for it
        raise bad("service.sync_timeout_us", "must be within 0..1000000 us (a stop waits for "
                                             "the cycle)")
    if not v["service.controller"]:
        raise bad("service.controller", "name an artifact or give a path")
    for key in ("limits.torque_limit_nm", "limits.rate_limit_nm_per_s", "safety.ramp_time_s",
                "safety.reference_timeout_s", "safety.recovery_s", "log.flush_interval_s"):
        if not v[key] > 0:
            raise bad(key, "must be > 0")
    if v["safety.ramp_time_s"] > MAX_RAMP_TIME_S:  # a stop waits for the ramp to reach 0 Nm
        raise bad("safety.ramp_time_s", f"must be <= {MAX_RAMP_TIME_S:g} s (SIGTERM and "
                                        f"SAFE_STOP wait for the ramp to reach 0 Nm)")
    if v["safety.reference_timeout_s"] > MAX_REFERENCE_TIMEOUT_S:
        raise bad("safety.reference_timeout_s",
                  f"must be <= {MAX_REFERENCE_TIMEOUT_S:g} s (safety policy: a CAN reference "
                  f"older than that is lost, not late; EPS_TorqueReference comes at 100 Hz or "
                  f"faster)")
    if v["safety.recovery_s"] > MAX_RECOVERY_S:
        raise bad("safety.recovery_s",
                  f"must be <= {MAX_RECOVERY_S:g} s (safety policy: a longer fault-free wait is "
                  f"no automatic re-arm; for none set safety.recovery = never)")
    _check_torque_limit_in_dbc(v["limits.torque_limit_nm"], v["service.dbc"], bad)
    if v["log.flush_interval_s"] > 1.0:
        raise bad("log.flush_interval_s", "must be <= 1 s (a killed run loses at most 1 s)")
    if v["log.compression"] not in ("zstd", "lz4", "none"):
        raise bad("log.compression", "choose zstd, lz4 or none")
    for key in ("log.ring_cycles", "log.ring_frames"):
        if not 256 <= v[key] <= 1 << 22:
            raise bad(key, "must be within 256..4194304")
    if v["rt.cpu"] > MAX_CPU:           # os.sched_setaffinity: OverflowError, a traceback
        raise bad("rt.cpu", f"no CPU number (sched_setaffinity takes up to {MAX_CPU})")
    if v["rt.timer_slack_ns"] > MAX_TIMER_SLACK_NS:  # ctypes.c_ulong would wrap it, 2**64 to 0
        raise bad("rt.timer_slack_ns", f"must be <= {MAX_TIMER_SLACK_NS} ns (prctl's unsigned "
                                       f"long)")
    if v["rt.spin_us"] < -1:
        raise bad("rt.spin_us", "must be >= 0 us, or -1 for the default (45 % of the period, "
                                "at most 450 us)")
    if v["rt.spin_us"] == -1:           # the default: as long as this host's wake-up latency
        v["rt.spin_us"] = default_spin_us(1.0 / v["service.rate_hz"])
    period_us = 1e6 / v["service.rate_hz"]
    if v["rt.spin_us"] >= period_us:    # as eps-sim run and eps-rt hil (spin_us_argument)
        raise bad("rt.spin_us", f"must be below the period ({period_us:g} us at "
                                f"{v['service.rate_hz']:g} Hz): a spin of a whole period never "
                                f"sleeps and keeps a core busy")
    spin_max_us = fifo_spin_limit_us(1.0 / v["service.rate_hz"])
    if v["rt.sched_fifo"] and v["rt.spin_us"] > spin_max_us:
        raise bad("rt.spin_us", f"must be <= {spin_max_us:g} us (half the period) with "
                                f"rt.sched_fifo: a real-time loop that hardly sleeps is "
                                f"throttled by the kernel for 50 ms of each second "
                                f"(sched_rt_runtime_us); set rt.sched_fifo = false to spin "
                                f"longer")
    slope = v["limits.torque_limit_nm"] / v["safety.ramp_time_s"]
    if slope > v["limits.rate_limit_nm_per_s"]:
        needs, limit = shown_apart(slope, v["limits.rate_limit_nm_per_s"])
        raise ConfigError(
            f"safety.ramp_time_s = {v['safety.ramp_time_s']} s (from {src['safety.ramp_time_s']})"
            f" needs {needs} Nm/s, above limits.rate_limit_nm_per_s = {limit}"
            f" (from {src['limits.rate_limit_nm_per_s']})")
    required = v["rt.required"]
    if "all" in required and len(required) > 1:     # rt.py would call 'all' unknown
        raise bad("rt.required", "'all' stands alone: it requires every real-time setting "
                                 "that is on; or name the settings without it")
    for check in (config.safety, config.rt):   # their own ranges, named with the source
        try:
            check()
        except ConfigError as error:
            raise _with_source(error, v, src) from None
    _validate_rt_required(config)


def _with_source(error: ConfigError, v: Mapping[str, Any], src: Mapping[str, str]
                 ) -> ConfigError:
    """A refusal of `SafetyConfig`, `RtConfig` or `parse_faults` ("safety.stale_ticks = 0:
    ...", "rt.required: unknown setting ...") with the value's source after it, as the
    other refusals of the config say it, and every value it names shown as `shown` shows it
    (those classes write ``{value}``: a long integer in all its digits)."""
    text = str(error)
    for key in sorted(src, key=len, reverse=True):
        rest = text[len(key):]
        if not text.startswith(key):
            continue
        for value in (f" = {v[key]!r}", f" = {v[key]}"):
            if rest.startswith(value):
                rest = rest[len(value):]
                break
        else:
            if not rest.startswith(":"):
                continue
        for other in sorted(src, key=len, reverse=True):    # "exceeds safety.timeout_ticks = N"
            if isinstance(v[other], int) and shown(v[other]) != repr(v[other]):
                rest = rest.replace(f"{other} = {v[other]}", f"{other} = {shown(v[other])}")
        return ConfigError(f"{key} = {shown(v[key])} (from {src[key]}){rest}")
    return error


def _check_torque_limit_in_dbc(limit_nm: float, dbc: str, bad: Any) -> None:
    """Refuse a torque limit the DBC in use cannot carry (``service.dbc``, default the shipped).

    The core clamps the command to whole resolution steps of the limit; a command beyond the
    signal's DBC range would be refused by the packer mid-run (a stop without the ramp), so the
    largest command must fit on both sides before any frame is sent.
    """
    from eps_rt.core import COMMAND_MESSAGE, COMMAND_SIGNAL, command_signal
    from eps_rt.dbc import raw_limits

    try:
        request = command_signal(dbc)
    except Exception as error:   # CodecError naming the file, or a DBC without the message
        raise ConfigError(f"service.dbc = {dbc or '(shipped eps.dbc)'!r}: {error}") from None
    minimum = -math.inf if request.minimum is None else float(request.minimum)
    maximum = math.inf if request.maximum is None else float(request.maximum)
    low, high = raw_limits(request, minimum, maximum)
    scale, offset = float(request.scale), float(request.offset)
    where = dbc or "the shipped eps.dbc"
    if scale <= 0 or not math.isclose(offset / scale, round(offset / scale), abs_tol=1e-6):
        # the core clamps to whole multiples of the resolution: an offset off that grid (or a
        # reversed scale) would put a clamped command between two raw values, beyond the limit
        raise ConfigError(f"service.dbc = {where!r}: {COMMAND_MESSAGE}.{COMMAND_SIGNAL} needs a "
                          f"positive factor and an offset that is a whole number of it (factor "
                          f"{scale:g}, offset {offset:g})")
    tolerance = scale * 1e-6
    # a limit a whole step beyond the range is refused as it is: a huge one would overflow
    # the step count (1e306 / 0.001); nearer, the clamp's whole steps decide
    largest = limit_nm if limit_nm > max(abs(low), abs(high)) + scale else \
        math.floor(limit_nm / scale + 1e-9) * scale
    if largest < scale:
        # clamped to whole steps, a limit below one step is 0 Nm: a service that never
        # commands any torque, without a word
        raise bad("limits.torque_limit_nm",
                  f"below one step of {COMMAND_MESSAGE}.{COMMAND_SIGNAL} ({scale:g} Nm in "
                  f"{where}): every command would be 0 Nm")
    if largest > high + tolerance or -largest < low - tolerance:
        bits = f", {request.length}-bit" if (low, high) != (minimum, maximum) else ""
        raise bad("limits.torque_limit_nm",
                  f"beyond {COMMAND_MESSAGE}.{COMMAND_SIGNAL}'s DBC range "
                  f"[{minimum:g}, {maximum:g}] Nm{bits} of {where}")


RT_SWITCHES = {"sched_fifo": "rt.sched_fifo", "affinity": "rt.cpu", "mlockall": "rt.mlockall",
               "timer_slack": "rt.timer_slack_ns", "gc": "rt.gc_freeze"}
"""The key that turns each real-time setting of ``rt.required`` on or off."""


def _validate_rt_required(config: Config) -> None:
    """Refuse requiring a real-time setting the config turns off (``--no-rt``, ``rt.cpu = -2``).

    A setting that is off is never tried, so never refused: requiring it would pass silently
    with the setting missing. ``["all"]`` requires the settings that are on, and at least one.
    """
    v, src = config.values, config.sources
    on = {"sched_fifo": v["rt.sched_fifo"], "affinity": v["rt.cpu"] != -2,
          "mlockall": v["rt.mlockall"], "timer_slack": v["rt.timer_slack_ns"] != 0,
          "gc": v["rt.gc_freeze"]}
    required = v["rt.required"]
    where = f"rt.required = {shown(required)} (from {src['rt.required']})"
    if required == ["all"]:
        if not any(on.values()):
            raise ConfigError(f"{where}: every real-time setting is off, so nothing could be "
                              f"refused; turn one on or require none")
        return
    for name in required:
        key = RT_SWITCHES[name]
        if not on[name]:
            raise ConfigError(f"{where}: requires {name}, but {key} = {shown(v[key])} (from "
                              f"{src[key]}) turns it off")
