"""Configuration of ``eps-rt run``: TOML file, environment, flags; every key has a default.

Sources, first value wins (the order of python-can's ``can.util.load_config``):

1. a flag of ``eps-rt run`` (``--rate``, ``--torque-limit``, ... or ``--set SECTION.KEY=VALUE``
   for any key),
2. the environment, ``EPS_RT_<SECTION>_<KEY>`` (e.g. ``EPS_RT_SERVICE_RATE_HZ=500``),
3. the TOML file of ``--config`` (or ``EPS_RT_CONFIG``),
4. the default of :data:`KEYS`.

The CAN bus itself is configured the python-can way (``-i/-c/-b/--fd``, CAN_INTERFACE,
CAN_CHANNEL, CAN_BITRATE, python-can's own config file); a ``[bus]`` table in the TOML file
fills in only what neither a flag nor the environment gave, before python-can's config file.
``deploy/eps-rt.example.toml`` lists every key with its default and meaning.

An unknown key (in the file, or an ``EPS_RT_<SECTION>_...`` variable of a section that names
no key), a wrong type or a value out of range is a :class:`~eps_rt.errors.ConfigError`
naming the key, the value and where it came from; the ranges and the checks between keys are
:mod:`eps_rt.configcheck`.
"""

from __future__ import annotations

import math
import os
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eps_rt.configcheck import validate_bus, validate_config
from eps_rt.errors import ConfigError, beyond_float, shown, shown_apart
from eps_rt.rt import RtConfig
from eps_rt.safety import SafetyConfig, parse_faults
from eps_rt.tomlfile import load_toml

KEYS: dict[str, tuple[Any, str]] = {
    "service.controller": ("default", "artifact name (controllers/artifacts; 'default' is the "
                                      "one controllers/artifacts/DEFAULT names) or path"),
    "service.rate_hz": (1000.0, "loop rate [Hz], 500..2000"),
    "service.reference": ("can", "can | step[:A] | sine:F[:A] | chirp[:F0:F1:T[:A]] | "
                                 "manoeuvre | FILE.csv"),
    "service.log": ("", "MCAP log file ('' for none; {time} becomes the UTC start time)"),
    "service.duration_s": (0.0, "stop after this time [s]; 0 runs until SIGINT/SIGTERM"),
    "service.sync": (False, "tick on EPS_TorqueSensor arrival, clock as fallback"),
    "service.sync_timeout_us": (200.0, "--sync: wait this long past the clock deadline [us], "
                                       "at most 1e6"),
    "service.status_rate_hz": (100.0, "EPS_ControllerStatus rate [Hz]"),
    "service.dbc": ("", "DBC file ('' for the shipped eps.dbc)"),
    "limits.torque_limit_nm": (4.0, "largest |motor torque command| [Nm]"),
    "limits.rate_limit_nm_per_s": (1000.0, "largest |d command/dt| [Nm/s]"),
    "safety.stale_ticks": (3, "sample older than this [cycles]: DEGRADED"),
    "safety.timeout_ticks": (10, "torque/velocity older than this [cycles]: SAFE_STOP"),
    "safety.reference_timeout_s": (0.05, "CAN reference older than this [s]: SAFE_STOP; "
                                         "at most 1"),
    "safety.window_ticks": (100, "window for counting E2E rejects and bus errors [cycles]"),
    "safety.e2e_max_rejects": (5, "E2E rejects within the window that stop"),
    "safety.bus_max_errors": (3, "bus errors within the window that stop"),
    "safety.max_consecutive_overruns": (0, "missed deadlines in a row that stop (0: off)"),
    "safety.degraded_recover_ticks": (10, "clean cycles from DEGRADED back to ACTIVE"),
    "safety.ramp_time_s": (0.1, "stop ramp from the torque limit to 0 [s], at most 10"),
    "safety.recovery": ("never", "never | auto: re-arm SAFE_STOP once faults cleared"),
    "safety.recovery_s": (1.0, "fault-free time before an automatic re-arm [s], at most 300"),
    "safety.latch": (["nan_value", "bus_off", "internal"], "faults that go to FAULT (latched)"),
    "rt.sched_fifo": (True, "SCHED_FIFO for the loop's thread"),
    "rt.priority": (49, "SCHED_FIFO priority 1..99"),
    "rt.cpu": (-1, "pin the loop to this CPU; -1 last allowed CPU, -2 do not pin"),
    "rt.mlockall": (True, "mlockall(MCL_CURRENT | MCL_FUTURE)"),
    "rt.timer_slack_ns": (1, "prctl(PR_SET_TIMERSLACK) [ns]; 0 leaves it"),
    "rt.gc_freeze": (True, "gc.freeze() + gc.disable() in the loop"),
    "rt.spin_us": (-1, "busy-wait before each deadline [us]; -1: 45 % of the period, at "
                       "most 450 us (eps_rt.rt.default_spin_us)"),
    "rt.required": ([], "settings whose refusal is fatal: sched_fifo, affinity, mlockall, "
                        "timer_slack, gc (or 'all': those that are on); each must be on"),
    "log.frames": (True, "log every received and sent frame (/can/rx, /can/tx)"),
    "log.compression": ("zstd", "zstd | lz4 | none"),
    "log.flush_interval_s": (0.5, "close the open MCAP chunk at least this often [s]"),
    "log.ring_cycles": (8192, "shared-memory ring size for cycle records"),
    "log.ring_frames": (32768, "shared-memory ring size for frames"),
}
"""Every key: ``section.key -> (default, help)``; the default's type is the key's type."""

