"""Report: figures equal the shared evaluation on the same series, timing statistics, E2E
counts of injected errors, truncated logs, CSV export, manoeuvre detection."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eps_rt.codec import Packer
from eps_rt.evaluation import amplitude_ratios, evaluate
from eps_rt.logread import read_log
from eps_rt.manoeuvres import get_manoeuvre
from eps_rt.mcaplog import DROPS_METADATA_NAME, LogWriter, build_metadata, frame_record
from eps_rt.report import analyse, write_report
from eps_rt.segments import segment_series

DT_S = 1e-3
PLAN = [("step_1nm", 0.5), ("sine_3hz", 1.5), ("frequency_response", 4.0),
        ("rack_force_500n", 4.0 + math.ceil(get_manoeuvre("frequency_response").duration_s))]
"""(manoeuvre, start [s since service start]) of the synthetic session."""


def _lowpass(r: np.ndarray, cutoff_hz: float, delay: int = 2) -> np.ndarray:
    """Measured torque stand-in: a delayed discrete first-order low-pass of the reference."""
    a = math.exp(-2 * math.pi * cutoff_hz * DT_S)
    y = np.zeros_like(r)
    for k in range(1, r.size):
        y[k] = a * y[k - 1] + (1 - a) * r[max(k - delay, 0)]
    return y


def _segment_series(name: str, cutoff_hz: float = 25.0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s since manoeuvre start, reference, 'measured') of one manoeuvre; the 'measured'
    torque is the reference through :func:`_lowpass` at ``cutoff_hz``."""
    m = get_manoeuvre(name)
    n = round(m.duration_s / DT_S)
    t = np.arange(n + 1) / 1000.0
    r = m.reference_nm(t)
    if name == "rack_force_500n":     # reference 0: a disturbance bump that decays
        tau = 0.05
        y = np.where(t >= 0.1, 0.4 * np.exp(-(t - 0.1) / tau) * np.sin(40 * (t - 0.1)), 0.0)
    else:
        y = _lowpass(r, cutoff_hz)
    return t, r, y


def _write_session(path: Path, *, events: bool = True, frames: list | None = None,
                   metadata_extra: dict | None = None,
                   plan: list[tuple[str, float]] = PLAN,
                   missing: range = range(0), until_s: float = math.inf,
                   cutoff_hz: float = 25.0) -> dict[str, tuple]:
    """``missing``: cycles whose record is not written (dropped by the logger); ``until_s``:
    the session stops there [s] (interrupted), whatever the plan; ``cutoff_hz``: of the
    low-pass that stands for the closed loop."""
    series = {name: _segment_series(name, cutoff_hz) for name, _ in plan}
    rows = []      # (t since service start, ref, y)
    k0 = 0
    for name, t_start in plan:
        t, r, y = series[name]
        k_start = round(t_start / DT_S)
        rows += [((k0 + i) / 1000.0, 0.0, 0.0) for i in range(k_start - k0)]
        rows += [((k_start + i) / 1000.0, float(r[i]), float(y[i])) for i in range(t.size)]
        k0 = k_start + t.size
    rows = [row for row in rows if row[0] <= until_s + 1e-9]
    with LogWriter(path, chunk_size=64_000) as log:
        log.add_metadata("eps_rt", build_metadata(
            {}, controller_name="test", controller_sha256="0" * 64, extra=metadata_extra))
        for k, (t, r, y) in enumerate(rows):
            t_ns = 10**9 + k * 10**6
            for name, t_start in plan:
                if events and abs(t - t_start) < 1e-9:
                    log.write("/eps/event", t_ns, {"t": t, "cycle": k,
                                                   "kind": "manoeuvre_start", "detail": name})
            if k in missing:
                continue
            log.write("/eps/cycle", t_ns, {
                "cycle": k, "t": t, "lateness_us": float((k * 37) % 101) / 3,
                "compute_us": 40.0 + (k % 13), "torque_ref_nm": r, "torque_nm": y,
                "rotor_velocity_radps": 10 * y, "motor_torque_cmd_nm": y / 2,
                "state": "INIT" if k < 10 else "ACTIVE", "faults": 0, "rx_rejected": 0})
        for t_ns, record in frames or []:
            log.write("/can/rx", t_ns, record)
    return series


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("report") / "session.mcap"
    return path, _write_session(path)


def test_figures_equal_the_evaluation_of_the_same_series(session: tuple[Path, dict]) -> None:
    path, series = session
    data = analyse(read_log(path))
    assert [(s.name, s.source) for s in data.segments] == [(n, "event") for n, _ in PLAN]
    assert not data.not_evaluated
    got = {(f.manoeuvre, f.name): f for f in data.figures}
    expected = [f for name, _ in PLAN for f in evaluate(name, *series[name])]
    assert len(got) == len(expected) == 3 + 1 + 3 + 2
    for f in expected:
        g = got[(f.manoeuvre, f.name)]
        assert g.value == pytest.approx(f.value, rel=1e-12, abs=1e-12), (f.manoeuvre, f.name)
        assert g.passed == f.passed
    # the Bode data is that of the shared amplitude-ratio fit over the measure windows
    m = get_manoeuvre("frequency_response")
    t, r, y = series["frequency_response"]
    windows = [(f, t1, t2) for f, _, t1, t2 in m.segments()]
    f_direct, ratio_direct, _ = amplitude_ratios(t, r, y, windows)
    f_rep, ratio_rep, _ = data.frequency_response
    assert np.array_equal(f_rep, f_direct)
    assert np.allclose(ratio_rep, ratio_direct, rtol=1e-12)
    # and the 25 Hz low-pass with 2 ms delay leaves the band somewhere below 40 Hz
    assert ratio_rep.min() < 0.8


def test_timing_statistics_and_timeline(session: tuple[Path, dict]) -> None:
    path, _ = session
    log = read_log(path)
    data = analyse(log)
    lateness = log.table("/eps/cycle")["lateness_us"]
    stats = {s.name: s for s in data.timing}["lateness_us"]
    assert stats.n == lateness.size
    assert stats.p50_us == np.percentile(lateness, 50)
    assert stats.p999_us == np.percentile(lateness, 99.9)
    assert stats.max_us == pytest.approx(100 / 3)
    assert [(s, a) for a, _, s, _ in data.states] == [("INIT", 0.0), ("ACTIVE", 0.01)]


