"""``eps-rt demo``: the simulator and the service in one process, every manoeuvre, in lockstep.

The one place where the runtime composes the simulator (DESIGN.md allows ``demo`` to import
``bench_sim``). Two handles on one python-can ``virtual`` channel: the service's
(:class:`eps_rt.service.Service`, reference ``can``, the real codec, safety, executor and
logger process) and the bench's: the simulated ECU (:class:`bench_sim.ecu.SimulatedEcu`,
nonlinear four-mass plant with friction, sensor noise and quantisation), which also plays
the supervisor and publishes ``EPS_TorqueReference`` every cycle from the manoeuvre's r(t)
(one handle fewer: every virtual-bus send deep-copies the frame once per receiver).

One lockstep period k (simulation time ``t_k = k dt``, log time ``start + t_k``):

1. the bench sends the reference ``r(t_k)`` and the sensor frames sampled at ``t_k``;
2. ``Service.cycle`` drains the bus, runs the controller and sends the command;
3. the ECU takes the command and advances the plant over ``[t_k, t_{k+1}]`` with the command
   of the previous period (one period of computation delay, as in real time).

The manoeuvres run back to back in the order of :data:`eps_rt.manoeuvres.MANOEUVRES`, each
from the state the previous one left, separated by ``gap_s`` in which the reference is 0 and
the driver angle and rack force ramp back to 0 (a driver letting the wheel come back). Each
is bracketed by ``manoeuvre_start``/``manoeuvre_end`` events, which is how
:mod:`eps_rt.report` finds them; the plant's true state goes to ``/sim/state``. The report
(markdown table and PNG plots) is :func:`eps_rt.report.write_report` of the log, the same as
``eps-rt report LOG`` gives.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import can.interfaces.virtual
import numpy as np

from eps_rt.errors import ConfigError

SIM_STATE_FIELDS = ("t", "torque_nm", "steering_angle_rad", "steering_velocity_radps",
                    "rack_position_m", "rack_velocity_mps", "rotor_velocity_radps",
                    "motor_torque_nm", "motor_torque_req_nm", "driver_angle_rad",
                    "rack_force_n", "rack_load_force_n")
"""Fields of the demo's ``/sim/state`` records (SI units in the names), one per period."""


@dataclass(frozen=True)
class Slot:
    """One manoeuvre of a session: ``name`` from ``t_start_s`` for ``duration_s``."""

    name: str
    t_start_s: float
    duration_s: float

    @property
    def t_end_s(self) -> float:
        """End of the manoeuvre [s]."""
        return self.t_start_s + self.duration_s


def _relative(t_s: float, slot: Slot) -> float:
    """Time since the slot's start, rounded to whole ns (as the report measures it), clipped
    to the slot."""
    return min(max(round((t_s - slot.t_start_s) * 1e9) / 1e9, 0.0), slot.duration_s)


