"""eps_rt.serviceevents: the /eps/event records and console lines a service writes.

A service in lockstep with a scripted ECU on python-can's virtual bus, with a real MCAP log
and a Reporter writing to a string; the log-drop episodes are given as drop counts per
status slot, so no test waits for a writer to fall behind.
"""

from __future__ import annotations

import io
import itertools
import json
import signal
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from eps_rt.config import load_config
from eps_rt.logger import open_log
from eps_rt.peer import ScriptedEcu
from eps_rt.service import Service
from eps_rt.serviceevents import Reporter

NS = 1_000_000
START_NS = 7_000_000_000            # a monotonic clock's reading at the first cycle
_channel = itertools.count()


@pytest.fixture(scope="module")
def artifact(pi_test_artifact):
    return pi_test_artifact


class Lockstep:
    """A service (a log, a reporter to a string) and a scripted ECU, stepped together."""

    def __init__(self, artifact, log=None, progress_s: float = 0.0) -> None:
        channel = f"events-{next(_channel)}"
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.peer_bus = can.Bus(interface="virtual", channel=channel)
        self.ecu = ScriptedEcu(self.peer_bus)
        self.stream = io.StringIO()
        self.service = Service(load_config({"service.reference": "step"}, env={}), self.bus,
                               artifact, log=log, reporter=Reporter(stream=self.stream),
                               progress_s=progress_s)
        self.k = 0

    def step(self, n: int, **cycle) -> None:
        for _ in range(n):
            self.ecu.send()
            self.service.cycle(START_NS + self.k * NS, **cycle)
            self.ecu.receive()
            self.ecu.advance()
            self.k += 1

    def lines(self) -> list[str]:
        """The console lines so far (closes the reporter, which flushes them)."""
        self.service.reporter.close()
        return self.stream.getvalue().splitlines()

    def close(self) -> None:
        self.service.reporter.close()
        self.bus.shutdown()
        self.peer_bus.shutdown()


def _events(path: Path) -> list[dict]:
    with open(path, "rb") as f:
        return [json.loads(m.data) for _, _, m in
                make_reader(f).iter_messages(topics=["/eps/event"])]


def _config_log(artifact, path: Path):
    return open_log(load_config({"service.reference": "step"}, env={}), artifact, str(path))


def test_an_event_carries_its_time_since_the_start_its_state_and_its_line(
        artifact, tmp_path: Path) -> None:
    """Each state change is an /eps/event with its cycle, its time in s since the first
    cycle (0.203 s for cycle 203, whatever the clock read at the start) and the state it
    entered, and a console line 'eps-rt: KIND: DETAIL'; an event with say=False is logged
    and not printed."""
    log = _config_log(artifact, tmp_path / "events.mcap")
    rig = Lockstep(artifact, log=log)
    try:
        rig.step(200)
        rig.ecu.silent = True
        rig.step(20)
        rig.service.event("note", "logged only", 219, START_NS + 219 * NS, say=False)
        lines = rig.lines()
    finally:
        rig.close()
        status = log.close()
    assert status == 0
    got = [(e["kind"], e["detail"], e["cycle"], round(e["t"], 9), e["state"])
           for e in _events(tmp_path / "events.mcap")]
    assert got == [("state", "INIT -> ACTIVE", 0, 0.0, "ACTIVE"),
                   ("state", "ACTIVE -> DEGRADED (SENSOR_TIMEOUT)", 203, 0.203, "DEGRADED"),
                   ("state", "DEGRADED -> SAFE_STOP (SENSOR_TIMEOUT)", 210, 0.21, "SAFE_STOP"),
                   ("note", "logged only", 219, 0.219, "SAFE_STOP")]
    assert lines == ["eps-rt: state: INIT -> ACTIVE",
                     "eps-rt: state: ACTIVE -> DEGRADED (SENSOR_TIMEOUT)",
                     "eps-rt: state: DEGRADED -> SAFE_STOP (SENSOR_TIMEOUT)"]


