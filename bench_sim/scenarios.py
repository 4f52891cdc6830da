"""Scenarios of the simulated ECU: what the driver, the road and the supervisor do.

A scenario gives three signals of the scenario time ``t_s`` (seconds since it started):

- ``driver_angle``: the steering-wheel angle the driver arm holds (the driver model's input:
  holding the wheel at 0, an angle step, a sine steering manoeuvre) [rad];
- ``rack_force``: the external force on the rack (a step, a road profile) [N];
- ``reference`` (optional): the steering-torque reference the simulator publishes as
  ``EPS_TorqueReference`` [Nm], for a service run with ``--reference can`` and no supervisor.

Scenarios are TOML files (``bench_sim/data/scenarios/*.toml``, or any path)::

    name = "steer_step_20deg"
    description = "driver steps the wheel by 20 deg at 0.1 s"
    duration_s = 1.0           # optional: after it, every signal holds its last value
    start = "immediate"        # or "on_reference": the clock starts at the first valid
                               # EPS_TorqueReference on the bus (a supervisor's trigger)
    vehicle_speed_kph = 0.0    # published as EPS_VehicleSpeed
    [driver_angle]
    kind = "step"              # constant, step, sine, table, road, manoeuvre
    amplitude = 20.0
    unit = "deg"               # driver angle only: "rad" (default) or "deg"
    t_step_s = 0.1
    rise_s = 0.01
    [rack_force]
    kind = "constant"
    value = 0.0
    [reference]                # optional
    kind = "manoeuvre"
    manoeuvre = "step_1nm"
    period_s = 0.001           # publishing period [s] (>= 100 Hz: at most 0.01)
    [[faults]]                 # optional, see bench_sim.faults
    kind = "drop"
    rate = 0.01

Signal kinds (keys): ``constant`` (value), ``step`` (amplitude, t_step_s, rise_s = 0: a
raised-cosine rise, offset), ``sine`` (amplitude, frequency_hz, t_start_s, offset), ``table``
(t_s, values: piecewise linear, held outside), ``road`` (rms, f_min_hz, f_max_hz, n, seed: a
band-limited random road load, a sum of ``n`` sines of log-spaced frequencies with random
phases, scaled to ``rms``; ``n`` 1..1000, ``seed`` >= 0), ``manoeuvre`` (manoeuvre: the
signal of that name in :mod:`eps_rt.manoeuvres`, so the simulator and the design simulations
drive the same thing).

A manoeuvre name is a scenario too (:func:`load_scenario`): its driver angle and rack force,
and its reference when ``publish_reference`` is asked for.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench_sim.faultspec import FaultSpec, specs_from_list
from eps_rt.errors import ConfigError, beyond_float, shown
from eps_rt.tomlfile import load_toml

SCENARIO_DIR = Path(__file__).resolve().parent / "data" / "scenarios"
SIGNAL_KINDS = ("constant", "step", "sine", "table", "road", "manoeuvre")
START_MODES = ("immediate", "on_reference")
REFERENCE_CHECK_S = 60.0
"""A published reference is checked against the DBC range over its first minute at most [s]
(sampled at its period; a longer one is clipped by the ECU beyond that, as before)."""
DEFAULT_REFERENCE_PERIOD_S = 0.001
"""A published reference's period when the scenario gives none [s] (an ECU slower than 1 kHz
publishes it every period instead)."""
ROAD_MAX_SINES = 1000
"""Most sines of a ``road`` signal: each is evaluated every period, in real time too."""
_SIGNAL_OF = {"driver_angle": "driver_angle_rad", "rack_force": "rack_force_n",
              "reference": "reference_nm"}
_UNIT_OF = {"driver_angle": "rad", "rack_force": "N", "reference": "Nm"}


@dataclass(frozen=True)
class Signal:
    """A scalar signal of scenario time: ``signal(t_s) -> float``.

    Attributes
    ----------
    kind : str
        One of :data:`SIGNAL_KINDS`.
    description : str
        One line, with units, for logs and ``--help``.
    """

    kind: str
    description: str
    function: Callable[[float], float]

    def __call__(self, t_s: float) -> float:
        return float(self.function(t_s))


def constant(value: float, unit: str = "") -> Signal:
    """The signal ``value`` at all times."""
    return Signal("constant", f"constant {value:g} {unit}".strip(), lambda t_s: value)


def _number(table: Mapping[str, object], key: str, source: str,
            default: float | None = None) -> float:
    raw = table.get(key, default)
    if raw is None:
        raise ConfigError(f"{source}: missing key '{key}'")
    if isinstance(raw, bool) or not isinstance(raw, int | float) or beyond_float(raw) \
            or not math.isfinite(raw):
        raise ConfigError(f"{source}: '{key}' must be a finite number, got "
                          f"{beyond_float(raw) or shown(raw)}")
    return float(raw)


def _integer(table: Mapping[str, object], key: str, source: str, default: int,
             minimum: int, maximum: int) -> int:
    raw = table.get(key, default)
    if isinstance(raw, bool) or not isinstance(raw, int):
        raise ConfigError(f"{source}: '{key}' must be an integer, got {shown(raw)}")
    if not minimum <= raw <= maximum:
        raise ConfigError(f"{source}: '{key}' = {shown(raw)} outside [{minimum}, {maximum}]"
                          + (f" (it must be >= {minimum})" if raw < minimum else ""))
    return raw


def _step(amplitude: float, t_step_s: float, rise_s: float, offset: float
          ) -> Callable[[float], float]:
    def f(t_s: float) -> float:
        if t_s < t_step_s:
            return offset
        if rise_s <= 0.0 or t_s >= t_step_s + rise_s:
            return offset + amplitude
        return offset + amplitude * (0.5 - 0.5 * math.cos(math.pi * (t_s - t_step_s) / rise_s))
    return f


def _road(rms: float, f_min_hz: float, f_max_hz: float, n: int, seed: int
          ) -> Callable[[float], float]:
    rng = np.random.default_rng(seed)
    freqs = np.geomspace(f_min_hz, f_max_hz, n)
    # 1/f amplitude spectrum (rougher at low frequency, as road-induced rack loads are)
    amps = 1.0 / freqs
    amps *= rms / math.sqrt(0.5 * float(np.sum(amps**2)))
    phases = rng.uniform(0.0, 2.0 * math.pi, n)
    w = 2.0 * math.pi * freqs

    def f(t_s: float) -> float:
        return float(np.dot(amps, np.sin(w * t_s + phases)))
    return f


def signal_from_mapping(table: Mapping[str, object], which: str, source: str) -> Signal:
    """Build one signal from its TOML table (``which``: driver_angle, rack_force, reference).

    Raises
    ------
    ConfigError
        Unknown kind or key, missing or non-numeric value, bad table.
    """
    src = f"{source} [{which}]"
    data = dict(table)
    kind = data.pop("kind", None)
    if kind not in SIGNAL_KINDS:
        raise ConfigError(f"{src}: kind = {kind!r}, expected one of {', '.join(SIGNAL_KINDS)}")
    if which == "reference":    # the publishing period (read by scenario_from_mapping)
        data.pop("period_s", None)
    if kind == "manoeuvre" and "unit" in data:  # its signal has its own unit: deg was ignored
        raise ConfigError(f"{src}: 'unit' is not for kind manoeuvre (the manoeuvre's "
                          f"{which} signal is in {_UNIT_OF[which]} already)")
    unit = data.pop("unit", "rad" if which == "driver_angle" else "")
    if which == "driver_angle":
        if unit not in ("rad", "deg"):
            raise ConfigError(f"{src}: unit = {unit!r}, expected 'rad' or 'deg'")
        scale = math.pi / 180.0 if unit == "deg" else 1.0
    elif unit:
        raise ConfigError(f"{src}: 'unit' is only for driver_angle (rack force is N, "
                          "reference Nm)")
    else:
        scale = 1.0
    units = _UNIT_OF[which]
    allowed = {"constant": {"value"}, "step": {"amplitude", "t_step_s", "rise_s", "offset"},
               "sine": {"amplitude", "frequency_hz", "t_start_s", "offset"},
               "table": {"t_s", "values"}, "road": {"rms", "f_min_hz", "f_max_hz", "n", "seed"},
               "manoeuvre": {"manoeuvre"}}[kind]
    extra = sorted(set(data) - allowed)
    if extra:   # period_s too outside [reference]: nothing reads it there
        raise ConfigError(f"{src}: unknown key '{extra[0]}' for kind {kind} "
                          f"(known: {', '.join(sorted(allowed))}"
                          + ("; period_s is a key of [reference] only" if extra[0] == "period_s"
                             else "") + ")")
    if kind == "constant":
        value = _number(data, "value", src) * scale
        return Signal(kind, f"constant {value:g} {units}", lambda t_s: value)
    if kind == "step":
        amplitude = _number(data, "amplitude", src) * scale
        t_step = _number(data, "t_step_s", src, 0.0)
        rise = _number(data, "rise_s", src, 0.0)
        offset = _number(data, "offset", src, 0.0) * scale
        if rise < 0.0:
            raise ConfigError(f"{src}: rise_s = {rise} must be >= 0")
        return Signal(kind, f"step {amplitude:g} {units} at {t_step:g} s",
                      _step(amplitude, t_step, rise, offset))
    if kind == "sine":
        amplitude = _number(data, "amplitude", src) * scale
        f_hz = _number(data, "frequency_hz", src)
        t0 = _number(data, "t_start_s", src, 0.0)
        offset = _number(data, "offset", src, 0.0) * scale
        if f_hz <= 0.0:
            raise ConfigError(f"{src}: frequency_hz = {f_hz} must be > 0")
        w = 2.0 * math.pi * f_hz
        return Signal(kind, f"sine {amplitude:g} {units} at {f_hz:g} Hz from {t0:g} s",
                      lambda t_s: offset + (amplitude * math.sin(w * (t_s - t0))
                                            if t_s >= t0 else 0.0))
    if kind == "table":
        t = data.get("t_s")
        v = data.get("values")
        if (not isinstance(t, list) or not isinstance(v, list) or len(t) != len(v)
                or len(t) < 1):
            raise ConfigError(f"{src}: 't_s' and 'values' must be number lists of one length")
        for key, items in (("t_s", t), ("values", v)):
            for x in items:     # a NaN would reach the plant mid-run; a bool is no number
                if isinstance(x, bool) or not isinstance(x, int | float):
                    raise ConfigError(f"{src}: '{key}' must hold numbers, got {shown(x)}")
                if beyond_float(x) or not math.isfinite(x):
                    raise ConfigError(f"{src}: '{key}' must hold finite numbers, got "
                                      f"{beyond_float(x) or shown(x)}")
        ts = np.asarray(t, dtype=float)
        if np.any(np.diff(ts) <= 0.0):
            raise ConfigError(f"{src}: 't_s' must be strictly increasing")
        vs = np.asarray(v, dtype=float) * scale
        return Signal(kind, f"table of {len(ts)} points ({units})",
                      lambda t_s: float(np.interp(t_s, ts, vs)))
    if kind == "road":
        rms = _number(data, "rms", src) * scale
        f_min = _number(data, "f_min_hz", src, 0.5)
        f_max = _number(data, "f_max_hz", src, 20.0)
        n = _integer(data, "n", src, 24, 1, ROAD_MAX_SINES)
        seed = _integer(data, "seed", src, 0, 0, 2**63 - 1)
        if not 0.0 < f_min < f_max or rms < 0.0:
            raise ConfigError(f"{src}: need 0 < f_min_hz < f_max_hz, rms >= 0")
        return Signal(kind, f"road load {rms:g} {units} rms, {f_min:g}-{f_max:g} Hz",
                      _road(rms, f_min, f_max, n, seed))
    name = data.get("manoeuvre")
    if not isinstance(name, str):
        raise ConfigError(f"{src}: 'manoeuvre' must name a manoeuvre")
    try:
        return manoeuvre_signal(name, which)
    except ConfigError as error:    # say which file and table named it
        raise ConfigError(f"{src}: {error}") from None


def manoeuvre_signal(name: str, which: str) -> Signal:
    """The ``which`` signal (driver_angle, rack_force, reference) of manoeuvre ``name``."""
    from eps_rt.manoeuvres import get_manoeuvre

    m = get_manoeuvre(name)
    method = getattr(m, _SIGNAL_OF[which])
    return Signal("manoeuvre", f"{which} of manoeuvre {name}",
                  lambda t_s: float(method(min(t_s, m.duration_s))))


@dataclass(frozen=True)
class Scenario:
    """What the simulated ECU's world does; see the module docstring.

    Attributes
    ----------
    name, description : str
    driver_angle : Signal
        Driver arm's commanded steering-wheel angle [rad].
    rack_force : Signal
        External rack force [N].
    reference : Signal or None
        Steering-torque reference to publish [Nm]; None: publish none.
    reference_period_s : float or None
        Publishing period of the reference [s]; None (a file without ``period_s``, a
        manoeuvre name): 1 ms, or one ECU period when the ECU runs slower.
    duration_s : float or None
        After it, the signals hold their values at ``duration_s``; None: no end.
    start : str
        ``immediate`` or ``on_reference``.
    vehicle_speed_kph : float
        Published as EPS_VehicleSpeed [km/h].
    faults : tuple of FaultSpec
        Faults of this scenario (windows in scenario time).
    """

    name: str
    description: str
    driver_angle: Signal
    rack_force: Signal
    reference: Signal | None = None
    reference_period_s: float | None = None
    duration_s: float | None = None
    start: str = "immediate"
    vehicle_speed_kph: float = 0.0
    faults: tuple[FaultSpec, ...] = ()

    def _clip(self, t_s: float) -> float:
        t = max(t_s, 0.0)
        return t if self.duration_s is None else min(t, self.duration_s)

    def driver_angle_rad(self, t_s: float) -> float:
        """Driver arm's commanded angle at scenario time ``t_s`` [rad]."""
        return self.driver_angle(self._clip(t_s))

    def rack_force_n(self, t_s: float) -> float:
        """External rack force at ``t_s`` [N]."""
        return self.rack_force(self._clip(t_s))

    def reference_nm(self, t_s: float) -> float | None:
        """Reference to publish at ``t_s`` [Nm], None when the scenario publishes none."""
        return None if self.reference is None else self.reference(self._clip(t_s))