def test_e2e_counts_of_injected_errors(tmp_path: Path) -> None:
    packer = Packer()
    frames = []
    for k in range(40):
        fid, payload = packer.pack_data("EPS_TorqueSensor",
                                        {"TorsionBarTorque": 0.1, "TorqueSensorStatus": 0})
        data = bytearray(payload)
        if k in (5, 20):
            data[-1] ^= 0xFF                      # CRC byte of the DBC layout is the last
        frames.append((10**9 + k * 10**6, frame_record(k * 1e-3, fid, bytes(data))))
        if k == 30:                               # the same frame again: a repeated counter
            frames.append((10**9 + k * 10**6 + 1, frame_record(k * 1e-3, fid, bytes(data))))
    frames.append((10**9, frame_record(0.0, 0x7F0, b"\x00")))    # not in the DBC
    path = tmp_path / "e2e.mcap"
    _write_session(path, frames=frames)
    data = analyse(read_log(path))
    health = data.e2e["EPS_TorqueSensor"]
    assert health["frames"] == 41
    assert health["crc_errors"] == 2
    assert health["counter_repeats"] == 1
    # a rejected CRC does not advance the counter history: the frame after it is 2 ahead
    assert health["counter_jumps"] == 2
    assert data.bus["unknown_id_frames"] == 1 and data.bus["rx_frames"] == 42


def test_report_files_and_truncated_log(session: tuple[Path, dict], tmp_path: Path) -> None:
    path, _ = session
    md = write_report(path, tmp_path / "full", csv_dir=tmp_path / "csv")
    text = md.read_text()
    for name in ("torque.png", "motor_command.png", "rotor_velocity.png",
                 "lateness_histogram.png", "bode_magnitude.png"):
        assert f"]({name})" in text
        assert (tmp_path / "full" / name).read_bytes()[:4] == b"\x89PNG"
    assert "| step_1nm | overshoot_nm |" in text and "Truncated" not in text
    small = tmp_path / "small.mcap"          # one manoeuvre: fewer plots to draw
    _write_session(small, plan=[("step_1nm", 0.5)])
    data = small.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    text = write_report(cut, tmp_path / "cut").read_text()
    log = read_log(cut)
    assert "**Truncated log.**" in text
    assert f"recovered {log.recovery.messages} messages" in text
    # CSV: every topic, values as logged
    with open(tmp_path / "csv" / "eps_cycle.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    cycles = read_log(path).table("/eps/cycle")
    assert len(rows) == len(cycles)
    assert [float(r["torque_nm"]) for r in rows[:2000]] == cycles["torque_nm"][:2000].tolist()
    assert int(rows[7]["log_time_ns"]) == cycles.log_time_ns[7]
    assert (tmp_path / "csv" / "eps_event.csv").exists()


def test_scenario_option_and_metadata_detection(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    series = _write_session(path, events=False, metadata_extra={"manoeuvres": json.dumps(
        [{"name": "sine_3hz", "t_start_s": 1.5}])})
    data = analyse(read_log(path))
    assert [(s.name, s.t_start_s, s.source) for s in data.segments] == [
        ("sine_3hz", 1.5, "metadata")]
    data = analyse(read_log(path), scenario="step_1nm", t_start_s=0.5)
    assert [s.name for s in data.segments] == ["step_1nm"]
    direct = evaluate("step_1nm", *series["step_1nm"])
    assert [f.value for f in data.figures] == pytest.approx([f.value for f in direct],
                                                            rel=1e-12)
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "report", str(path),
                          "--scenario", "no_such", "--out", str(tmp_path / "r")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert "unknown manoeuvre 'no_such'" in out.stderr.strip().splitlines()[-1]


def _hil_log(path: Path, state: int = 1, drops: dict[str, str] | None = None) -> None:
    """Frames and events as ``eps-rt hil`` logs them: the reference it sent (/can/tx), the
    ECU's torque and the service's status (/can/rx, its State ``state``: 1 ACTIVE), and the
    manoeuvre_start event; ``drops``: the writer's closing drop counts (its metadata record,
    as `eps_rt.logger` writes it; tests/test_logger.py checks the writer's side)."""
    packer = Packer()
    t, r, y = _segment_series("step_1nm")
    t0_ns = 5 * 10**9
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="", controller_sha256="",
                                                  extra={"source": "eps-rt hil"}))
        if drops is not None:
            log.add_metadata(DROPS_METADATA_NAME, drops)
        log.write("/eps/event", t0_ns, {"t": 0.0, "cycle": -1, "kind": "manoeuvre_start",
                                        "detail": "step_1nm"})
        for k in range(t.size):
            t_ns = t0_ns + k * 10**6
            fid, data = packer.pack_data("EPS_TorqueReference", {
                "SteeringTorqueReference": float(r[k]), "ReferenceValid": 1})
            log.write("/can/tx", t_ns, frame_record(t_ns * 1e-9, fid, data))
            fid, data = packer.pack_data("EPS_TorqueSensor", {
                "TorsionBarTorque": round(float(y[k]), 3), "TorqueSensorStatus": 0})
            log.write("/can/rx", t_ns + 400_000, frame_record(t_ns * 1e-9, fid, data))
            if k % 10 == 0:
                fid, data = packer.pack_data("EPS_ControllerStatus", {
                    "State": state, "FaultCode": 0, "LoopOverruns": 0})
                log.write("/can/rx", t_ns + 500_000, frame_record(t_ns * 1e-9, fid, data))