_INTEGER_TEXT = re.compile(r"\s*[+-]?\d+(?:_\d+)*\s*")
"""What int() reads as a decimal integer; a ValueError on such a text is its digit limit."""

BUS_KEYS = ("interface", "channel", "bitrate", "fd")
BUS_ENV = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL", "bitrate": "CAN_BITRATE",
           "fd": "CAN_FD"}
def env_name(key: str) -> str:
    """Environment variable of a key: ``service.rate_hz`` -> ``EPS_RT_SERVICE_RATE_HZ``."""
    return "EPS_RT_" + key.replace(".", "_").upper()


def _coerce(key: str, value: Any, source: str) -> Any:
    """Value of ``key`` in the default's type; strings (env, --set) are parsed."""
    default = KEYS[key][0]
    where = f"{key} = {shown(value)} (from {source})"       # 400 digits: by their length
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(value, str) and value.strip().lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{where}: not a boolean (true/false)")
    if isinstance(default, int):
        if isinstance(value, str):
            try:
                value = int(value.strip())
            except ValueError:
                # the digits of an integer longer than int_max_str_digits are not "not one";
                # told by the text's form (int()'s message quotes the text, which may hold
                # the word 'digits')
                why = (f"more digits than the {sys.get_int_max_str_digits()} Python reads"
                       if _INTEGER_TEXT.fullmatch(value) else "not an integer")
                raise ConfigError(f"{where}: {why}") from None
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: not an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, str):
            try:
                text, value = value, float(value.strip())
            except ValueError:
                raise ConfigError(f"{where}: not a number") from None
            if math.isinf(value) and "inf" not in text.lower():     # 400 digits, not "inf"
                raise ConfigError(f"{where}: beyond the float64 range")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: not a number")
        if beyond_float(value):                 # math.isfinite would overflow
            raise ConfigError(f"{where}: beyond the float64 range")   # `where` says its digits
        if not math.isfinite(value):
            raise ConfigError(f"{where}: not finite")
        return float(value)
    if isinstance(default, list):
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{where}: not a list of names")
        return value
    if not isinstance(value, str):
        raise ConfigError(f"{where}: not a string")
    return value


def read_toml(path: str | Path, what: str = "config file") -> dict[str, Any]:
    """Flat ``section.key -> value`` of a TOML config file (``[bus]`` kept as ``bus.*``);
    ``what`` names the file in a refusal (``"config file (EPS_RT_CONFIG)"``)."""
    data = load_toml(path, what, ConfigError)
    flat: dict[str, Any] = {}
    for section, table in data.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{what} '{path}': top-level key {section!r} must be a "
                              f"[section] table")
        for key, value in table.items():
            name = f"{section}.{key}"
            if section == "bus":
                if key not in BUS_KEYS:
                    raise ConfigError(f"{what} '{path}': unknown key {name!r} "
                                      f"(bus keys: {', '.join(BUS_KEYS)})")
            elif name not in KEYS:
                raise ConfigError(f"{what} '{path}': unknown key {name!r}")
            flat[name] = value
    return flat