def hold_scenario() -> Scenario:
    """The default: the driver holds the wheel at 0, no rack force, no reference."""
    return Scenario("hold", "driver holds the wheel at 0 rad, no rack force",
                    constant(0.0, "rad"), constant(0.0, "N"))


def scenario_from_manoeuvre(name: str, *, publish_reference: bool = False) -> Scenario:
    """The scenario of manoeuvre ``name``: its driver angle, rack force, optional reference."""
    from eps_rt.manoeuvres import get_manoeuvre

    m = get_manoeuvre(name)
    return Scenario(
        name, m.description, manoeuvre_signal(name, "driver_angle"),
        manoeuvre_signal(name, "rack_force"),
        manoeuvre_signal(name, "reference") if publish_reference else None,
        duration_s=m.duration_s,
        vehicle_speed_kph=(getattr(m, "speed_mps", 0.0) * 3.6))


_TOP_KEYS = {"name", "description", "duration_s", "start", "vehicle_speed_kph",
             "driver_angle", "rack_force", "reference", "faults"}


def scenario_from_mapping(data: Mapping[str, object], source: str) -> Scenario:
    """Build a scenario from a parsed TOML document (``source`` names it in errors)."""
    extra = sorted(set(data) - _TOP_KEYS)
    if extra:
        raise ConfigError(f"{source}: unknown key '{extra[0]}' "
                          f"(known: {', '.join(sorted(_TOP_KEYS))})")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ConfigError(f"{source}: 'name' must be a string")
    signals: dict[str, Signal | None] = {}
    for which in ("driver_angle", "rack_force", "reference"):
        table = data.get(which)
        if table is None:
            signals[which] = None if which == "reference" else constant(
                0.0, "rad" if which == "driver_angle" else "N")
        elif isinstance(table, Mapping):
            signals[which] = signal_from_mapping(table, which, source)
        else:
            raise ConfigError(f"{source}: [{which}] must be a table")
    period = None   # not given: the ECU's default (1 ms, or its period when slower)
    if isinstance(data.get("reference"), Mapping) and "period_s" in data["reference"]:
        period = _number(data["reference"], "period_s", f"{source} [reference]")
        if not 0.0 < period <= 0.01:
            raise ConfigError(f"{source} [reference]: period_s = {period} outside (0, 0.01] "
                              "(the contract asks for >= 100 Hz)")
    duration = data.get("duration_s")
    if duration is not None:
        duration = _number(data, "duration_s", source)
        if duration <= 0.0:
            raise ConfigError(f"{source}: duration_s = {duration} must be > 0")
    start = data.get("start", "immediate")
    if start not in START_MODES:
        raise ConfigError(f"{source}: start = {start!r}, expected one of "
                          f"{', '.join(START_MODES)}")
    if start == "on_reference" and signals["reference"] is not None:
        raise ConfigError(f"{source}: start = 'on_reference' waits for a supervisor's "
                          "EPS_TorqueReference, but [reference] makes the simulator publish "
                          "its own (it would wait forever, or start on its own echo)")
    speed = _number(data, "vehicle_speed_kph", source, 0.0)
    faults_raw = data.get("faults", [])
    if not isinstance(faults_raw, list) or not all(isinstance(f, Mapping) for f in faults_raw):
        raise ConfigError(f"{source}: 'faults' must be an array of tables ([[faults]])")
    description = data.get("description", "")
    if not isinstance(description, str):   # was str()-ed silently
        raise ConfigError(f"{source}: 'description' must be a string, got "
                          f"{shown(description)}")
    _check_dbc_ranges(source, signals["reference"], period, duration, speed)
    return Scenario(name, description, signals["driver_angle"], signals["rack_force"],
                    signals["reference"], period, duration, start, speed,
                    specs_from_list(faults_raw, source))