def test_hil_log_figures_equal_the_hil_evaluation(tmp_path: Path) -> None:
    from eps_rt.hileval import evaluate_log

    path = tmp_path / "hil.mcap"
    _hil_log(path)
    data = analyse(read_log(path))
    assert data.kind == "hil" and [s.name for s in data.segments] == ["step_1nm"]
    direct, _ = evaluate_log(path)
    assert [(f.name, f.value) for f in data.figures] == [(f.name, f.value) for f in direct]
    assert data.e2e["EPS_TorqueSensor"]["rejected"] == 0
    assert data.states[0][2] == "ACTIVE"
    text = write_report(path, tmp_path / "out").read_text()
    assert "| step_1nm | rise_time_s |" in text and "No per-cycle timing" in text


def test_e2e_counts_use_the_logged_frame_format(tmp_path: Path) -> None:
    """A session with a CAN FD DBC (attached to the log, as the service does): its FD frames
    count as the service's parser counted them, valid, and the one classic frame of the same
    message is a format error; each frame is judged in the format it was logged in (the
    report took every frame for classic: 20 format errors)."""
    from eps_rt.codec import load_dbc
    from eps_rt.resources import dbc_path

    cycle_def = 'BA_DEF_DEF_  "GenMsgCycleTime" 0;'
    formats = ",".join(['"StandardCAN"', '"ExtendedCAN"', *['"reserved"'] * 12,
                        '"StandardCAN_FD"', '"ExtendedCAN_FD"'])
    text = dbc_path().read_text().replace(cycle_def, f'{cycle_def}\nBA_DEF_ BO_  "VFrameFormat" '
                                          f'ENUM  {formats};\nBA_DEF_DEF_  "VFrameFormat" '
                                          f'"StandardCAN_FD";')
    dbc = tmp_path / "fd.dbc"
    dbc.write_text(text)
    packer = Packer(load_dbc(dbc))
    assert load_dbc(dbc).get_message_by_name("EPS_TorqueSensor").is_fd
    path = tmp_path / "fd.mcap"
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="", controller_sha256=""))
        log.add_attachment("eps.dbc", "text/plain", text.encode())
        for k in range(20):
            fid, data = packer.pack_data("EPS_TorqueSensor", {"TorsionBarTorque": 0.1 * k,
                                                              "TorqueSensorStatus": 0})
            log.write("/can/rx", 10**9 + k * 10**6,
                      frame_record(k * 1e-3, fid, data, fd=k != 7))
    health = analyse(read_log(path)).e2e["EPS_TorqueSensor"]
    # the refused frame leaves a gap in the counters: the next one is a jump (max jump 1)
    assert (health["frames"], health["format_errors"], health["counter_jumps"],
            health["valid"]) == (20, 1, 1, 18)
    # and report.md says why the frame was rejected: a column for every cause
    table = [line for line in write_report(path, tmp_path / "r").read_text().splitlines()
             if line.startswith("| message |") or line.startswith("| EPS_TorqueSensor |")]
    row = dict(zip(table[0].split("|"), table[1].split("|"), strict=True))
    assert {k.strip(): v.strip() for k, v in row.items() if k.strip()} == {
        "message": "EPS_TorqueSensor", "frames": "20", "valid": "18", "rejected": "2",
        "crc_errors": "0", "counter_repeats": "0", "counter_jumps": "1", "lost_frames": "1",
        "dlc_errors": "0", "range_errors": "0", "format_errors": "1", "remote_frames": "0"}


def test_a_converted_bus_recording_gets_its_e2e_report(tmp_path: Path) -> None:
    """`eps-rt convert` says its logs open in `eps-rt report`; a log of frames only (no
    /eps/cycle, not a HIL log) was "error: no /eps/cycle messages in the log"."""
    import can

    from eps_rt.convert import convert_log

    packer = Packer()
    source = tmp_path / "bench.asc"
    with can.Logger(str(source)) as recorder:
        for k in range(300):
            msg = packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.5,
                                                   "TorqueSensorStatus": 0})
            msg.timestamp = 100.0 + k * 1e-3
            if k == 50:
                msg.data[-1] ^= 0xFF                       # one CRC error
            if k not in (200, 201):                        # two frames lost on the bus
                recorder(msg)
    converted = tmp_path / "bench.mcap"
    convert_log(source, converted)
    report = write_report(converted, tmp_path / "rep")
    data = analyse(read_log(converted))
    assert data.kind == "frames" and not data.figures and not data.timing
    health = data.e2e["EPS_TorqueSensor"]
    assert health["frames"] == 298 and health["crc_errors"] == 1
    # the frame after the bad CRC and the one after the gap arrive with a jumped counter
    assert health["counter_jumps"] == 2 and health["rejected"] == 3
    text = report.read_text()
    assert "| EPS_TorqueSensor | 298 | 295 | 3 | 1 |" in text
    assert "bus frames only" in text and "No manoeuvres found" not in text


def test_records_missing_in_a_manoeuvre_are_said(session: tuple[Path, dict],
                                                 tmp_path: Path) -> None:
    """A log with dropped cycle records was evaluated over the hole without a word; the
    report now says how many records are missing, and the manoeuvre they are missing from
    is incomplete: its figures are shown, not judged (the peak may be in the hole)."""
    assert not [n for n in analyse(read_log(session[0])).notes if "missing" in n]
    path = tmp_path / "holes.mcap"
    _write_session(path, missing=range(2000, 2150))       # 2.0-2.149 s: within sine_3hz
    data = analyse(read_log(path))
    assert data.notes == ["150 cycle records missing in 1 gaps (dropped by the logger, "
                          "first after t = 1.999 s)"]
    why = "150 cycle records dropped by the logger in its window"
    assert [(name, text) for name, text, _ in data.incomplete] == [("sine_3hz", why)]
    assert "sine_3hz" not in {f.manoeuvre for f in data.figures}
    assert {f.manoeuvre for f in data.figures} == {"step_1nm", "frequency_response",
                                                   "rack_force_500n"}
    text = write_report(path, tmp_path / "rep").read_text()
    assert f"- **sine_3hz** incomplete, not judged: {why}; over the records logged: " in text
    assert "| sine_3hz | 1.500 | 3.501 | event | yes; 150 cycle records dropped |" in text
    from test_replay import _rewrite_cycles

    forged = tmp_path / "forged.mcap"        # a null cycle number is no 2**63 missing records
    _rewrite_cycles(session[0], forged, lambda k, r: {**r, "cycle": None} if k == 5 else r)
    assert [n for n in analyse(read_log(forged)).notes if "missing" in n] == [
        "some /eps/cycle records have no cycle number: missing records not counted"]