@dataclass
class Timeline:
    """Manoeuvres back to back: the supervisor's reference and the ECU's world over time.

    Parameters
    ----------
    names : sequence of str
        Manoeuvres in order.
    lead_s : float
        Time before the first manoeuvre (the service arms, the plant is at rest) [s].
    gap_s : float
        Time between manoeuvres [s].
    ramp_s : float
        Within a gap, how long driver angle and rack force take back to 0 [s].
    """

    names: Sequence[str]
    lead_s: float = 0.3
    gap_s: float = 0.5
    ramp_s: float = 0.2
    slots: list[Slot] = field(init=False)

    def __post_init__(self) -> None:
        from eps_rt.manoeuvres import get_manoeuvre

        self._m = {name: get_manoeuvre(name) for name in self.names}
        t = self.lead_s
        self.slots = []
        for name in self.names:
            self.slots.append(Slot(name, t, self._m[name].duration_s))
            t += self._m[name].duration_s + self.gap_s
        self.duration_s = t

    def _locate(self, t_s: float) -> tuple[Slot | None, Slot | None]:
        """(slot running at t_s, else the last slot that ended before t_s)."""
        previous = None
        eps = 1e-9      # t_s = k * dt is off by rounding: 900 * 0.001 > 0.9
        for slot in self.slots:
            if t_s < slot.t_start_s - eps:
                break
            if t_s <= slot.t_end_s + eps:
                return slot, None
            previous = slot
        return None, previous

    def _world(self, t_s: float, signal: str) -> float:
        slot, previous = self._locate(t_s)
        if slot is not None:
            return float(getattr(self._m[slot.name], signal)(_relative(t_s, slot)))
        if previous is None:
            return 0.0
        end = float(getattr(self._m[previous.name], signal)(previous.duration_s))
        fraction = (t_s - previous.t_end_s) / self.ramp_s
        return end * max(0.0, 1.0 - fraction)

    def reference_nm(self, t_s: float) -> float:
        """Supervisor's reference at session time ``t_s`` [Nm] (0 between manoeuvres)."""
        slot, _ = self._locate(t_s)
        if slot is None:
            return 0.0
        return float(self._m[slot.name].reference_nm(_relative(t_s, slot)))

    def driver_angle_rad(self, t_s: float) -> float:
        """Driver's commanded steering-wheel angle at ``t_s`` [rad]."""
        return self._world(t_s, "driver_angle_rad")

    def rack_force_n(self, t_s: float) -> float:
        """External rack force at ``t_s`` [N]."""
        return self._world(t_s, "rack_force_n")

    def sampled(self, signal: str, dt_s: float) -> np.ndarray:
        """``signal`` (reference_nm, driver_angle_rad, rack_force_n) at ``k dt_s`` for every
        period of the session, shape (n + 1,): the scalar functions above, vectorised (one
        numpy call per manoeuvre instead of three Python calls per period)."""
        n = math.ceil(self.duration_s / dt_s - 1e-9)
        k = np.arange(n + 1)
        t = k * dt_s
        out = np.zeros(n + 1)
        eps = 1e-9
        for index, slot in enumerate(self.slots):
            m = self._m[slot.name]
            inside = (t >= slot.t_start_s - eps) & (t <= slot.t_end_s + eps)
            rel = np.clip(np.round((t[inside] - slot.t_start_s) * 1e9) / 1e9, 0.0,
                          slot.duration_s)
            out[inside] = getattr(m, signal)(rel)
            if signal == "reference_nm":
                continue
            end = float(getattr(m, signal)(slot.duration_s))
            t_next = (self.slots[index + 1].t_start_s if index + 1 < len(self.slots)
                      else math.inf)
            gap = (t > slot.t_end_s + eps) & (t < t_next - eps)
            out[gap] = end * np.maximum(0.0, 1.0 - (t[gap] - slot.t_end_s) / self.ramp_s)
        return out

    def scenario(self, dt_s: float) -> Any:
        """The ECU's scenario for this timeline: driver, road, and the reference published
        every ``dt_s`` (the simulator plays the supervisor too, on the same bus handle)."""
        from bench_sim.scenarios import Scenario, Signal

        def lookup(values: np.ndarray) -> Callable[[float], float]:
            last = len(values) - 1
            return lambda t_s: float(values[min(max(round(t_s / dt_s), 0), last)])

        return Scenario("demo", "every manoeuvre back to back",
                        Signal("timeline", "driver angle of the session [rad]",
                               lookup(self.sampled("driver_angle_rad", dt_s))),
                        Signal("timeline", "rack force of the session [N]",
                               lookup(self.sampled("rack_force_n", dt_s))),
                        Signal("timeline", "reference of the session [Nm]",
                               lookup(self.sampled("reference_nm", dt_s))),
                        reference_period_s=dt_s, duration_s=self.duration_s)


class SessionClockBus(can.interfaces.virtual.VirtualBus):
    """A handle on the demo's virtual channel whose frames carry the session's clock.

    python-can's virtual bus stamps every frame with the wall clock when it is sent, and a
    lockstep session runs as fast as the CPU allows (45.6 s in about 13 s), so the logged
    ``timestamp`` of every frame was the lockstep's pace: ``eps-rt replay demo.mcap --to-bus``
    sent the 1 kHz sensor frames at about 3.4 kHz, in bursts. Every send here stamps the
    frame with :attr:`now_s` (``run_session`` sets it to ``epoch + t_k`` each period, the
    time of the frame in the simulated session, as on a real bus) and the receivers keep it
    (``preserve_timestamps``).
    """

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel, receive_own_messages=False, preserve_timestamps=True)
        self.now_s = time.time()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = self.now_s
        super().send(msg, timeout)