def _check_dbc_ranges(source: str, reference: Signal | None, period_s: float | None,
                      duration_s: float | None, speed_kph: float) -> None:
    """Refuse a vehicle speed or published reference the DBC cannot carry (the ECU would
    clip the reference silently, and fail on the speed mid-run)."""
    from eps_rt.codec import load_dbc

    db = load_dbc()
    speed = db.get_message_by_name("EPS_VehicleSpeed").get_signal_by_name("VehicleSpeed")
    if not speed.minimum <= speed_kph <= speed.maximum:
        raise ConfigError(f"{source}: vehicle_speed_kph = {speed_kph:g} outside the DBC range "
                          f"[{speed.minimum:g}, {speed.maximum:g}] km/h of EPS_VehicleSpeed")
    if reference is None:
        return
    ref = db.get_message_by_name("EPS_TorqueReference").get_signal_by_name(
        "SteeringTorqueReference")
    end_s = min(duration_s if duration_s is not None else math.inf, REFERENCE_CHECK_S)
    period_s = DEFAULT_REFERENCE_PERIOD_S if period_s is None else period_s
    for k in range(int(end_s / period_s) + 1):
        value = reference(k * period_s)
        if not ref.minimum <= value <= ref.maximum:
            raise ConfigError(f"{source} [reference]: {value:g} Nm at {k * period_s:g} s outside "
                              f"the DBC range [{ref.minimum:g}, {ref.maximum:g}] Nm of "
                              f"EPS_TorqueReference")