def test_the_bode_data_has_every_window_the_figures_have_at_500_hz(tmp_path: Path) -> None:
    """At 500 Hz the frequency response's grid ends at the sample nearest to its duration,
    before its last window's end; evaluation counts that window as complete (the record
    reaches its last sample), the report's Bode data dropped it (the 40 Hz point)."""
    m = get_manoeuvre("frequency_response")
    dt_s = 2e-3
    t = m.time_grid(dt_s)
    r = m.reference_nm(t)
    a = math.exp(-2 * math.pi * 25.0 * dt_s)
    y = np.zeros_like(r)
    for k in range(1, r.size):
        y[k] = a * y[k - 1] + (1 - a) * r[k - 1]
    assert t[-1] < m.segments()[-1][3]           # the grid stops short of the last window
    path = tmp_path / "fr500.mcap"
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="test",
                                                  controller_sha256="0" * 64))
        log.write("/eps/event", 10**9, {"t": 0.0, "cycle": 0, "kind": "manoeuvre_start",
                                       "detail": "frequency_response"})
        for k in range(t.size):
            log.write("/eps/cycle", 10**9 + k * 2 * 10**6, {
                "cycle": k, "t": float(t[k]), "torque_ref_nm": float(r[k]),
                "torque_nm": float(y[k]), "rotor_velocity_radps": 0.0,
                "motor_torque_cmd_nm": 0.0, "state": "ACTIVE", "faults": 0})
    data = analyse(read_log(path))
    f_hz, _, _ = data.frequency_response
    assert f_hz.tolist() == [f for f, _, _, _ in m.segments()]
    _, ratio, _ = amplitude_ratios(t, r, y, [(f, t1, t2) for f, _, t1, t2 in m.segments()])
    assert np.allclose(data.frequency_response[1], ratio, rtol=1e-12)


def test_a_run_with_a_manoeuvre_reference_is_evaluated_as_that_manoeuvre(tmp_path: Path
                                                                        ) -> None:
    """`eps-rt run --reference step_1nm --log run.mcap` writes no manoeuvre event; its report
    said "No manoeuvres found". The logged config names the manoeuvre, which the service
    plays from its first ACTIVE cycle on."""
    from test_replay import _service_session

    path = _service_session(tmp_path, reference="step_1nm")
    log = read_log(path)
    data = analyse(log)
    cycles = log.table("/eps/cycle")
    first_active = int(np.flatnonzero(cycles["state"] == "ACTIVE")[0])
    t0 = float(cycles["t"][first_active])
    assert [(s.name, s.t_start_s, s.source) for s in data.segments] == [
        ("step_1nm", t0, "config service.reference")]
    t, r, y = segment_series(cycles, data.segments[0])
    assert r[0] == 0.0 and r.max() == 1.0                   # the step is in the segment
    expected = evaluate("step_1nm", t, r, y)
    assert [(f.name, f.value) for f in data.figures] == [(f.name, f.value) for f in expected]


def test_a_manoeuvre_cut_short_is_incomplete_not_a_pass(tmp_path: Path) -> None:
    """The session stops (Ctrl-C) 2 s into the 3 s sine_1hz: no manoeuvre_end event, the log
    ends at 3.5 s. Its figure over those 2 s was reported as a pass; it is now neither pass
    nor fail: the manoeuvre is incomplete, by 1 s, and its figure is shown as not judged."""
    path = tmp_path / "cut.mcap"
    series = _write_session(path, plan=[("step_1nm", 0.5), ("sine_1hz", 1.5)], until_s=3.5)
    data = analyse(read_log(path))
    step, sine = data.segments
    assert step.complete and (step.missing_s, step.incomplete) == (0.0, "")
    assert not sine.complete and sine.missing_s == pytest.approx(1.0, abs=1e-9)
    why = ("the log ends 1.000 s before the manoeuvre's end (2.000 of 3 s logged, no "
           "manoeuvre_end event)")
    assert sine.incomplete == why
    assert {f.manoeuvre for f in data.figures} == {"step_1nm"}       # the judged ones
    t, r, y = series["sine_1hz"]
    ran = t <= 2.0 + 1e-9
    (partial,) = evaluate("sine_1hz", t[ran], r[ran], y[ran])
    ((name, text, (figure,)),) = data.incomplete
    assert (name, text) == ("sine_1hz", why)
    assert figure.value == pytest.approx(partial.value, rel=1e-12)
    md = write_report(path, tmp_path / "rep").read_text()
    assert "| sine_1hz | sine_max_deviation_nm |" not in md
    assert (f"- **sine_1hz** incomplete, not judged: {why}; over the part that ran: "
            f"sine_max_deviation_nm {partial.value:.3f} Nm") in md
    assert "| sine_1hz | 1.500 | 3.500 | event | no, 1.000 s missing |" in md
    # a segment without an end event reaches half a sample past the manoeuvre: 1.1005 s
    assert "| step_1nm | 0.500 | 1.101 | event | yes |" in md


