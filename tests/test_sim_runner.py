"""bench_sim.runner: lockstep and real-time stepping against a scripted peer on a virtual bus.

Written for hand mutations of runner.py that test_ecu let through: in lockstep the latched
command applied in the period it answers (no computation delay), a foreign frame or a copy
of the last command taken as the period's answer, the copies not counted; in real time no
command ever latched."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader
from peers import ServicePeer, constant, counting, lockstep_against

from bench_sim.ecu import EcuConfig, SimulatedEcu, make_plant
from bench_sim.runner import run_realtime

QUIET = EcuConfig(torque_noise_nm=0.0, torque_resolution_nm=0.0, velocity_noise_radps=0.0,
                  velocity_resolution_radps=0.0)


def test_lockstep_applies_command_k_in_period_k_plus_1_and_waits_past_other_frames(
        tmp_path: Path) -> None:
    """The peer answers sensor frame k with command k (k mNm). On frame 21 it first sends a
    copy of command 20 and a reference frame (neither is period 21's answer), and command
    21 only 20 ms later. Period k applies command k - 1 throughout: the records, logged
    before each step, hold the request applied in the period before (command k - 2)."""
    reference = ("EPS_TorqueReference", {"SteeringTorqueReference": 0.0, "ReferenceValid": 0})
    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    result, _ = lockstep_against(counting(late_at=21, before_late=[reference]), ecu,
                                 tmp_path / "sim.mcap")
    assert result.lockstep_wait_timeouts == 0
    assert result.lockstep_duplicates == 1
    with open(tmp_path / "sim.mcap", "rb") as handle:
        records = [json.loads(m.data) for _, _, m in make_reader(handle).iter_messages(
            topics=["/sim/state"])]
    assert len(records) == 40
    assert [round(r["command_nm"] * 1000) for r in records[1:]] == list(range(39))
    applied = [round(r["motor_torque_req_nm"] * 1000) for r in records]
    assert applied == [0, 0, *range(38)]


def test_realtime_commands_reach_the_motor() -> None:
    """A peer answering every torque frame with 1 Nm: after 0.2 s the PT1 motor (tau of a
    few ms) gives 1 Nm. Without the latch of the commands drained each period it gave 0."""
    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    with ServicePeer(constant(1.0)) as peer, \
            can.Bus(interface="virtual", channel=peer.channel) as bus:
        result = run_realtime(ecu, bus, duration_s=0.2)
    assert result.periods == 200
    assert ecu.stats.commands_valid > 0
    assert ecu.state_record()["command_nm"] == 1.0
    assert ecu.plant.motor_torque_nm == pytest.approx(1.0, abs=0.05)


def test_the_log_writer_of_a_killed_simulator_finishes_the_file_and_exits(
        tmp_path: Path) -> None:
    """eps-sim run --log, SIGKILLed (a bench engineer's kill -9, the OOM killer): its writer
    process must not outlive it. It blocked in queue.get() for ever (its own copy of the
    queue's pipe kept it open), reparented to init with the MCAP file unfinished, and so did
    multiprocessing's resource tracker (seen 7 min after such a kill over udp_multicast).
    Now it notices its parent gone, writes what reached it and closes the file: all 120
    records handed over before the kill are in it, with its summary (make_reader reads it
    whole)."""
    import os
    import signal
    import subprocess
    import sys
    import textwrap
    import time

    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import os, signal
        from bench_sim.runner import SimStateLog
        log = SimStateLog({str(path)!r}, background=True)
        for k in range(120):
            log.state(k * 1_000_000, {{"t": k * 1e-3, "k": k}})
        log.flush()
        log._queue.close()
        log._queue.join_thread()          # every batch is in the pipe to the writer
        print(log._proc.pid, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    out = tmp_path / "out.txt"          # a file, not a pipe: an orphaned writer holds it
    with open(out, "w") as handle:
        proc = subprocess.run([sys.executable, "-c", script], stdout=handle,
                              stderr=subprocess.STDOUT, timeout=60)
    assert proc.returncode == -signal.SIGKILL, out.read_text()
    writer_pid = int(out.read_text().split()[0])
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and os.path.exists(f"/proc/{writer_pid}"):
        time.sleep(0.05)
    alive = os.path.exists(f"/proc/{writer_pid}")
    if alive:                                   # the old writer: do not leave it behind
        os.kill(writer_pid, signal.SIGKILL)
    assert not alive, "the simulator's log writer outlived the simulator"
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        assert reader.get_summary() is not None
        records = [json.loads(m.data) for _, _, m in reader.iter_messages(
            topics=["/sim/state"])]
    assert [r["k"] for r in records] == list(range(120))


def test_eps_sim_run_documents_its_exit_status_and_keeps_it_on_ctrl_c(tmp_path: Path) -> None:
    """The help names the exit statuses (it named none; README neither), and Ctrl-C in the
    middle of a run is the documented 0 with the summary written (no period of it had a
    command: no service is on the bus)."""
    import signal
    import subprocess
    import sys

    from bench_sim.cli.run import EPILOG

    assert "exit status: 0 when the run ended" in EPILOG
    assert "SIGINT exits 130 ('interrupted')" in EPILOG
    summary = tmp_path / "summary.json"
    proc = subprocess.Popen([sys.executable, "-m", "bench_sim.cli", "run", "-i", "virtual",
                             "-c", f"sim-{tmp_path.name}", "--summary-json", str(summary)],
                            stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stderr:                # the period loop has begun
            if line.startswith("eps-sim: real time at 1000 Hz"):
                break
        proc.send_signal(signal.SIGINT)
        rest = proc.stderr.read()
        assert proc.wait(timeout=60) == 0, rest
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "Traceback" not in rest
    data = json.loads(summary.read_text())
    assert data["command_timeout_periods"] == data["periods"]      # no service on the bus


def test_a_late_wake_up_does_not_run_past_the_scenario_end() -> None:
    """--until-scenario-end in real time: a wake-up several periods late near the end (a
    loaded bench PC; here the stop callback stalls the loop 15 ms, more than the periods
    left, once 590 have run) advanced the plant by every missed period, so a 0.6 s scenario
    stopped after 601-605 periods ('0.601 s simulated'; CI-like load made test_cli_errors'
    scenario-end test fail). The advance is capped at the periods the scenario has left, as
    it is for duration_s. (A load stall may jump past 590 to the end before the callback's:
    the cap is what holds that one at 600 too.)"""
    import time

    from bench_sim.scenarios import load_scenario

    ecu = SimulatedEcu(make_plant("linear"), config=QUIET, scenario=load_scenario("step_1nm"))
    assert ecu.scenario.duration_s == pytest.approx(0.6)
    stalled = []

    def stop() -> bool:
        if ecu.period_index >= 590 and not stalled:
            stalled.append(ecu.period_index)
            time.sleep(0.015)
        return False

    with can.Bus(interface="virtual", channel="runner-scenario-end") as bus:
        result = run_realtime(ecu, bus, until_scenario_end=True, stop=stop)
    assert result.overruns >= 1                    # a late wake-up came
    assert result.periods == 600 and ecu.finished
    assert result.sim_time_s == pytest.approx(0.6)