def builtin_scenarios() -> dict[str, Path]:
    """Scenario name -> file of the shipped scenarios."""
    return {p.stem: p for p in sorted(SCENARIO_DIR.glob("*.toml"))}


def load_scenario(name_or_path: str | Path, *, publish_reference: bool = False) -> Scenario:
    """A scenario by file path, shipped name, or manoeuvre name.

    Parameters
    ----------
    name_or_path : str or Path
        A TOML file; else a shipped scenario (:func:`builtin_scenarios`); else a manoeuvre
        of :mod:`eps_rt.manoeuvres` (``step_1nm`` ...).
    publish_reference : bool
        For a manoeuvre name: also publish its reference (files say so themselves).

    Raises
    ------
    ConfigError
        Nothing of that name, or an invalid file (the message names the file and key).
    """
    from eps_rt.manoeuvres import MANOEUVRES

    text = str(name_or_path)
    path = Path(text)
    if not (text.endswith(".toml") or path.exists()):
        shipped = builtin_scenarios()
        if text in shipped:
            path = shipped[text]
        elif text in MANOEUVRES:
            return scenario_from_manoeuvre(text, publish_reference=publish_reference)
        else:  # the shipped disturbance scenarios share their manoeuvre's name: list it once
            known = ", ".join(dict.fromkeys([*shipped, *MANOEUVRES]))
            raise ConfigError(f"unknown scenario {text!r} (a .toml file, or one of: {known})")
    data = load_toml(path, "scenario", ConfigError)
    if not data:  # every key has a default: a file with no key at all would run as `hold`
        raise ConfigError(f"scenario '{path}' has no keys (empty): give at least its name and "
                          f"the [driver_angle] / [rack_force] signals (see "
                          f"bench_sim/data/scenarios/hold.toml), or --scenario hold")
    return scenario_from_mapping(data, str(path))