@dataclass(frozen=True)
class Config:
    """The effective configuration.

    Attributes
    ----------
    values : dict
        ``section.key -> value`` for every key of :data:`KEYS`.
    sources : dict
        ``section.key -> "flag" | "env EPS_RT_..." | "file PATH" | "default"``.
    bus : dict
        ``[bus]`` values of the file that neither a flag nor the environment set.
    """

    values: dict[str, Any]
    sources: dict[str, str]
    bus: dict[str, Any]

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    @property
    def rate_hz(self) -> float:
        return float(self.values["service.rate_hz"])

    @property
    def dt_s(self) -> float:
        """Loop period [s]."""
        return 1.0 / self.rate_hz

    @property
    def period_ns(self) -> int:
        """Loop period [ns]."""
        return round(1e9 / self.rate_hz)

    def ticks(self, seconds: float) -> int:
        """A time as whole loop cycles (at least 1)."""
        return max(1, round(seconds * self.rate_hz))

    def safety(self) -> SafetyConfig:
        """The state machine's thresholds in cycles."""
        v = self.values
        return SafetyConfig(
            stale_ticks=v["safety.stale_ticks"], timeout_ticks=v["safety.timeout_ticks"],
            reference_timeout_ticks=self.ticks(v["safety.reference_timeout_s"]),
            window_ticks=v["safety.window_ticks"], e2e_max_rejects=v["safety.e2e_max_rejects"],
            bus_max_errors=v["safety.bus_max_errors"],
            max_consecutive_overruns=v["safety.max_consecutive_overruns"],
            degraded_recover_ticks=v["safety.degraded_recover_ticks"],
            ramp_time_s=v["safety.ramp_time_s"], recovery=v["safety.recovery"],
            recovery_ticks=self.ticks(v["safety.recovery_s"]),
            latch=parse_faults(v["safety.latch"], "safety.latch"))

    def rt(self) -> RtConfig:
        """The real-time settings."""
        v = self.values
        required = tuple(v["rt.required"])
        if required == ("all",):
            required = ("sched_fifo", "affinity", "mlockall", "timer_slack", "gc")
        return RtConfig(sched_fifo=v["rt.sched_fifo"], priority=v["rt.priority"],
                        cpu=v["rt.cpu"], mlockall=v["rt.mlockall"],
                        timer_slack_ns=v["rt.timer_slack_ns"], gc_freeze=v["rt.gc_freeze"],
                        spin_us=v["rt.spin_us"], required=required)

    def as_dict(self) -> dict[str, Any]:
        """Nested ``{section: {key: value}}`` (for the log's metadata and ``--print-config``)."""
        out: dict[str, dict[str, Any]] = {}
        for key, value in self.values.items():
            section, name = key.split(".", 1)
            out.setdefault(section, {})[name] = value
        return out


def load_config(given: Mapping[str, Any] | None = None, *, file: str | Path | None = None,
                env: Mapping[str, str] | None = None, bus_given: Mapping[str, Any] | None = None
                ) -> Config:
    """Resolve every key from flags, environment, file and defaults; validate.

    Parameters
    ----------
    given : mapping ``section.key -> value``, optional
        Values from flags (None entries are ignored: flag not given).
    file : path, optional
        TOML config; default ``$EPS_RT_CONFIG`` if set.
    env : mapping, optional
        Environment; default ``os.environ``.
    bus_given : mapping, optional
        Bus values given as flags (``interface``, ``channel``, ...), to keep the file's
        ``[bus]`` from overriding them.

    Raises
    ------
    ConfigError
        Unknown key, wrong type, value out of range (the message names the key and source).
    """
    env = os.environ if env is None else env
    given = {k: v for k, v in (given or {}).items() if v is not None}
    unknown = [k for k in given if k not in KEYS]
    if unknown:
        raise ConfigError(f"unknown config key {unknown[0]!r} (see deploy/eps-rt.example.toml)")
    _refuse_unknown_env(env)
    what = "config file"
    named = file                # the file as a value's refusal and source name it
    if file is None and env.get("EPS_RT_CONFIG"):
        file, what = env["EPS_RT_CONFIG"], "config file (EPS_RT_CONFIG)"
        named = f"{file} (EPS_RT_CONFIG)"   # nobody gave a --config: say where it came from
    file_values = read_toml(file, what) if file else {}
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for key, (default, _) in KEYS.items():
        if key in given:
            values[key], sources[key] = _coerce(key, given[key], "flag"), "flag"
        elif env_name(key) in env:
            src = f"env {env_name(key)}"
            values[key], sources[key] = _coerce(key, env[env_name(key)], src), src
        elif key in file_values:
            src = f"file {named}"
            values[key], sources[key] = _coerce(key, file_values[key], src), src
        else:
            values[key] = list(default) if isinstance(default, list) else default
            sources[key] = "default"
    bus_given = {k: v for k, v in (bus_given or {}).items() if v not in (None, False)}
    bus = {k: file_values[f"bus.{k}"] for k in BUS_KEYS
           if f"bus.{k}" in file_values and k not in bus_given and BUS_ENV[k] not in env}
    validate_bus(bus, named)
    config = Config(values, sources, bus)
    validate_config(config)
    return config