def test_an_early_end_event_leaves_the_manoeuvre_incomplete(tmp_path: Path) -> None:
    """A manoeuvre_end 1 s into the 3 s sine_1hz (a supervisor that stopped it): the
    segment ends there and is incomplete by 2 s; the same log without the end event runs on
    to the manoeuvre's end and is complete."""
    from eps_rt.synthlog import pi_artifact_bytes, write_lockstep_log

    m = get_manoeuvre("sine_1hz")

    def reference(t_s: float) -> float:
        return float(m.reference_nm(t_s - 0.2)) if t_s >= 0.2 else 0.0

    start = [(0.2, "manoeuvre_start", "sine_1hz")]
    early, full = tmp_path / "early.mcap", tmp_path / "full.mcap"
    write_lockstep_log(early, pi_artifact_bytes(), reference, 3300,
                       events=[*start, (1.2, "manoeuvre_end", "sine_1hz")])
    write_lockstep_log(full, pi_artifact_bytes(), reference, 3300, events=start)
    (segment,) = analyse(read_log(early)).segments
    assert (segment.t_start_s, segment.t_end_s) == pytest.approx((0.2, 1.2), abs=1e-12)
    assert segment.missing_s == pytest.approx(2.0, abs=1e-9)
    assert segment.incomplete == ("its end event came 2.000 s before the manoeuvre's end "
                                  "(1.000 of 3 s run)")
    data = analyse(read_log(full))
    assert data.segments[0].complete and not data.incomplete
    assert [f.name for f in data.figures] == ["sine_max_deviation_nm"]


def test_a_service_never_active_says_the_manoeuvre_never_played(tmp_path: Path) -> None:
    """`eps-rt run --reference step_1nm` with no ECU on the bus: the service stays INIT, so
    it never plays the step. The report said "t_s must be a 1-D array of >= 2 samples, got
    shape (0,)" and listed step_1nm from 0.000 s; it now says why, and lists no segment."""
    from test_replay import _service_session

    path = _service_session(tmp_path, reference="step_1nm", silent_from=0)
    log = read_log(path)
    assert set(log.table("/eps/cycle")["state"].tolist()) == {"INIT"}
    data = analyse(log)
    why = ("the service was never ACTIVE in this log (state INIT throughout), so the "
           "manoeuvre never played")
    assert data.segments == [] and data.figures == [] and data.series == {}
    assert data.not_evaluated == [("step_1nm", why)]
    md = write_report(path, tmp_path / "rep").read_text()
    assert f"- **step_1nm** not evaluated: {why}" in md
    assert "| step_1nm |" not in md and "No manoeuvres found" not in md
    data = analyse(log, scenario="sine_1hz")          # asked for, from the first ACTIVE cycle
    assert data.not_evaluated == [("sine_1hz", why + " (--t-start evaluates it from a time "
                                               "you give)")]
    data = analyse(log, scenario="step_1nm", t_start_s=0.1)   # from a given start: its rows
    assert [(s.name, s.t_start_s) for s in data.segments] == [("step_1nm", 0.1)]
    assert data.not_evaluated == [("step_1nm", "0 cycles in it with both a reference and a "
                                               "measured torque logged; it needs 2 or more")]


def _report_check(capsys: pytest.CaptureFixture, log: Path, out: Path, *extra: str
                  ) -> tuple[int, list[str]]:
    """``eps-rt report LOG --out OUT [extra]`` in this process: exit status, stdout lines."""
    from eps_rt.cli import main

    status = main(["report", str(log), "--out", str(out), *extra])
    return status, capsys.readouterr().out.splitlines()


def test_check_passes_a_log_that_meets_every_judged_target(session: tuple[Path, dict],
                                                           tmp_path: Path, capsys) -> None:
    """The 25 Hz low-pass session meets Table 2 (rise 2 ms + ln 10 / (2 pi 25 Hz) = 17 ms,
    3 Hz deviation about 0.16 Nm, band where 1 / |1 + j f / 25 Hz| = 0.8: 18.75 Hz); its
    disturbance manoeuvre has no target. A CI gate gets 0 and the line; without --check the
    report is unchanged: exit 0, only the path."""
    from eps_rt.evaluation import TABLE2

    targets = [q for q in TABLE2 if q.manoeuvre in {name for name, _ in PLAN}]
    assert len(targets) == 5                 # step 3, sine_3hz 1, frequency_response 1
    status, out = _report_check(capsys, session[0], tmp_path / "r", "--check")
    assert status == 0
    assert out == [str(tmp_path / "r" / "report.md"),
                   "check: pass, all 5 judged Table 2 targets met (step_1nm, sine_3hz, "
                   "frequency_response); not judged: rack_force_500n (no Table 2 target)"]
    status, out = _report_check(capsys, session[0], tmp_path / "plain")
    assert (status, out) == (0, [str(tmp_path / "plain" / "report.md")])


