"""Separate processes over python-can's udp_multicast inside a private network namespace."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.netns

RECEIVER = textwrap.dedent("""
    import can, sys
    with can.Bus(interface="udp_multicast", channel=sys.argv[1]) as bus:
        print("ready", flush=True)
        got = []
        while len(got) < 5:
            msg = bus.recv(timeout=10.0)
            if msg is None:
                sys.exit("timeout")
            got.append(msg)
        print(" ".join(f"{m.arbitration_id:x}:{m.data.hex()}" for m in got), flush=True)
""")

SENDER = textwrap.dedent("""
    import can, sys
    with can.Bus(interface="udp_multicast", channel=sys.argv[1]) as bus:
        for i in range(5):
            bus.send(can.Message(arbitration_id=0x1A0 + i, data=bytes([i, 0xFF]),
                                 is_extended_id=False))
""")


def test_namespace_has_only_a_multicast_loopback(netns) -> None:
    links = netns.run(["ip", "-o", "link", "show"], capture_output=True, text=True).stdout
    assert [line.split(":")[1].strip() for line in links.splitlines()] == ["lo"]
    assert "MULTICAST" in links and "UP" in links
    routes = netns.run(["ip", "route", "show"], capture_output=True, text=True).stdout
    assert "224.0.0.0/4 dev lo" in routes


def test_frames_cross_processes_over_udp_multicast(netns) -> None:
    receiver = netns.popen([sys.executable, "-c", RECEIVER, netns.udp_channel],
                           stdout=subprocess.PIPE, text=True)
    assert receiver.stdout is not None
    assert receiver.stdout.readline().strip() == "ready"
    netns.run([sys.executable, "-c", SENDER, netns.udp_channel], timeout=30)
    out, _ = receiver.communicate(timeout=30)
    assert receiver.returncode == 0
    assert out.split() == [f"{0x1A0 + i:x}:{i:02x}ff" for i in range(5)]


def _wait_for(proc: subprocess.Popen, needle: str, timeout_s: float) -> str:
    """stderr of ``proc`` up to the first line containing ``needle``."""
    import selectors
    import time

    assert proc.stderr is not None
    seen = []
    end = time.monotonic() + timeout_s
    with selectors.DefaultSelector() as selector:
        selector.register(proc.stderr, selectors.EVENT_READ)
        while time.monotonic() < end:
            if not selector.select(timeout=0.5):
                if proc.poll() is not None:
                    break
                continue
            line = proc.stderr.readline()
            if not line and proc.poll() is not None:
                break
            seen.append(line)
            if needle in line:
                return "".join(seen)
    raise AssertionError(f"no {needle!r} within {timeout_s} s: {''.join(seen)[-1500:]}")


def test_the_service_does_not_log_its_own_echoes_as_received(netns, tmp_path) -> None:
    """udp_multicast hands every frame back to its sender: the service's /can/rx must hold
    what other nodes sent (here a stranger using the command's ID with its own payload), not
    the service's own commands and status frames, which are counted as echoes instead."""
    import json

    import numpy as np

    from eps_rt.logread import read_log

    log_path, summary_path = tmp_path / "service.mcap", tmp_path / "summary.json"
    service = netns.popen([sys.executable, "-m", "eps_rt.cli", "run", "-i", "udp_multicast",
                           "-c", netns.udp_channel, "--reference", "step", "--no-rt",
                           "--duration", "3", "--log", str(log_path), "--progress", "0",
                           "--summary-json", str(summary_path)],
                          stderr=subprocess.PIPE, text=True)
    _wait_for(service, "running", 60)
    stranger = SENDER.replace("0x1A0 + i", "0x0A4").replace("bytes([i, 0xFF])",
                                                          "bytes([0xEE, i, 0, 0])")
    netns.run([sys.executable, "-c", stranger, netns.udp_channel], timeout=30)
    err = service.communicate(timeout=60)[1]
    assert service.returncode == 0, err
    log = read_log(log_path, topics=["/can/rx", "/can/tx"])
    rx_ids = np.asarray(log.table("/can/rx")["id"])
    tx_ids = np.asarray(log.table("/can/tx")["id"])
    assert np.count_nonzero(tx_ids == 0x0A4) > 1000         # the service did send commands
    assert np.count_nonzero(rx_ids == 0x1A0) == 0            # none of its status came back
    assert sorted(log.table("/can/rx")["data"][rx_ids == 0x0A4].tolist()) == [
        f"ee{i:02x}0000" for i in range(5)]                      # the stranger's five frames
    summary = json.loads(summary_path.read_text())
    assert summary["own_echoes"] >= len(tx_ids) - 5          # the last few may be in flight


def _sensor_gap_s(service_log) -> float:
    """Longest silence between EPS_TorqueSensor frames the service received [s, bus clock]."""
    import numpy as np

    from eps_rt.logread import read_log

    rx = read_log(service_log, topics=["/can/rx"]).table("/can/rx")
    stamps = np.asarray(rx["timestamp"], dtype=float)[np.asarray(rx["id"]) == 0x0A0]
    return float(np.max(np.diff(stamps))) if stamps.size > 1 else float("inf")


def _closed_loop_run(netns, folder):
    """One attempt: simulator, service and HIL runner as processes; the HIL result, the
    service's stderr and the two log paths."""
    import signal

    folder.mkdir()
    bus = ["-i", "udp_multicast", "-c", netns.udp_channel]
    service_log, hil_log = folder / "service.mcap", folder / "hil.mcap"
    sim = netns.popen([sys.executable, "-m", "bench_sim.cli", "run", *bus, "--duration", "120",
                       "--rt", "--cpu", "0", "--spin-us", "0"], stderr=subprocess.PIPE,
                      text=True)
    _wait_for(sim, "real time at", 60)
    service = netns.popen([sys.executable, "-m", "eps_rt.cli", "run", *bus, "--reference",
                           "can", "--spin-us", "0", "--log", str(service_log), "--progress",
                           "0"], stderr=subprocess.PIPE, text=True)
    _wait_for(service, "running", 60)
    hil = netns.run([sys.executable, "-m", "eps_rt.cli", "hil", "step_1nm", *bus, "--rt",
                     "--spin-us", "0", "--cpu", "0", "--log", str(hil_log)],
                    capture_output=True, text=True, timeout=120, check=False)
    for proc in (service, sim):
        proc.send_signal(signal.SIGINT)
    service_err = service.communicate(timeout=60)[1]
    sim.communicate(timeout=60)
    return hil, service_err, service_log, hil_log


@pytest.mark.slow
def test_simulator_service_and_hil_as_processes_in_real_time(netns, tmp_path) -> None:
    """eps-sim run, eps-rt run --reference can and eps-rt hil step_1nm: three processes on
    udp_multicast, in real time. The HIL run must be valid (the service ran the whole
    manoeuvre) and the service's own log must tell the same story as the HIL log.

    Real time needs real-time scheduling, as on a bench PC (deploy/REALTIME.md): each process
    runs under SCHED_FIFO and sleeps rather than spins, the service on the last CPU, the ECU
    and the supervisor on the first. Even so this VM's hypervisor freezes all of them now and
    then for 10-60 ms, longer than the service's 10 ms sensor timeout (measured: a C loop at
    SCHED_FIFO priority 80 saw stalls of 5-18 ms while this test ran, 50-60 ms gaps beside
    two CPU hogs). When the sensor frames really stopped that
    long (their bus timestamps in the service's own log say so), the service must have
    stopped safely for SENSOR_TIMEOUT, and the run is made again, up to three times; so is a
    run the HIL runner declares invalid because it was frozen itself (a silence of more than
    10 ms in the frames it logged). Any other failure fails at once. Three frozen attempts
    skip the test with the gaps measured."""
    import numpy as np

    from eps_rt.hileval import series_from_log
    from eps_rt.logread import read_log

    stalls = []
    for attempt in range(3):
        hil, service_err, service_log, hil_log = _closed_loop_run(netns, tmp_path / str(attempt))
        report = hil.stdout + hil.stderr + service_err[-2000:]
        if hil.returncode == 4 and "SAFE_STOP" in hil.stdout:
            gap_s = _sensor_gap_s(service_log)
            assert gap_s > 0.010, f"stopped without a sensor silence ({gap_s:.4f} s): {report}"
            assert "SENSOR_TIMEOUT" in service_err, report
            stalls.append(gap_s)
            continue
        if hil.returncode == 4 and "the runner or the bus stalled" in hil.stdout:
            # the HIL runner itself was frozen (it logs frames when it drains them): its
            # measured silence, as the service's above
            # whole ms, or tenths just over the limit (10.4 ms): c9b92af
            stalls.append(float(re.search(r"logged for (\d+(?:\.\d+)?) ms", hil.stdout)[1])
                          / 1000)
            continue
        break
    else:
        # every attempt checked the safe stop above; the closed loop itself needs a host that
        # holds 1 kHz, which this one did not (a C loop misses half its deadlines at 55 %
        # steal): said as a skip with the measured gaps, never counted as a pass
        pytest.skip(f"host froze the sensor frames or the HIL runner in all 3 attempts "
                    f"(gaps {stalls} s, limit 0.010 s); each stop was checked as safe")
    assert hil.returncode in (0, 3), report     # valid run, evaluated
    for figure in ("overshoot_nm", "rise_time_s", "settling_time_s"):
        assert figure in hil.stdout
    assert "invalid run" not in hil.stdout
    assert "final state" in service_err

    series = series_from_log(hil_log)
    assert not series.notes
    # the loop closed: the torque measured on the bus ends near the 1 Nm reference
    tail = series.torque_nm[series.t_s > 0.5]
    assert abs(float(np.mean(tail)) - 1.0) < 0.15
    # the service's own log over the same interval (same monotonic clock in both logs)
    log = read_log(service_log)
    cycles = log.table("/eps/cycle")
    events = read_log(hil_log).table("/eps/event")
    assert events["kind"].tolist()[:2] == ["settle_start", "manoeuvre_start"]
    t0_ns = int(events.log_time_ns[1])          # t = 0: after the settle time
    t_s = (cycles.log_time_ns - t0_ns) * 1e-9
    inside = (t_s >= 0.0) & (t_s <= 0.6)
    assert set(np.asarray(cycles["state"])[inside][50:].tolist()) <= {"ACTIVE", "DEGRADED"}
    r = np.asarray(cycles["torque_ref_nm"], dtype=float)[inside]
    y = np.asarray(cycles["torque_nm"], dtype=float)[inside]
    keep = np.isfinite(r) & np.isfinite(y)
    # both ends see the same step, the service a frame latency later: the reference and the
    # torque the service used, cycle by cycle, are what the HIL runner sent and heard then.
    # Compared as traces, not as figures: on a loaded host the loop may not have settled from
    # its activation when the step comes (a run with 131 overruns met the step at 0.255 Nm;
    # the HIL's 90 % crossing of the step's height, 1.155 Nm, never came while the service's
    # own did: rise "inf" against 0.061 s for the same frames).
    t_cycle = t_s[inside][keep]
    during = (t_cycle >= 0.01) & (t_cycle <= 0.59)
    assert r[keep][during].min() == 0.0 and r[keep][during].max() == 1.0
    sent = np.interp(t_cycle, series.t_s, series.ref_nm)
    # (the reference differs only in the frame latency around the step: a few cycles)
    assert np.count_nonzero(np.abs(r[keep][during] - sent[during]) > 0.5) <= 5
    heard = np.interp(t_cycle, series.t_s, series.torque_nm)
    # (median 1.6-1.8 mNm measured; the same traces 20 ms apart: 16-21 mNm)
    assert float(np.median(np.abs(y[keep][during] - heard[during]))) < 0.01
    # and the same settled torque (the sensor samples the service used are the frames the
    # HIL runner heard)
    service_tail = y[keep][t_s[inside][keep] > 0.5]
    assert float(np.mean(service_tail)) == pytest.approx(float(np.mean(tail)), abs=0.05)


def test_hil_without_a_service_is_an_invalid_run_not_an_error(netns, tmp_path) -> None:
    """An ECU on the bus but no service: the run is made and logged, and it is invalid
    (exit 4: retry once the service is up), not a set-up error (1) nor a miss (3)."""
    bus = ["-i", "udp_multicast", "-c", netns.udp_channel]
    sim = netns.popen([sys.executable, "-m", "bench_sim.cli", "run", *bus, "--duration", "60",
                       "--model", "linear"], stderr=subprocess.PIPE, text=True)
    _wait_for(sim, "real time at", 60)
    hil = netns.run([sys.executable, "-m", "eps_rt.cli", "hil", "step_1nm", *bus, "--log",
                     str(tmp_path / "hil.mcap")],
                    capture_output=True, text=True, timeout=120, check=False)
    assert hil.returncode == 4, hil.stdout + hil.stderr
    assert "invalid run: no EPS_ControllerStatus frame" in hil.stdout
    # its figures are shown but not judged: a pass or FAIL beside 'invalid run' read as one
    table = hil.stdout.split("invalid run:")[0].splitlines()
    assert table[0].split() == ["manoeuvre", "figure", "value", "unit", "target", "result"]
    assert len(table) == 5 and all(row.endswith("not judged") for row in table[1:4])
    assert table[4].startswith("settle time 1.000 s before t = 0 (not judged)")
    assert "pass" not in hil.stdout and "FAIL" not in hil.stdout
    assert (tmp_path / "hil.mcap").stat().st_size > 0