def test_log_drop_episodes_are_events_at_their_start_each_second_and_their_end(
        artifact, tmp_path: Path) -> None:
    """Drop counts given per status slot (every 10 cycles at 1000 Hz): an episode from
    cycle 10 to 1010 (1 more drop each slot: 5 ... 105) is one event at its start, one a
    second later (k = 1010, exactly the second) counting the drops since the last event, and
    one at its end counting the whole episode; a second episode later is counted from its
    own start; only the run's first drop event is printed."""
    path = tmp_path / "drops.mcap"
    log = _config_log(artifact, path)
    rig = Lockstep(artifact, log=log)
    service = rig.service
    try:
        rig.step(1)                                     # INIT -> ACTIVE, start_ns set
        for k in range(10, 1011, 10):
            service._report_drops(k, START_NS + k * NS, 5 + (k - 10) // 10)
        for k in range(1020, 2000, 10):                 # none more: the episode ended
            service._report_drops(k, START_NS + k * NS, 105)
        service._report_drops(2000, START_NS + 2000 * NS, 111)
        service._report_drops(2010, START_NS + 2010 * NS, 130)
        service._report_drops(2020, START_NS + 2020 * NS, 130)
        lines = rig.lines()
    finally:
        rig.close()
        status = log.close()
    assert status == 0
    got = [(e["cycle"], e["detail"]) for e in _events(path) if e["kind"] == "log_drop"]
    assert got == [
        (10, "log records dropped (ring full): 5, 5 in all"),
        (1010, "log records still dropped: 100 more, 105 in all"),
        (1020, "log records no longer dropped: 105 in this episode, 105 in all"),
        (2000, "log records dropped (ring full): 6, 111 in all"),
        (2020, "log records no longer dropped: 25 in this episode, 130 in all")]
    assert [e["t"] for e in _events(path) if e["kind"] == "log_drop"] == pytest.approx(
        [0.01, 1.01, 1.02, 2.0, 2.02])
    assert [line for line in lines if "log_drop" in line] == [
        "eps-rt: log_drop: log records dropped (ring full): 5, 5 in all"]


def test_a_progress_line_gives_the_time_state_overruns_lateness_and_log_drops(
        artifact, tmp_path: Path) -> None:
    """progress_s = 1 at 1000 Hz: a line at cycles 1000 and 2000, each with the run's time
    in s (not in cycles), its state, the overruns so far (3, from one cycle after 3 missed
    deadlines), the largest lateness so far (250 us) and, with a log, its drops."""
    log = _config_log(artifact, tmp_path / "progress.mcap")
    rig = Lockstep(artifact, log=log, progress_s=1.0)
    try:
        rig.step(500)
        rig.k += 3
        rig.step(1, missed=3)
        rig.step(1, deadline_ns=START_NS + rig.k * NS - 250_000)
        rig.step(2100 - rig.k)
        lines = rig.lines()
        drops = log.drops
    finally:
        rig.close()
        status = log.close()
    assert status == 0
    progress = [line for line in lines if line.startswith("eps-rt: t ")]
    assert progress == [f"eps-rt: t {t} s, ACTIVE, 3 overruns, lateness max 250 us, "
                        f"{drops} log drops" for t in (1, 2)]


def test_progress_0_prints_no_progress_line(artifact) -> None:
    """--progress 0 is never: 300 cycles, no 'eps-rt: t' line (only the state change)."""
    rig = Lockstep(artifact, progress_s=0.0)
    try:
        rig.step(300)
        lines = rig.lines()
    finally:
        rig.close()
    assert lines == ["eps-rt: state: INIT -> ACTIVE"]


def test_a_dead_log_writer_is_one_event_at_the_first_status_period(
        artifact, tmp_path: Path) -> None:
    """A writer killed before the first cycle: the first status period (cycle 0) says so,
    with its exit status (-9), and in the 250 periods after it is not said again (not once
    every 100 periods, the second its check comes round)."""
    log = _config_log(artifact, tmp_path / "dead.mcap")
    rig = Lockstep(artifact, log=log)
    service = rig.service
    try:
        log.process.send_signal(signal.SIGKILL)
        log.process.wait(timeout=10)
        rig.step(1)                                     # cycle 0: the first status period
        first = rig.lines()
        stream = io.StringIO()
        service.reporter = Reporter(stream=stream)
        for k in range(20, 2510, 10):
            service._housekeeping(k, START_NS + k * NS)
        service.reporter.close()
    finally:
        rig.close()
        log.close()
    dead = ("eps-rt: log: log writer exited (-9); the loop goes on, records are dropped and "
            "counted")
    assert first[-1] == dead
    assert dead not in stream.getvalue()


def test_the_progress_period_is_rounded_to_whole_status_periods(artifact) -> None:
    """progress_s = 0.016 at 1000 Hz is 1.6 status periods, rounded to 2: in 100 cycles a
    line at cycles 20, 40, 60 and 80 (truncated to 1 period it was every 10)."""
    rig = Lockstep(artifact, progress_s=0.016)
    try:
        rig.step(100)
        lines = rig.lines()
    finally:
        rig.close()
    assert rig.service.progress_every == 20
    assert len([line for line in lines if line.startswith("eps-rt: t 0 s, ACTIVE")]) == 4


@pytest.mark.parametrize(("rate_hz", "progress_s", "every"), [
    (550.0, 1.0, 550), (550.0, 5.0, 2750), (1250.0, 1.0, 1250), (1000.0, 0.016, 20),
    (1000.0, 0.0, 0),
])
def test_the_progress_period_is_whole_exact_status_periods(tmp_path, rate_hz: float,
                                                           progress_s: float,
                                                           every: int) -> None:
    """At a rate that is no multiple of the 100 Hz status rate the status slot is a fraction
    of cycles (5.5 at 550 Hz); the progress period was a whole number of the rounded slot
    (6 x 92 = 552 cycles for 1 s at 550 Hz), so its 't N s' lines drifted 3.6 ms a second.
    It is now whole slots of the exact length: 1 s is 550 cycles at 550 Hz."""
    from eps_rt.artifact import load_artifact, write_artifact

    cfg = load_config({"service.reference": "step", "service.rate_hz": rate_hz}, env={})
    dt = 1.0 / rate_hz
    write_artifact(tmp_path / "pi.json", name="pi_rate", dt_s=dt, A=[[1.0]],
                   B=[[-dt, dt, 0.0]], C=[[2.0]], D=[[-0.05, 0.05, 0.0]],
                   design={"method": "test PI"})
    bus = can.Bus(interface="virtual", channel=f"events-rate-{next(_channel)}")
    try:
        service = Service(cfg, bus, load_artifact(tmp_path / "pi.json"), progress_s=progress_s)
    finally:
        bus.shutdown()
    assert service.progress_every == every
