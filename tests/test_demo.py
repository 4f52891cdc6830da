"""``eps-rt demo``: one lockstep session through every manoeuvre, its log and its report."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eps_rt.demo import SIM_STATE_FIELDS, Timeline, run_demo
from eps_rt.errors import ConfigError, EpsRtError
from eps_rt.evaluation import TABLE2, format_table
from eps_rt.logread import read_log
from eps_rt.manoeuvres import MANOEUVRES
from eps_rt.resources import artifacts_dir

pytestmark = pytest.mark.slow

CONTROLLER = "hinf_modified"


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory):
    if not (artifacts_dir() / f"{CONTROLLER}.json").exists():
        pytest.fail(f"controllers/artifacts/{CONTROLLER}.json is missing (eps-design build)")
    return run_demo(tmp_path_factory.mktemp("demo") / "out", controller=CONTROLLER)


@pytest.fixture(scope="module")
def ideal_demo(tmp_path_factory: pytest.TempPathFactory):
    """The same session with ideal sensors (no noise, 1 mNm steps), as the design sims."""
    return run_demo(tmp_path_factory.mktemp("ideal") / "out", controller=CONTROLLER,
                    ideal_sensors=True)


@pytest.fixture(scope="module")
def log(demo):
    return read_log(demo.log_path)


def test_report_contains_every_manoeuvre(demo) -> None:
    text = demo.report_path.read_text()
    assert demo.report_path.parent == demo.folder
    for name in MANOEUVRES:
        assert f"| {name} |" in text, name
        assert (demo.folder / f"manoeuvre_{name}.png").stat().st_size > 1000, name
    assert {f.manoeuvre for f in demo.figures} == set(MANOEUVRES)
    assert "not evaluated" not in text


def test_log_is_complete_with_sim_state_and_manoeuvre_events(demo, log) -> None:
    cycles = log.table("/eps/cycle")
    sim = log.table("/sim/state")
    assert len(cycles) == demo.session.cycles
    assert len(sim) == demo.session.cycles
    assert set(SIM_STATE_FIELDS) <= set(sim.fields)
    events = log.table("/eps/event")
    kinds = events["kind"].tolist()
    assert kinds.count("manoeuvre_start") == len(MANOEUVRES)
    assert kinds.count("manoeuvre_end") == len(MANOEUVRES)
    assert [d for k, d in zip(kinds, events["detail"].tolist(), strict=True)
            if k == "manoeuvre_start"] == list(MANOEUVRES)
    assert set(cycles["state"].tolist()) == {"ACTIVE"}
    assert int(np.nansum(cycles["rx_rejected"])) == 0
    assert log.info["controller.name"] == CONTROLLER


def test_measured_torque_is_the_true_torque_plus_sensor_noise(log) -> None:
    """Same instant in both topics: the service's sample of cycle k is the plant at t_k."""
    measured = np.asarray(log.table("/eps/cycle")["torque_nm"], dtype=float)
    true = np.asarray(log.table("/sim/state")["torque_nm"], dtype=float)
    error = measured - true
    # EcuConfig defaults: 5 mNm noise (1 sigma), then a 5 mNm quantisation step
    expected_std = math.sqrt(0.005**2 + 0.005**2 / 12)
    assert np.std(error) == pytest.approx(expected_std, rel=0.05)
    assert abs(np.mean(error)) < 0.0005
    # one period later the plant has moved: the error grows (the samples are not shifted)
    shifted = np.std(measured[1:] - true[:-1])
    assert shifted > np.std(error)


def test_simulator_on_can_reproduces_the_design_toolchain(ideal_demo) -> None:
    """The artifact records its own figures on the nonlinear plant (controllers.simulate,
    noise-free); through codec, bus, service and ECU in lockstep, with ideal sensors, they
    must come out the same up to the DBC's 1 mNm quantisation. (With the simulator's 5 mNm
    noise and ADC steps the step's settling time moves from 0.065 to about 0.2 s: friction
    hunting sits just inside the 0.05 Nm band, so that figure is not comparable then.)"""
    recorded = json.loads((artifacts_dir() / f"{CONTROLLER}.json").read_text())
    design = recorded["design"]["requirements"]
    tolerance = {"Nm": 0.03, "s": 0.02, "Hz": 1.0, "1": 0.05}
    compared = 0
    for figure in ideal_demo.figures:
        key = f"{figure.manoeuvre}.{figure.name}"
        if key not in design or design[key]["value"] is None:
            continue
        value = design[key]["value"]
        if math.isinf(value) or math.isinf(figure.value):
            assert math.isinf(value) and math.isinf(figure.value), key
        else:
            assert figure.value == pytest.approx(value, abs=tolerance[figure.unit]), key
        compared += 1
    assert compared >= 9