_LIMIT_UNITS = {"torque_limit_nm": "Nm", "rate_limit_nm_per_s": "Nm/s"}


def take_designed_limits(config: Config, limits: Mapping[str, float], of: str
                         ) -> tuple[Config, list[str]]:
    """The run config with the command limits the controller was designed at.

    A limit the config leaves at its default (no flag, environment or file sets it) becomes
    the designed one, ``limits`` (`eps_rt.artifact.designed_limits`: ``torque_limit_nm``
    [Nm], ``rate_limit_nm_per_s`` [Nm/s]), with the source ``artifact OF, design.loop_limits``,
    and the config is checked again (as a configured one is), when it is tighter than the
    default. An artifact never raises a limit above the service's default by itself: the
    default stands and a warning says how to run the design's (set the limit). A limit set
    explicitly wins: the bench's own setting, whatever the artifact says; one above the
    designed value comes back as a warning line, since the controller was never checked
    there. Returns the config and the warnings.
    """
    values, sources = dict(config.values), dict(config.sources)
    warnings: list[str] = []
    for name, designed in limits.items():
        key = f"limits.{name}"
        unit = _LIMIT_UNITS[name]
        if sources[key] == "default":
            if designed <= values[key]:
                values[key], sources[key] = designed, f"artifact {of}, design.loop_limits"
            else:
                # a limit is the bench's protection (motor, rack, people): only a setting
                # raises it, not the file of a controller
                warnings.append(f"{of} was designed at {key} = {designed:g} {unit} "
                                f"(its design.loop_limits), above the service's default "
                                f"{values[key]:g} {unit}, which holds: set {key} to run it "
                                f"as designed")
        elif values[key] > designed:
            given, limit = shown_apart(values[key], designed)
            warnings.append(f"{key} = {given} {unit} (from {sources[key]}) is above "
                            f"the {limit} {unit} that {of} was designed and checked at "
                            f"(its design.loop_limits)")
    taken = Config(values, sources, config.bus)
    if values != config.values:         # a designed limit taken: checked as a configured one
        validate_config(taken)
    return taken, warnings


def _refuse_unknown_env(env: Mapping[str, str]) -> None:
    """Refuse an ``EPS_RT_<SECTION>_...`` variable that is no key: a misspelt one
    (``EPS_RT_SERVICE_RATEHZ``) would otherwise be ignored and the default run, as an unknown
    key of the config file is refused. Other ``EPS_RT_*`` names (``EPS_RT_CONFIG``,
    ``EPS_RT_ALLOW_UDP_MULTICAST``, the test suite's) are not config keys and pass."""
    sections = sorted({key.split(".")[0] for key in KEYS})
    prefixes = tuple(f"EPS_RT_{section.upper()}_" for section in sections)
    known = {env_name(key) for key in KEYS}
    for name in sorted(env):
        if name.startswith("EPS_RT_BUS_"):
            # [bus] of the config file has no EPS_RT_ variables: this one would be ignored
            key = name[len("EPS_RT_BUS_"):].lower()
            where = (f"set {BUS_ENV[key]}" if key in BUS_ENV
                     else f"bus keys: {', '.join(BUS_KEYS)}")
            raise ConfigError(f"environment variable {name}: the bus is python-can's, not an "
                              f"EPS_RT_ key ({where})")
        if name.startswith(prefixes) and name not in known:
            section = next(s for s, pre in zip(sections, prefixes, strict=True)
                           if name.startswith(pre))
            keys = ", ".join(env_name(k) for k in KEYS if k.startswith(f"{section}."))
            raise ConfigError(f"environment variable {name}: no config key of that name "
                              f"(section {section}: {keys})")