def test_check_fails_a_known_miss_with_status_3(tmp_path: Path) -> None:
    """A loop as slow as a 2 Hz first-order low-pass (2 ms delay) misses the step's rise
    time, 2 ms + ln 10 / (2 pi 2 Hz) = 0.185 s against 0.1, and settling time, 2 ms +
    ln 20 / (2 pi 2 Hz) = 0.240 s against 0.2, and has no overshoot. Through the console
    command: exit 3 with --check (1 stays the error of an unreadable log), 0 without."""
    import re

    path = tmp_path / "slow.mcap"
    _write_session(path, plan=[("step_1nm", 0.5)], cutoff_hz=2.0)
    command = [sys.executable, "-m", "eps_rt.cli", "report"]
    out = subprocess.run([*command, str(path), "--out", str(tmp_path / "r"), "--check"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 3, out.stderr
    line = out.stdout.splitlines()[-1]
    found = re.fullmatch(r"check: MISS, 2 of 3 judged Table 2 targets missed: "
                         r"step_1nm rise_time_s (\S+) s \(target <= 0\.100\), "
                         r"step_1nm settling_time_s (\S+) s \(target <= 0\.200\)", line)
    assert found, line
    rise_s = 2e-3 + math.log(10) / (2 * math.pi * 2.0)
    settle_s = 2e-3 + math.log(20) / (2 * math.pi * 2.0)
    assert float(found[1]) == pytest.approx(rise_s, abs=2e-3)       # one sample of 1 ms
    assert float(found[2]) == pytest.approx(settle_s, abs=2e-3)
    plain = subprocess.run([*command, str(path), "--out", str(tmp_path / "plain")],
                           capture_output=True, text=True, timeout=120)
    assert plain.returncode == 0 and "check:" not in plain.stdout
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not a log")
    bad = subprocess.run([*command, str(broken), "--out", str(tmp_path / "b"), "--check"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and bad.stderr.splitlines()[-1].startswith("error: ")


def test_check_of_a_manoeuvre_cut_short_is_incomplete(tmp_path: Path, capsys) -> None:
    """A manoeuvre cut short (the session stops 2 s into the 3 s sine_1hz) is not judged, and
    the gate does not pass the log: exit 5 (incomplete), as for a manoeuvre with dropped
    records, whether it is alone in the log or beside a complete step that meets its targets
    (a gate would otherwise pass a session that never ran its sine to the end); not 4, since
    the log's manoeuvres are known, and not 3, since nothing was missed."""
    cut = ("sine_1hz (incomplete: the log ends 1.000 s before the manoeuvre's end (2.000 of "
           "3 s logged, no manoeuvre_end event))")
    path = tmp_path / "cut.mcap"
    _write_session(path, plan=[("sine_1hz", 1.5)], until_s=3.5)
    status, out = _report_check(capsys, path, tmp_path / "r", "--check")
    assert (status, out[1:]) == (5, ["check: INCOMPLETE, 1 manoeuvre with Table 2 targets not "
                                     f"judged: {cut}; no other Table 2 target judged"])
    both = tmp_path / "both.mcap"
    _write_session(both, plan=[("step_1nm", 0.5), ("sine_1hz", 1.5)], until_s=3.5)
    status, out = _report_check(capsys, both, tmp_path / "r2", "--check")
    assert (status, out[1:]) == (5, ["check: INCOMPLETE, 1 manoeuvre with Table 2 targets not "
                                     f"judged: {cut}; all 3 judged Table 2 targets met "
                                     "(step_1nm)"])


def test_check_help_gives_a_cut_short_manoeuvre_the_status_it_gets() -> None:
    """--check's help lists a manoeuvre cut short under the status the gate gives it (5, as
    above), not under 4, where it stood after 5 had come to mean cut short too."""
    help_text = " ".join(subprocess.run(
        [sys.executable, "-m", "eps_rt.cli", "report", "--help"], capture_output=True,
        text=True, timeout=60, check=True).stdout.split())
    option = help_text.split("--check gate on the requirements")[1]
    five = option.split("else 5")[1].split("else 4")[0]
    four = option.split("else 4")[1].split(", 0 when")[0]
    assert "cut short" in five and "dropped in its window" in five
    assert "cut short" not in four
    assert "truncated" in five      # a truncated log is 5 (c8dcdc0), not "0 when every met"


def test_check_of_a_truncated_log_is_incomplete(tmp_path: Path, capsys) -> None:
    """A log whose writer did not finish (no summary, no footer; here cut where its summary
    began, so every chunk is still there) may have held more manoeuvres than it shows: the
    gate says
    INCOMPLETE (5), not pass, although the step in it meets every target; a judged miss in
    such a log is still a miss (3), with the truncation said at the line's end."""
    import re
    import struct

    good, slow = tmp_path / "good.mcap", tmp_path / "slow.mcap"
    _write_session(good, plan=[("step_1nm", 0.5)])
    _write_session(slow, plan=[("step_1nm", 0.5)], cutoff_hz=2.0)     # too slow: misses
    status, out = _report_check(capsys, good, tmp_path / "g", "--check")
    assert (status, out[1:]) == (0, ["check: pass, all 3 judged Table 2 targets met "
                                     "(step_1nm)"])
    for path in (good, slow):
        cut = path.with_name(f"cut_{path.name}")
        raw = path.read_bytes()
        # the footer record (opcode, length, summary_start, ...) before the closing magic
        (summary_start,) = struct.unpack_from("<Q", raw, len(raw) - 8 - 29 + 9)
        cut.write_bytes(raw[:summary_start])
        status, out = _report_check(capsys, cut, tmp_path / f"r_{path.stem}", "--check")
        found = re.fullmatch(r"check: (INCOMPLETE|MISS), (.*)the log is truncated \(no footer: "
                             r"its writer did not finish; (\d+\.\d{3}) s recovered\), so the "
                             r"session may have run more than it shows(.*)", out[1])
        assert found, out[1]
        recovered_s = float(found.group(3))
        assert 1.0 < recovered_s < 1.2          # the whole step: 0.5 s before it, 0.6 s of it
        if path is good:
            assert status == 5 and found.group(1) == "INCOMPLETE" and found.group(2) == ""
            assert found.group(4) == "; all 3 judged Table 2 targets met (step_1nm)"
        else:
            assert status == 3 and found.group(1) == "MISS" and found.group(4) == ""
            # a 2 Hz first-order lag: rise tau ln 9 = 0.175 s and 5 % settling tau ln 20 =
            # 0.238 s (tau = 79.6 ms) both miss, its overshoot (none) does not
            assert found.group(2).startswith("2 of 3 judged Table 2 targets missed: step_1nm "
                                             "rise_time_s ")
            assert "step_1nm settling_time_s 0.2" in found.group(2)


def test_check_of_a_log_of_bus_frames_only_judges_nothing(tmp_path: Path, capsys) -> None:
    """A candump converted to MCAP has frames, no requirement figures: --check says so (4),
    and a truncated copy of it is no different (there is nothing it could have judged)."""
    import struct

    from eps_rt.convert import convert_log

    dump, log = tmp_path / "bus.log", tmp_path / "bus.mcap"
    dump.write_text("".join(f"({1 + k * 0.001:.6f}) vcan0 0A0#0011223{k % 10}\n"
                            for k in range(200)))
    convert_log(dump, log)
    raw = log.read_bytes()
    (summary_start,) = struct.unpack_from("<Q", raw, len(raw) - 8 - 29 + 9)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[:summary_start])
    for path in (log, cut):
        status, out = _report_check(capsys, path, tmp_path / f"r_{path.stem}", "--check")
        assert (status, out[1:]) == (4, ["check: nothing judged: no complete manoeuvre with a "
                                         "Table 2 target: a log of bus frames only has no "
                                         "requirement figures"])


def test_check_of_a_truncated_hil_log_cut_before_its_run_is_incomplete(
        tmp_path: Path, capsys) -> None:
    """An eps-rt hil log cut before its first event (the probe's frames from the ECU only,
    received; the writer killed with the runner) lost the run it was made for: the gate
    says INCOMPLETE (5), as for every other truncated log of a session, not "a log of bus
    frames only" (4, a converted recording's verdict). The whole log, the runner stopped
    in its probe, judges nothing (4) and says it holds no run."""
    import struct

    packer = Packer()
    log = tmp_path / "probe.mcap"
    with LogWriter(log) as writer:
        writer.add_metadata("eps_rt", build_metadata(
            {}, controller_name="", controller_sha256="",
            extra={"source": "eps-rt hil", "hil.manoeuvre": "step_1nm"}))
        for k in range(500):                    # 0.5 s of probe: torque and status frames
            t_ns = 5 * 10**9 + k * 10**6
            fid, data = packer.pack_data("EPS_TorqueSensor", {
                "TorsionBarTorque": 0.0, "TorqueSensorStatus": 0})
            writer.write("/can/rx", t_ns, frame_record(t_ns * 1e-9, fid, data))
            if k % 10 == 0:
                fid, data = packer.pack_data("EPS_ControllerStatus", {
                    "State": 1, "FaultCode": 0, "LoopOverruns": 0})
                writer.write("/can/rx", t_ns + 100_000, frame_record(t_ns * 1e-9, fid, data))
    raw = log.read_bytes()
    (summary_start,) = struct.unpack_from("<Q", raw, len(raw) - 8 - 29 + 9)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[:summary_start])
    status, out = _report_check(capsys, log, tmp_path / "w", "--check")
    assert (status, out[1:]) == (4, ["check: nothing judged: no complete manoeuvre with a "
                                     "Table 2 target: an eps-rt hil log with no run of a "
                                     "manoeuvre in it (no manoeuvre_start or settle_start "
                                     "event)"])
    status, out = _report_check(capsys, cut, tmp_path / "c", "--check")
    assert status == 5, out
    assert out[1].startswith("check: INCOMPLETE, the log is truncated (no footer: its writer "
                             "did not finish; 0.499 s recovered)"), out[1]
    assert out[1].endswith("; no Table 2 target judged")


def test_check_of_a_hil_log_whose_writer_dropped_records_is_an_invalid_run(
        tmp_path: Path, capsys) -> None:
    """A HIL log has frames, no per-cycle log_drops field: the writer's closing count is
    what shows that its logger dropped records (frames anywhere, the peak among them). The
    run is then invalid as `eps-rt hil` calls it (4), although its frames alone pass; a count
    of 0 leaves the verdict 0, and a count that is no integer is a one-line error (1)."""
    zero = dict.fromkeys(("cycles", "frames", "events", "floats"), "0")
    lost, clean, bad = tmp_path / "lost.mcap", tmp_path / "clean.mcap", tmp_path / "bad.mcap"
    _hil_log(lost, drops={**zero, "frames": "37", "events": "2"})
    _hil_log(clean, drops=zero)
    _hil_log(bad, drops={**zero, "frames": "many"})
    status, out = _report_check(capsys, lost, tmp_path / "l", "--check")
    assert status == 4
    assert out[1] == ("check: nothing judged: no complete manoeuvre with a Table 2 target: "
                      "step_1nm (invalid run: 39 log records dropped (the log writer fell "
                      "behind): the figures come from an incomplete log)")
    status, out = _report_check(capsys, clean, tmp_path / "c", "--check")
    assert (status, out[1:]) == (0, ["check: pass, all 3 judged Table 2 targets met "
                                     "(step_1nm)"])
    from eps_rt.cli import main

    assert main(["report", str(bad), "--out", str(tmp_path / "b"), "--check"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]       # after the progress lines: one error line
    assert last.startswith("error: ") and "'eps_rt.log_drops' holds a count that is not an " \
        "integer" in last


def test_check_of_a_hil_log_judges_as_hil_does(tmp_path: Path, capsys) -> None:
    """A HIL log is judged like `eps-rt hil` judges it: a valid run by its figures (0), a run
    whose service was never ACTIVE (State INIT in every status frame) not at all (4), although
    the torque frames alone would pass."""
    good, idle = tmp_path / "good.mcap", tmp_path / "idle.mcap"
    _hil_log(good)
    _hil_log(idle, state=0)
    status, out = _report_check(capsys, good, tmp_path / "g", "--check")
    assert (status, out[1:]) == (0, ["check: pass, all 3 judged Table 2 targets met "
                                     "(step_1nm)"])
    status, out = _report_check(capsys, idle, tmp_path / "i", "--check")
    assert status == 4
    assert out[1].startswith("check: nothing judged: no complete manoeuvre with a Table 2 "
                             "target: step_1nm (invalid run: service not running at t = ")
    assert out[1].endswith(" s (State INIT))")


def test_a_log_without_any_message_says_so_not_which_topic_it_lacks(
        session: tuple[Path, dict], tmp_path: Path, capsys) -> None:
    """A log whose writer was killed before it closed a chunk, and a complete but empty one
    (an eps-rt hil run that never started): report and replay said 'no /eps/cycle messages
    in the log (topics: none)', a service topic a HIL or converted log never has, and
    replay added '--to-bus plays its frames' to a log without a frame. Now each says the
    log holds no message and why."""
    from mcap.reader import make_reader

    from eps_rt.cli import main

    path, _ = session
    with path.open("rb") as f:
        first_chunk = min(c.chunk_start_offset
                          for c in make_reader(f).get_summary().chunk_indexes)
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(path.read_bytes()[:first_chunk + 100])      # inside the first chunk
    empty = tmp_path / "empty.mcap"
    with LogWriter(empty) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="", controller_sha256="",
                                                  extra={"source": "eps-rt hil"}))
    for log_path, why in ((cut, "no messages in it: truncated (no footer): recovered 0 "
                                "messages in 0 complete chunks"),
                          (empty, "no messages in it: the file is complete but empty "
                                  "(written by eps-rt hil)")):
        for command in (["report", str(log_path), "--out", str(tmp_path / "r"), "--check"],
                        ["replay", str(log_path)]):
            assert main(command) == 1
            line = capsys.readouterr().err.strip().splitlines()[-1]
            assert line.startswith(f"error: {log_path}: {why}"), (command, line)


def test_t_start_with_a_hil_log_is_refused_not_ignored(tmp_path: Path) -> None:
    """--scenario with --t-start on an eps-rt hil log: the manoeuvre was taken from its
    manoeuvre_start event and --t-start dropped without a word (the same figures for any
    --t-start), where a service log's manoeuvre starts there."""
    from eps_rt.errors import ConfigError

    path = tmp_path / "hil.mcap"
    _hil_log(path)
    log = read_log(path)
    assert analyse(log, scenario="step_1nm").kind == "hil"
    with pytest.raises(ConfigError, match=r"--t-start is for a service log's cycles; an "
                                          r"eps-rt hil log's manoeuvres start at their own "
                                          r"manoeuvre_start events"):
        analyse(log, scenario="step_1nm", t_start_s=1.0)


def test_csv_export_says_how_far_it_is_and_writes_the_same_rows_in_batches(
        session: tuple[Path, dict], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """An hour of frames is minutes of CSV: progress names topic and rows, and the batches
    write exactly what one pass does."""
    import eps_rt.export as export

    path, _ = session
    log = read_log(path)
    whole = export.export_csv(log, tmp_path / "whole")
    monkeypatch.setattr(export, "CSV_BATCH_ROWS", 1000)
    lines: list[str] = []
    batched = export.export_csv(log, tmp_path / "batched", progress=lines.append, every_s=0.0)
    assert [p.read_bytes() for p in batched] == [p.read_bytes() for p in whole]
    n = len(log.table("/eps/cycle"))
    assert n > 2000
    cycle = [line for line in lines if line.startswith("CSV /eps/cycle: ")]
    assert cycle[0] == f"CSV /eps/cycle: 1000 of {n} rows"
    assert cycle[-1] == f"CSV /eps/cycle: {n} of {n} rows"
    assert len(cycle) == -(-n // 1000)
    quiet: list[str] = []             # within every_s of the start: no line
    export.export_csv(log, tmp_path / "quiet", progress=quiet.append, every_s=3600.0)
    assert quiet == []


def test_timing_stats_by_hand() -> None:
    """Nulls (NaN) and infinities in a timing column are left out, not made the figures."""
    from eps_rt.report import timing_stats

    stats = timing_stats("lateness_us", np.array([1.0, np.nan, 3.0, np.inf, 2.0]))
    assert (stats.n, stats.p50_us, stats.max_us, stats.mean_us) == (3, 2.0, 3.0, 2.0)
    assert stats.p99_us == pytest.approx(2.98) and stats.p999_us == pytest.approx(2.998)
    empty = timing_stats("compute_us", np.array([np.nan]))
    assert empty.n == 0 and math.isnan(empty.max_us)


def test_bus_counts_of_a_frames_log(tmp_path: Path) -> None:
    """10 sensor frames, 2 error frames and 1 frame of an ID the DBC lacks on /can/rx, 3
    frames on /can/tx: the bus counts say so, each from its own topic."""
    packer = Packer()
    path = tmp_path / "frames.mcap"
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="", controller_sha256=""))
        t_ns = 10**9
        for k in range(10):
            msg = packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.5,
                                                   "TorqueSensorStatus": 0})
            t_ns += 10**6
            log.write("/can/rx", t_ns, frame_record(t_ns * 1e-9, msg.arbitration_id,
                                                    bytes(msg.data)))
            if k in (3, 6):
                log.write("/can/rx", t_ns + 1, frame_record(t_ns * 1e-9, 0, b"",
                                                            error_frame=True))
            if k < 3:
                log.write("/can/tx", t_ns + 2, frame_record(t_ns * 1e-9, 0x100, b"\0" * 8))
        log.write("/can/rx", t_ns + 3, frame_record(t_ns * 1e-9, 0x7F0, b"\1\2"))
    data = analyse(read_log(path))
    assert data.kind == "frames"
    assert data.bus == {"rx_frames": 13, "error_frames": 2, "unknown_id_frames": 1,
                        "tx_frames": 3}
    assert data.e2e["EPS_TorqueSensor"]["frames"] == 10