class PacedLog:
    """The service's :class:`~eps_rt.logger.LogClient`, counting what is pushed into it.

    A lockstep session runs as fast as the CPU allows, which can be faster than the logger
    process drains its rings; :meth:`wait_for_writer` holds the session until the writer has
    caught up, so a lockstep log is complete (the real-time loop never waits: it drops and
    counts instead).
    """

    def __init__(self, client: Any, max_backlog: int = 2048) -> None:
        self._client = client
        self.pushed = 0
        self.max_backlog = max_backlog
        self.waits_s = 0.0

    def cycle(self, *values: Any) -> bool:
        self.pushed += 1
        return self._client.cycle(*values)

    def frame(self, log_time_ns: int, msg: Any, tx: bool) -> bool:
        self.pushed += 1
        return self._client.frame(log_time_ns, msg, tx)

    def event(self, *args: Any, **kwargs: Any) -> bool:
        self.pushed += 1
        return self._client.event(*args, **kwargs)

    def floats(self, topic: str, log_time_ns: int, values: Sequence[float]) -> bool:
        self.pushed += 1
        return self._client.floats(topic, log_time_ns, values)

    def wait_for_writer(self) -> None:
        """Sleep while more than ``max_backlog`` records wait in the rings."""
        t0 = time.monotonic()
        client = self._client
        while self.pushed - client.written > self.max_backlog and client.alive():
            time.sleep(0.002)
        self.waits_s += time.monotonic() - t0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._client, name)


@dataclass
class SessionResult:
    """What a lockstep session did."""

    cycles: int
    sim_time_s: float
    wall_time_s: float
    service_summary: dict[str, Any]
    ecu_stats: Any


def run_session(service: Any, ecu: Any, timeline: Timeline, ecu_bus: can.BusABC, *,
                log: Any = None, start_ns: int | None = None,
                progress: Callable[[str], None] | None = None,
                progress_every_s: float = 5.0) -> SessionResult:
    """Drive supervisor, service and ECU in lockstep through ``timeline`` (module docstring).

    Parameters
    ----------
    service : eps_rt.service.Service
        Built with reference ``can`` on its own handle of the channel.
    ecu : bench_sim.ecu.SimulatedEcu
        Built with ``timeline.scenario(dt)`` at the service's rate.
    ecu_bus : can.BusABC
        The bench's handle on the service's channel.
    log : PacedLog, optional
        The service's logger (also the service's ``log``), for ``/sim/state`` (an extra
        topic of SIM_STATE_FIELDS); the session waits for its writer when it falls behind.
    start_ns : int, optional
        Log time of period 0 [ns]; default now (monotonic).
    progress : callable(str), optional
        Told each manoeuvre's start, and within one every ``progress_every_s`` of wall time
        how far it is (``frequency_response: 8.0 of 19.7442 s``).

    Frames sent through a :class:`SessionClockBus` (``ecu_bus``, ``service.bus``) carry the
    session's time, now (wall clock) + ``t_k``, as their timestamp.
    """
    period_ns = service.period_ns
    dt_s = period_ns * 1e-9
    n_cycles = math.ceil(timeline.duration_s / dt_s - 1e-9)
    start_ns = time.monotonic_ns() if start_ns is None else start_ns
    clocks = [bus for bus in (ecu_bus, service.bus) if isinstance(bus, SessionClockBus)]
    epoch_s = time.time()
    starts = {round(s.t_start_s / dt_s): s for s in timeline.slots}
    ends = {round(s.t_end_s / dt_s): s for s in timeline.slots}
    recv = ecu_bus.recv
    wall0 = time.monotonic()
    next_report = wall0 + progress_every_s
    running: Slot | None = None
    for k in range(n_cycles):
        t_s = k * dt_s
        now_ns = start_ns + k * period_ns
        for bus in clocks:
            bus.now_s = epoch_s + t_s
        if k in starts:
            running = starts[k]
            service.event("manoeuvre_start", starts[k].name, k, now_ns, say=False)
            if progress is not None:
                progress(f"{starts[k].name} ({starts[k].duration_s:g} s)")
                next_report = time.monotonic() + progress_every_s
        elif (progress is not None and running is not None and k % 64 == 0
              and time.monotonic() >= next_report):   # a long manoeuvre (19.7 s) said nothing
            next_report = time.monotonic() + progress_every_s
            progress(f"{running.name}: {t_s - running.t_start_s:.1f} of "
                     f"{running.duration_s:g} s")
        for frame in ecu.frames():
            ecu_bus.send(frame)
        service.cycle(now_ns, k, now_ns)
        while (msg := recv(timeout=0.0)) is not None:
            ecu.receive(msg)
        if log is not None:
            state = ecu.plant.true_state()
            log.floats("/sim/state", now_ns,
                       [t_s, *(float(state.get(name, math.nan)) for name in SIM_STATE_FIELDS[1:])])
        ecu.advance()
        ecu.latch()
        if log is not None and k % 256 == 255:
            log.wait_for_writer()
        if k in ends:
            running = None
            service.event("manoeuvre_end", ends[k].name, k, now_ns, say=False)
    return SessionResult(n_cycles, n_cycles * dt_s, time.monotonic() - wall0,
                         service.summary(), ecu.stats)