class Table2MissError(AssertionError):
    """Table 2 missed in exactly the figures recorded in KNOWN_LOCKSTEP_MISSES."""


KNOWN_LOCKSTEP_MISSES = {"step_1nm.settling_time_s", "sine_3hz.sine_max_deviation_nm",
                         "frequency_response.bandwidth_hz"}
"""Measured in this session (hinf_modified, noisy sensors): settling 0.201 s (<= 0.2; 0.065 s
in the noise-free design run), 3 Hz sine 0.670 Nm (<= 0.2), band 12.0 Hz (>= 16)."""


@pytest.mark.xfail(strict=True, raises=Table2MissError,
                   reason="controller miss, measured in lockstep: step settling 0.201 s "
                   "(<= 0.200), 3 Hz sine 0.670 Nm (<= 0.200), band 12.0 Hz (>= 16.0); the "
                   "design record of hinf_modified misses the last two (Coulomb friction)")
def test_lockstep_closed_loop_meets_table2(demo) -> None:
    """Any Table 2 miss other than the three measured ones fails the test outright (before,
    any miss was an XFAIL as soon as the design record listed one, so a simulator that broke
    the step response still showed XFAIL); so does a known one now met (the record is out of
    date: it would have stayed XFAIL while the others missed); exactly the known ones are the
    XFAIL."""
    table = [f for f in demo.figures
             if any(q.manoeuvre == f.manoeuvre and q.figure == f.name for q in TABLE2)]
    assert len(table) == len(TABLE2)
    missed = {f"{f.manoeuvre}.{f.name}" for f in table if not f.passed}
    report = "Table 2 on the simulator:\n" + format_table(table, "plain")
    assert missed <= KNOWN_LOCKSTEP_MISSES, f"new misses {missed - KNOWN_LOCKSTEP_MISSES}\n{report}"
    assert missed == KNOWN_LOCKSTEP_MISSES, (f"now met: {KNOWN_LOCKSTEP_MISSES - missed}: update "
                                             f"KNOWN_LOCKSTEP_MISSES\n{report}")
    raise Table2MissError(report)


def test_timeline_is_continuous_between_manoeuvres() -> None:
    timeline = Timeline(list(MANOEUVRES))
    angle = timeline.sampled("driver_angle_rad", 0.001)
    force = timeline.sampled("rack_force_n", 0.001)
    # within 0.2 s after the 20 deg step the angle is back at 0, with no jump on the way
    assert np.max(np.abs(np.diff(angle))) < math.radians(20.0) / 10 * 1.6
    assert np.max(np.abs(np.diff(force))) <= 500.0    # only the 500 N step itself jumps
    slot = next(s for s in timeline.slots if s.name == "steer_step_20deg")
    after = math.ceil((slot.t_end_s + 0.2) / 0.001)      # the first sample 0.2 s after it
    assert angle[after] == pytest.approx(0.0)