def test_state_timeline_and_counters_by_hand(tmp_path: Path) -> None:
    """30 records: INIT, ACTIVE, ACTIVE with fault bit 4 latched, SAFE_STOP; the loop
    missed 2 deadlines before record 15 (its cycle numbers jump by 3, overruns 0 -> 2);
    rx_rejected 1 in records 3 and 12. Runs of (state, faults) from the first to the last
    record's t; rx_rejected summed (2), overruns and log_drops the last record's."""
    path = tmp_path / "states.mcap"
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="test",
                                                  controller_sha256="0" * 64))
        for k in range(30):
            cycle = k if k < 15 else k + 2
            state = ("INIT" if k < 10 else "ACTIVE" if k < 25 else "SAFE_STOP")
            log.write("/eps/cycle", 10**9 + cycle * 10**6, {
                "cycle": cycle, "t": cycle / 1000, "lateness_us": 1.0, "compute_us": 2.0,
                "torque_ref_nm": 0.0, "torque_nm": 0.0, "rotor_velocity_radps": 0.0,
                "motor_torque_cmd_nm": 0.0, "state": state, "faults": 4 if k >= 20 else 0,
                "rx_rejected": 1 if k in (3, 12) else 0, "overruns": 0 if k < 15 else 2,
                "log_drops": 0})
    data = analyse(read_log(path))
    assert data.states == [(0.0, 0.009, "INIT", 0), (0.010, 0.021, "ACTIVE", 0),
                           (0.022, 0.026, "ACTIVE", 4), (0.027, 0.031, "SAFE_STOP", 4)]
    assert data.counters == {"rx_rejected": 2, "overruns": 2, "log_drops": 0, "cycles": 30}
    assert not data.drops.cycle_records         # the jump is the skipped deadlines