@dataclass
class DemoResult:
    """Where the demo wrote its log and report, and what it measured."""

    folder: Path
    log_path: Path
    report_path: Path
    figures: list[Any]
    session: SessionResult
    wall_time_s: float


def default_folder(base: Path | None = None) -> Path:
    """A new folder ``eps-rt-demo-YYYYmmdd-HHMMSS`` (``-2``, ``-3`` ... if it exists)."""
    base = Path.cwd() if base is None else base
    stem = "eps-rt-demo-" + time.strftime("%Y%m%d-%H%M%S")
    folder, n = base / stem, 1
    while folder.exists():
        n += 1
        folder = base / f"{stem}-{n}"
    return folder


IDEAL_SENSORS = {"torque_noise_nm": 0.0, "velocity_noise_radps": 0.0,
                 "torque_resolution_nm": 0.001}
"""Simulator sensor settings of ``run_demo(ideal_sensors=True)``: no noise, DBC resolution."""


def run_demo(folder: Path | None = None, *, controller: str | None = None,
             manoeuvres: Sequence[str] | None = None, model: str = "nonlinear",
             seed: int = 0, frames: bool = False, ideal_sensors: bool = False,
             progress: Callable[[str], None] | None = None,
             progress_every_s: float = 5.0) -> DemoResult:
    """Run the demo session and write ``demo.mcap`` and the report into ``folder``.

    Parameters
    ----------
    folder : Path, optional
        Output folder (created; must not hold a previous ``demo.mcap``); default
        :func:`default_folder`.
    controller : str, optional
        Artifact name or path; default the service's configured controller.
    manoeuvres : sequence of str, optional
        Default every manoeuvre of :data:`eps_rt.manoeuvres.MANOEUVRES`, in order.
    model : str
        Plant model of the simulator (``nonlinear``, ``detailed``, ``linear``).
    seed : int
        Seed of the sensor noise.
    ideal_sensors : bool
        No sensor noise and the torque ADC at the DBC's resolution (1 mNm) instead of the
        simulator's defaults (5 mNm noise, 5 mNm steps): the session is then comparable with
        the design toolchain's own noise-free simulations.
    frames : bool
        Also log every CAN frame (``/can/rx``, ``/can/tx``): about 3 times the records,
        which the logger process needs time for.
    progress : callable(str), optional
        One line per phase and manoeuvre, and within a manoeuvre every
        ``progress_every_s`` of wall time.

    Raises
    ------
    ConfigError, ArtifactError, LogError
        Bad names, an unusable controller, a log that cannot be written.
    """
    from bench_sim.ecu import EcuConfig, SimulatedEcu, make_plant
    from eps_rt.artifact import designed_limits, load_artifact
    from eps_rt.config import load_config, take_designed_limits
    from eps_rt.core import build_core
    from eps_rt.errors import ArtifactError
    from eps_rt.export import check_output_folder, output_folder
    from eps_rt.logread import read_log
    from eps_rt.manoeuvres import MANOEUVRES
    from eps_rt.report import analyse, write_report
    from eps_rt.service import Service, open_log

    say = progress or (lambda _text: None)
    wall0 = time.monotonic()
    names = list(MANOEUVRES) if manoeuvres is None else list(manoeuvres)
    unknown = [n for n in names if n not in MANOEUVRES]
    if unknown or not names:
        raise ConfigError(f"unknown manoeuvre {unknown[0]!r} (known: {', '.join(MANOEUVRES)})"
                          if unknown else "no manoeuvre to run")
    # everything that can be refused is, before the folder is made: a refused demo leaves none
    target = default_folder() if folder is None else Path(folder)
    check_output_folder(target, "demo folder")
    log_path = target / "demo.mcap"
    if log_path.exists():
        raise ConfigError(f"{log_path} exists already: choose another folder")
    given = {"service.reference": "can", "log.frames": frames, "rt.sched_fifo": False, "rt.cpu": -2,
             "rt.mlockall": False, "rt.timer_slack_ns": 0, "rt.gc_freeze": False}
    if controller is not None:
        given["service.controller"] = controller
    config = load_config(given)
    try:
        artifact = load_artifact(config["service.controller"], expected_dt_s=config.dt_s)
    except ArtifactError as error:
        # the demo has no --rate: a rate from EPS_RT_CONFIG or the environment (a bench
        # PC's service settings) is named, or the refusal reads as the demo's own mistake
        source = config.sources["service.rate_hz"]
        if source == "default" or "loop period" not in str(error):
            raise
        raise ArtifactError(f"{error}; service.rate_hz = {config.rate_hz:g} comes from "
                            f"{source}, which the demo takes as eps-rt run does") from None
    config, warnings = take_designed_limits(
        config, designed_limits(artifact.design, artifact.source),
        f"{artifact.name} ({artifact.source})")
    for warning in warnings:
        say(f"warning: {warning}")
    build_core(config, artifact)        # the executor's own checks, before the folder exists
    timeline = Timeline(names)
    plant = make_plant(model)
    folder = output_folder(target, "demo folder")
    say(f"controller {artifact.name}, plant {model}, {len(names)} manoeuvres, "
        f"{timeline.duration_s:.1f} s simulated in lockstep")
    ecu = SimulatedEcu(plant, timeline.scenario(config.dt_s),
                       EcuConfig(rate_hz=config.rate_hz, seed=seed,
                                 **(IDEAL_SENSORS if ideal_sensors else {})))
    client = open_log(config, artifact, str(log_path),
                   extra_topics={"/sim/state": list(SIM_STATE_FIELDS)},
                   extra_metadata={"demo.model": model, "demo.seed": str(seed),
                                   "demo.manoeuvres": ",".join(names)})
    log = PacedLog(client)
    channel = f"eps-rt-demo-{os.getpid()}-{time.monotonic_ns()}"
    buses = [SessionClockBus(channel) for _ in range(2)]
    try:
        service = Service(config, buses[0], artifact, log=log)
        session = run_session(service, ecu, timeline, buses[1], log=log,
                              progress=lambda text: say(f"  {text}"),
                              progress_every_s=progress_every_s)
    finally:
        for bus in buses:
            bus.shutdown()
        code = client.close()
    if code != 0:
        from eps_rt.errors import LogError

        raise LogError(f"demo log writer exited with {code}: {client.error_output().strip()}")
    say(f"simulated {session.sim_time_s:.1f} s in {session.wall_time_s:.1f} s "
        f"({log.waits_s:.1f} s waiting for the log writer); writing the report")
    report_path = write_report(log_path, folder, progress=lambda text: say(f"  {text}"))
    data = analyse(read_log(log_path))
    return DemoResult(folder, log_path, report_path, data.figures, session,
                      time.monotonic() - wall0)