def test_cli_demo_of_one_manoeuvre(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "demo", "--out",
                          str(tmp_path / "d"), "--manoeuvre", "step_1nm"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "step_1nm" in out.stdout and "overshoot_nm" in out.stdout
    assert f"folder: {tmp_path / 'd'}" in out.stdout
    assert (tmp_path / "d" / "report.md").exists()
    assert (tmp_path / "d" / "demo.mcap").exists()


def test_cli_demo_bad_manoeuvre_is_one_line(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "demo", "--out",
                          str(tmp_path / "d"), "--manoeuvre", "loop_the_loop"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert out.stderr.strip().splitlines()[-1].startswith("error: unknown manoeuvre")
    assert "Traceback" not in out.stderr


def test_demo_log_replays_with_zero_difference(demo) -> None:
    """eps-rt replay of the demo's log: the real service's commands, with the real plant
    and sensor noise in the loop, re-executed from the log alone, bit for bit."""
    from eps_rt.replay import reexecute

    result = reexecute(read_log(demo.log_path))
    assert result.exact, result.describe()
    assert result.cycles == demo.session.cycles and result.gap_at_cycle is None


def test_two_identical_lockstep_sessions_log_identical_series(tmp_path: Path) -> None:
    """Lockstep is deterministic: every logged series of two runs is the same bit for bit,
    except the wall-clock measurements of the loop itself (compute_us; lateness_us is 0
    in lockstep)."""
    runs = [run_demo(tmp_path / name, controller=CONTROLLER, manoeuvres=["step_1nm"])
            for name in ("a", "b")]
    logs = [read_log(run.log_path) for run in runs]
    for topic in ("/eps/cycle", "/sim/state"):
        a, b = (log.table(topic) for log in logs)
        assert len(a) == len(b) == runs[0].session.cycles
        for name in a.fields:
            if name == "compute_us":
                continue
            x, y = np.asarray(a[name]), np.asarray(b[name])
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), (topic, name)


def test_demo_folder_that_cannot_be_made_is_a_one_line_error(tmp_path: Path) -> None:
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    with pytest.raises(ConfigError) as caught:
        run_demo(a_file / "demo", manoeuvres=["step_1nm"])
    assert str(caught.value) == f"cannot create demo folder {a_file / 'demo'}: Not a directory"
    assert not (a_file.parent / "demo").exists()


@pytest.mark.parametrize("bad", [{"controller": "nosuch"}, {"model": "nosuch"}])
def test_a_refused_demo_leaves_no_folder(tmp_path: Path, bad: dict) -> None:
    folder = tmp_path / "d3"
    with pytest.raises(EpsRtError):
        run_demo(folder, manoeuvres=["step_1nm"], **bad)
    assert not folder.exists()


def test_logged_frames_carry_the_session_time(tmp_path: Path) -> None:
    """The frames of a demo log (--frames) are stamped with the simulated session's time:
    the sensor frames and the commands exactly one period apart, spanning the session. The
    virtual bus stamped them with the wall clock of the lockstep run (faster than real time,
    irregular), so 'eps-rt replay demo.mcap --to-bus' played a 1 kHz stream in bursts at the
    lockstep's pace instead of the session's timing."""
    run = run_demo(tmp_path / "d", controller=CONTROLLER, manoeuvres=["step_1nm"], frames=True)
    log = read_log(run.log_path, ["/can/rx", "/can/tx"])
    span_s = (run.session.cycles - 1) * 0.001
    for topic, frame_id in (("/can/rx", 0x0A0), ("/can/rx", 0x0A1), ("/can/tx", 0x0A4)):
        table = log.table(topic)
        stamps = np.asarray(table["timestamp"])[np.asarray(table["id"]) == frame_id]
        assert stamps.size == run.session.cycles, (topic, frame_id)
        assert np.allclose(np.diff(stamps), 0.001, rtol=0, atol=1e-6), (topic, frame_id)
        assert stamps[-1] - stamps[0] == pytest.approx(span_s, abs=1e-6)


def test_a_rate_from_the_environment_is_named_when_the_controller_refuses_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The demo takes the service's settings from EPS_RT_CONFIG and EPS_RT_* as eps-rt run
    does, but has no --rate: a bench PC's 500 Hz got 'dt = 0.001 s does not match the loop
    period 0.002 s (500 Hz)', a refusal with no hint where 500 Hz came from."""
    monkeypatch.setenv("EPS_RT_SERVICE_RATE_HZ", "500")
    folder = tmp_path / "d"
    with pytest.raises(EpsRtError) as caught:
        run_demo(folder, controller=CONTROLLER, manoeuvres=["step_1nm"])
    assert str(caught.value).endswith(
        "dt = 0.001 s does not match the loop period 0.002 s (500 Hz); service.rate_hz = 500 "
        "comes from env EPS_RT_SERVICE_RATE_HZ, which the demo takes as eps-rt run does")
    assert not folder.exists()


def test_a_long_manoeuvre_reports_how_far_it_is(tmp_path: Path) -> None:
    """The demo said a manoeuvre's name at its start and nothing until the session ended:
    frequency_response (19.7 s simulated) was 8-20 s of silence with --frames or the
    detailed plant. Now a line every few seconds of wall time (here: at every 64th cycle),
    its time in the manoeuvre rising within it."""
    import re

    lines: list[str] = []
    run_demo(tmp_path / "d", controller=CONTROLLER, manoeuvres=["step_1nm"],
             progress=lines.append, progress_every_s=0.0)
    within = [float(m[1]) for line in lines
              if (m := re.fullmatch(r"  step_1nm: (\d+\.\d) of 0\.6 s", line))]
    assert len(within) >= 5
    assert within == sorted(within) and 0.0 <= within[0] and within[-1] <= 0.6
