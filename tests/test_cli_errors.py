"""Hostile input to every console command: one ``error:`` line and a non-zero exit, no traceback.

Each case runs the real command line (the CLI ``main`` with the argv a user would type, or the
console module in a subprocess where the process's own stderr matters) on a real bad file or
flag, and pins the message's words: which flag, file or key, and what is wrong with it.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from eps_rt.cli import main as eps_rt_main
from eps_rt.rt import fifo_spin_limit_us

PI_ARTIFACT = {
    "format": "eps-rt-controller/1", "name": "qa_pi", "dt": 0.001,
    "inputs": ["torque_ref_nm", "torque_nm", "rotor_velocity_radps"],
    "outputs": ["motor_torque_nm"],
    "A": [[1.0]], "B": [[0.001, -0.001, 0.0]], "C": [[10.0]], "D": [[0.5, -0.5, 0.0]],
    "design": {"method": "test PI"},
}

NEEDS_RT_THROTTLING = pytest.mark.skipif(
    math.isinf(fifo_spin_limit_us(1e-3)),
    reason="real-time throttling is off on this kernel (sched_rt_runtime_us = -1): no bound")


def _error_line(capsys: pytest.CaptureFixture[str]) -> str:
    """The single line the command printed on stderr (asserting it is the only one)."""
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    return lines[0]


def _artifact(tmp_path: Path, file_name: str = "qa_pi.json", **changes: object) -> Path:
    path = tmp_path / file_name
    path.write_text(json.dumps({**PI_ARTIFACT, **changes}))
    return path


@pytest.fixture
def binary_file(tmp_path: Path) -> Path:
    path = tmp_path / "garbage.toml"
    path.write_bytes(b"\xff\xfe\x00\x81 not text")
    return path


def test_run_config_that_is_not_text(capsys, binary_file: Path) -> None:
    assert eps_rt_main(["run", "--config", str(binary_file), "--print-config"]) == 1
    assert _error_line(capsys) == (f"error: config file '{binary_file}': not UTF-8 text, so not "
                                   f"TOML (byte 0: invalid start byte)")


def test_run_reference_file_that_is_not_text(capsys, tmp_path: Path) -> None:
    csv = tmp_path / "reference.csv"
    csv.write_bytes(b"\xff\xfe0,1\n")
    code = eps_rt_main(["run", "--controller", str(_artifact(tmp_path)), "--reference",
                        str(csv), "-i", "virtual", "-c", "qa-ref", "--no-rt"])
    assert code == 1
    assert _error_line(capsys).startswith(f"error: reference file {csv}: not a CSV text file")


def test_run_artifact_nested_too_deeply(capsys, tmp_path: Path) -> None:
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000)
    code = eps_rt_main(["run", "--controller", str(deep), "-i", "virtual", "-c", "qa-deep",
                        "--no-rt"])
    assert code == 1
    assert _error_line(capsys) == f"error: {deep}: not an artifact (JSON nested too deeply)"


@pytest.mark.parametrize("value", ["nan", "-1"])
def test_run_progress_must_be_a_time(capsys, tmp_path: Path, value: str) -> None:
    code = eps_rt_main(["run", "--controller", str(_artifact(tmp_path)), "-i", "virtual", "-c",
                        "qa-progress", "--no-rt", "--duration", "0.05", "--progress", value])
    assert code == 1
    assert _error_line(capsys) == (f"error: --progress {float(value)}: must be >= 0 s "
                                   f"(0: never)")


def test_run_summary_json_that_cannot_be_written_is_refused_before_the_run(
        capsys, tmp_path: Path) -> None:
    args = ["run", "--controller", str(_artifact(tmp_path)), "-i", "virtual", "-c",
            "qa-summary", "--no-rt", "--duration", "0.05"]
    assert eps_rt_main([*args, "--summary-json", str(tmp_path)]) == 1
    assert _error_line(capsys) == f"error: --summary-json {tmp_path}: is a directory"
    missing = tmp_path / "no_such_folder" / "s.json"
    assert eps_rt_main([*args, "--summary-json", str(missing)]) == 1
    assert _error_line(capsys) == (f"error: --summary-json {missing}: folder {missing.parent} "
                                   f"does not exist")


def test_run_says_where_its_summary_is(capsys, tmp_path: Path) -> None:
    # before: the summary's lines named the log but not the --summary-json file
    summary = tmp_path / "run.json"
    assert eps_rt_main(["run", "--controller", str(_artifact(tmp_path)), "-i", "virtual", "-c",
                        "qa-run-summary", "--no-rt", "--duration", "0.05", "--summary-json",
                        str(summary)]) == 0
    assert capsys.readouterr().err.splitlines()[-1] == f"summary: {summary}"
    assert json.loads(summary.read_text())["cycles"] > 0   # missed deadlines are skipped


def test_run_help_says_that_a_duration_of_0_runs_until_stopped(capsys) -> None:
    # before: "stop after S seconds (default: run until stopped)"; --duration 0 is the
    # default (service.duration_s = 0) and runs until SIGINT/SIGTERM, not zero seconds
    with pytest.raises(SystemExit):
        eps_rt_main(["run", "--help"])
    assert ("--duration S stop after S seconds; 0, the default, runs until SIGINT/SIGTERM"
            in " ".join(capsys.readouterr().out.split()))


def test_run_quiet_keeps_the_closing_summary_only(capsys, tmp_path: Path) -> None:
    # --help said "no console messages", but the closing summary is printed all the same
    with pytest.raises(SystemExit):
        eps_rt_main(["run", "--help"])
    assert ("--quiet no start, state and progress lines (the closing summary of cycles, "
            "timing and frames is still printed)") in " ".join(capsys.readouterr().out.split())
    assert eps_rt_main(["run", "--controller", str(_artifact(tmp_path)), "-i", "virtual", "-c",
                        "qa-run-quiet", "--no-rt", "--duration", "0.05", "--quiet"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert not [line for line in err if line.startswith("eps-rt:")]
    assert err[0].startswith("cycles ") and "final state SAFE_STOP (SHUTDOWN)" in err[0]


def test_run_on_socketcan_that_cannot_open_names_interface_and_channel(
        capsys, tmp_path: Path) -> None:
    # no CAN in this kernel (EAFNOSUPPORT), or no such device on a CAN-capable one (ENODEV)
    code = eps_rt_main(["run", "--controller", str(_artifact(tmp_path)), "-i", "socketcan",
                        "-c", "epsqa9", "--no-rt", "--duration", "0.05"])
    assert code == 1
    line = _error_line(capsys)
    assert line.startswith("error: cannot open the CAN bus (interface socketcan, channel "
                           "epsqa9): ")
    if "Address family not supported" in line:
        assert line.endswith("(this kernel has no SocketCAN: load the can/vcan modules or use "
                             "a machine that has them)")


def test_run_without_any_interface_says_how_to_give_one(capsys, tmp_path: Path,
                                                        monkeypatch) -> None:
    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf gives python-can an interface")
    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))      # no ~/.canrc
    code = eps_rt_main(["run", "--controller", str(_artifact(tmp_path)), "--no-rt"])
    assert code == 1
    assert _error_line(capsys) == ("error: cannot open the CAN bus: no interface given "
                                   "(-i/--interface, CAN_INTERFACE or python-can's config file)")


@pytest.mark.parametrize(("args", "line"), [
    (["--reference-rate", "0"],
     "error: --reference-rate 0 Hz: must be within 100 Hz..10 kHz (a reference period of "
     "0.1..10 ms)"),
    (["--reference-rate", "1e9"],
     "error: --reference-rate 1e+09 Hz: must be within 100 Hz..10 kHz (a reference period of "
     "0.1..10 ms)"),
    (["--probe", "inf"], "error: --probe inf: must be > 0 s (and finite)"),
    (["--probe", "nan"], "error: --probe nan: must be > 0 s (and finite)"),
    (["--spin-us", "-2"], "error: --spin-us -2: must be >= 0 us, or -1 for the default"),
    (["--cpu", "1"], "error: --cpu 1 without --rt: the process is pinned only with --rt"),
    pytest.param(
        ["--rt", "--spin-us", "501"],
        "error: --spin-us 501: must be <= 500 us (half the reference period) with --rt: a "
        "real-time thread that hardly sleeps is throttled by the kernel for 50 ms of each "
        "second", marks=NEEDS_RT_THROTTLING),
])
def test_hil_numbers_out_of_range(capsys, tmp_path: Path, args: list[str], line: str) -> None:
    code = eps_rt_main(["hil", "step_1nm", "-i", "virtual", "-c", "qa-hil", "--log",
                        str(tmp_path / "h.mcap"), *args])
    assert code == 1
    assert _error_line(capsys) == line
    assert not (tmp_path / "h.mcap").exists()


def test_hil_bus_that_cannot_open_is_one_line(capsys, tmp_path: Path) -> None:
    code = eps_rt_main(["hil", "step_1nm", "-i", "socketcan", "-c", "epsqa9", "--log",
                        str(tmp_path / "h.mcap")])
    assert code == 1
    assert _error_line(capsys).startswith("error: cannot open the CAN bus (interface "
                                          "socketcan, channel epsqa9): ")


def test_hil_log_that_cannot_be_created_closes_the_bus(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "hil", "step_1nm", "-i",
                          "virtual", "-c", "qa-hil-log", "--log", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    # python-can warns "VirtualBus was not properly shut down" when a bus is left open
    assert out.stderr.strip().splitlines() == [
        f"error: log writer for {tmp_path} did not start: cannot create log file "
        f"{tmp_path}: Is a directory"]


@pytest.fixture(scope="module")
def service_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real 0.1 s log of ``eps-rt run`` (nothing else on the bus: INIT cycles)."""
    folder = tmp_path_factory.mktemp("service_log")
    artifact = _artifact(folder)
    log = folder / "run.mcap"
    code = eps_rt_main(["run", "--controller", str(artifact), "-i", "virtual", "-c",
                        "qa-service-log", "--no-rt", "--duration", "0.1", "--quiet", "--log",
                        str(log)])
    assert code == 0 and log.stat().st_size > 0
    return log


def test_replay_with_a_controller_of_another_dt_is_refused(capsys, service_log: Path,
                                                           tmp_path: Path) -> None:
    other = _artifact(tmp_path, "slow.json", name="slow", dt=0.002)
    assert eps_rt_main(["replay", str(service_log), "--controller", str(other), "--out",
                        str(tmp_path / "cmp")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (f"error: {other}: dt = 0.002 s does not match the "
                                            f"loop period 0.001 s (1000 Hz): {service_log} was "
                                            f"recorded at 1000 Hz, and the comparison runs on "
                                            f"its logged cycles")
    assert not (tmp_path / "cmp").exists()


def test_replay_unknown_controller_is_refused_before_the_log_is_read(capsys, service_log: Path,
                                                                     tmp_path: Path) -> None:
    # before: the log was read first (a 10-minute bench log takes a while), then the name refused
    assert eps_rt_main(["replay", str(service_log), "--controller", "pidd", "--out",
                        str(tmp_path / "cmp")]) == 1
    assert _error_line(capsys).startswith("error: no controller artifact 'pidd' in ")
    assert not (tmp_path / "cmp").exists()


@pytest.mark.parametrize(("args", "line"), [
    (["--filter", "0a0", "--speed", "2"],
     "error: --speed, --filter only with --to-bus (without it, replay re-executes the log "
     "offline)"),
    (["-i", "virtual"],
     "error: -i/--interface only with --to-bus (without it, replay re-executes the log "
     "offline)"),
    # the other python-can bus options were ignored without a word (-i and -c were refused)
    (["-b", "500000", "--fd", "--bus-kwargs", "receive_own_messages=True"],
     "error: -b/--bitrate, --fd, --bus-kwargs only with --to-bus (without it, replay "
     "re-executes the log offline)"),
    (["--out", "somewhere"],
     "error: --out names the folder of a --controller comparison; without --controller "
     "replay writes nothing"),
    (["--to-bus", "-i", "virtual", "-c", "qa-replay", "--controller", "pid"],
     "error: --controller and --out compare controllers offline; they do not go with "
     "--to-bus, which sends the logged frames as they are"),
])
def test_replay_options_that_do_not_go_together(capsys, service_log: Path, args: list[str],
                                                line: str) -> None:
    assert eps_rt_main(["replay", str(service_log), *args]) == 1
    assert _error_line(capsys) == line


@pytest.mark.parametrize(("name", "text"), [
    ("garbage.asc", "this is no asc line\nnor this\n"),
    ("empty.csv", ""),
    ("empty.log", ""),
])
def test_convert_log_without_frames_is_an_error(capsys, tmp_path: Path, name: str,
                                                text: str) -> None:
    source = tmp_path / name
    source.write_text(text)
    output = tmp_path / "out.mcap"
    assert eps_rt_main(["convert", str(source), "-o", str(output)]) == 1
    suffix = Path(name).suffix
    assert _error_line(capsys) == (f"error: {source}: no CAN frames in it (empty, or no line "
                                   f"the {suffix} reader understands)")
    assert not output.exists()


def test_convert_does_not_replace_an_existing_log_under_its_default_name(
        capsys, tmp_path: Path, service_log: Path) -> None:
    # before: `eps-rt convert session.log` wrote session.mcap over the service's own log of the
    # same session without a word; -o names the output, and replaces it, on purpose
    import shutil

    source = tmp_path / "session.log"
    source.write_text("(1765620000.000100) vcan0 0A0#01\n(1765620000.001100) vcan0 0A1#02\n")
    logged = tmp_path / "session.mcap"
    shutil.copy(service_log, logged)
    before = logged.read_bytes()
    assert eps_rt_main(["convert", str(source)]) == 1
    assert _error_line(capsys) == (f"error: {logged} exists already (the default output name "
                                   f"for {source}): give -o FILE.mcap, or -o {logged} to "
                                   f"replace it")
    assert logged.read_bytes() == before
    assert eps_rt_main(["convert", str(source), "-o", str(logged)]) == 0
    # candump -L lines are all frames: nothing skipped, and the summary says so
    assert capsys.readouterr().out == (f"{logged}: 2 frames on /can/rx (0 error frames), "
                                       f"0.001 s; 0 lines skipped by the .log reader\n")
    assert logged.read_bytes() != before


def test_convert_and_replay_of_a_directory(capsys, tmp_path: Path) -> None:
    folder = tmp_path / "capture.asc"
    folder.mkdir()
    assert eps_rt_main(["convert", str(folder)]) == 1
    assert _error_line(capsys) == f"error: {folder} is a directory, not a log file"
    assert eps_rt_main(["replay", str(folder), "--to-bus", "-i", "virtual", "-c", "q"]) == 1
    assert _error_line(capsys) == f"error: {folder} is a directory, not a log file"


@pytest.mark.netns
def test_udp_multicast_is_refused_where_other_interfaces_exist(netns, tmp_path: Path) -> None:
    # A namespace of the test's own with one more interface (a bridge, down) stands in for a
    # host network: the refusal is checked there, so nothing can reach a real network even
    # if it failed.
    netns.run(["ip", "link", "add", "epsqa_br", "type", "bridge"])
    artifact = _artifact(tmp_path)
    env = {k: v for k, v in os.environ.items() if k != "EPS_RT_ALLOW_UDP_MULTICAST"}
    commands = [
        ["eps_rt.cli", "run", "--controller", str(artifact), "--no-rt", "--duration", "0.1"],
        ["eps_rt.cli", "hil", "step_1nm", "--probe", "0.1", "--log", str(tmp_path / "h.mcap")],
        ["bench_sim.cli", "run", "--duration", "0.1"],
    ]
    for command in commands:
        out = netns.run([sys.executable, "-m", *command, "-i", "udp_multicast", "-c",
                         netns.udp_channel], capture_output=True, text=True, timeout=60,
                        check=False, env=env)
        assert out.returncode == 1, (command, out.stderr)
        assert out.stderr.strip().splitlines()[-1] == (
            "error: refusing udp_multicast: this network namespace has interfaces besides lo "
            "(epsqa_br), so its multicast would leave this machine; run it in a namespace of "
            "its own (ip netns add ...; ip netns exec ...) or set EPS_RT_ALLOW_UDP_MULTICAST=1")
    assert not (tmp_path / "h.mcap").exists()


# --- eps-sim -----------------------------------------------------------------------------

def _sim(argv: list[str]) -> int:
    from bench_sim.cli import main as eps_sim_main

    return eps_sim_main(argv)


@pytest.mark.parametrize(("args", "line"), [
    (["--rate", "1e9"], "error: --rate 1e+09 Hz: must be within 100..10000 Hz (sensor frames "
                        "and plant steps per second)"),
    (["--duration", "nan"], "error: --duration nan: must be > 0 s (and finite)"),
    (["--duration", "inf"], "error: --duration inf: must be > 0 s (and finite)"),
    (["--seed", "-1"], "error: --seed -1: must be >= 0"),
    (["--fault-seed", "-1"], "error: --fault-seed -1: must be >= 0"),
    (["--log-every", "0"], "error: --log-every 0: must be >= 1 (every N-th period)"),
    (["--spin-us", "-2"], "error: --spin-us -2: must be >= 0 us, or -1 for the default"),
    (["--cpu", "0"], "error: --cpu 0 without --rt: the process is pinned only with --rt"),
    (["--rt", "--lockstep"],
     "error: --rt with --lockstep: the lockstep simulator keeps no deadlines (it waits for each "
     "command); real-time settings are for real time"),
    pytest.param(
        ["--rt", "--spin-us", "501"],
        "error: --spin-us 501: must be <= 500 us (half the period) with --rt: a real-time "
        "thread that hardly sleeps is throttled by the kernel for 50 ms of each second",
        marks=NEEDS_RT_THROTTLING),
    (["--fault", "out_of_range:value=inf"],
     "error: --fault 'out_of_range:value=inf': fault out_of_range: value = inf must be finite"),
    (["--fault", "stuck_sensor:value=nan"],
     "error: --fault 'stuck_sensor:value=nan': fault stuck_sensor: value = nan must be finite"),
    (["--fault", "stuck_sensor:value=50"],
     "error: --fault 'stuck_sensor:value=50': stuck_sensor value = 50 outside the DBC range "
     "[-20, 20] of EPS_TorqueSensor.TorsionBarTorque (out_of_range sends such values)"),
])
def test_sim_run_numbers_out_of_range(capsys, args: list[str], line: str) -> None:
    assert _sim(["run", "-i", "virtual", "-c", "qa-sim", "--duration", "0.05", *args]) == 1
    assert _error_line(capsys) == line


def test_sim_run_outputs_that_cannot_be_written(capsys, tmp_path: Path) -> None:
    base = ["run", "-i", "virtual", "-c", "qa-sim-out", "--duration", "0.05"]
    for flag in ("--log", "--summary-json"):
        assert _sim([*base, flag, str(tmp_path)]) == 1
        assert _error_line(capsys) == f"error: {flag} {tmp_path}: is a directory"
        missing = tmp_path / "none" / "x"
        assert _sim([*base, flag, str(missing)]) == 1
        assert _error_line(capsys) == (f"error: {flag} {missing}: folder {missing.parent} "
                                       f"does not exist")


def test_sim_run_until_the_end_of_a_scenario_that_has_none(tmp_path: Path) -> None:
    # before: `hold` has no duration_s, so --until-scenario-end ran on for ever, without a word
    # (a subprocess, so that the old behaviour is a timeout, not a hung test session)
    out = subprocess.run([sys.executable, "-m", "bench_sim.cli", "run", "-i", "virtual", "-c",
                          "qa-sim-end", "--until-scenario-end"], capture_output=True, text=True,
                         timeout=60, cwd=tmp_path)
    assert out.returncode == 1, out.stderr
    assert out.stderr.strip() == (
        "error: --until-scenario-end: scenario 'hold' has no duration_s, so it never ends and "
        "the run would not stop; give --duration S (or a duration_s in the scenario file)")


def test_sim_run_says_that_an_on_reference_scenario_waits_for_the_supervisor(capsys) -> None:
    # before: nothing said why steer_step_20deg did not step (it waits for eps-rt hil)
    assert _sim(["run", "-i", "virtual", "-c", "qa-sim-wait", "--scenario", "steer_step_20deg",
                 "--duration", "0.05"]) == 0
    assert ("eps-sim: scenario steer_step_20deg starts with the first valid EPS_TorqueReference "
            "on the bus (eps-rt hil); until then its signals hold their values at t = 0"
            in capsys.readouterr().err.splitlines())
    assert _sim(["run", "-i", "virtual", "-c", "qa-sim-wait", "--duration", "0.05"]) == 0
    assert "starts with the first valid" not in capsys.readouterr().err


def test_sim_run_until_the_end_of_a_scenario_with_a_duration(capsys) -> None:
    # step_1nm lasts 0.6 s: 600 periods of 1 ms, then the run stops by itself
    assert _sim(["run", "-i", "virtual", "-c", "qa-sim-end2", "--scenario", "step_1nm",
                 "--until-scenario-end"]) == 0
    assert "stopped after 600 periods (0.600 s simulated" in capsys.readouterr().err


def test_sim_run_says_where_its_log_and_summary_are(capsys, tmp_path: Path) -> None:
    # before: the last lines named neither file
    from mcap.reader import make_reader

    log, summary = tmp_path / "sim.mcap", tmp_path / "sim.json"
    assert _sim(["run", "-i", "virtual", "-c", "qa-sim-out2", "--lockstep",
                 "--lockstep-timeout-ms", "1", "--duration", "0.05", "--log", str(log),
                 "--summary-json", str(summary)]) == 0
    lines = capsys.readouterr().err.splitlines()
    with log.open("rb") as handle:
        stats = make_reader(handle).get_summary().statistics
    assert stats.message_count == 51                # 50 periods of state + scenario_start
    assert f"eps-sim: log: {log}, 51 records (/sim/state, /eps/event)" in lines
    assert lines[-1] == f"eps-sim: summary: {summary}"
    assert json.loads(summary.read_text())["periods"] == 50


def test_sim_run_bus_that_cannot_open(capsys) -> None:
    assert _sim(["run", "-i", "socketcan", "-c", "epsqa9", "--duration", "0.05"]) == 1
    assert _error_line(capsys).startswith("error: cannot open the CAN bus (interface "
                                          "socketcan, channel epsqa9): ")


def test_sim_scenario_and_parameter_files_that_are_not_text(capsys, binary_file: Path,
                                                            tmp_path: Path) -> None:
    base = ["run", "-i", "virtual", "-c", "qa-sim-files", "--duration", "0.05"]
    assert _sim([*base, "--scenario", str(binary_file)]) == 1
    assert _error_line(capsys) == (f"error: scenario '{binary_file}': not UTF-8 text, so not "
                                   f"TOML (byte 0: invalid start byte)")
    assert _sim([*base, "--params", str(binary_file)]) == 1
    assert _error_line(capsys) == (f"error: parameter file '{binary_file}': not UTF-8 text, "
                                   f"so not TOML (byte 0: invalid start byte)")
    assert _sim(["modes", "--params", str(tmp_path)]) == 1
    assert _error_line(capsys) == f"error: parameter file '{tmp_path}': Is a directory"


# --- eps-rt bench and report: refused before minutes of work ------------------------------

@pytest.mark.parametrize(("args", "line"), [
    (["--duration", "inf"], "error: --duration inf: must be > 0 s (and finite)"),
    (["--phases", ","],
     "error: --phases ',': no phase named (choose from service, service_nolog, sleep, c, c_rt)"),
    (["--peer-priority", "200"], "error: --peer-priority 200: must be within 0..99"),
    # before: accepted, the sleep phase ran, and a service phase later failed on it
    (["-i", "socketcann", "-c", "vcan0", "--phases", "sleep", "--duration", "0.2", "--plot",
      ""], "error: -i socketcann: not a python-can interface (choose from canalystii, "
           "cantact, etas, gs_usb, iscan, ixxat, kvaser, neousys, neovi, nican, nixnet, pcan, "
           "robotell, seeedstudio, serial, slcan, socketcan, socketcand, systec, "
           "udp_multicast, usb2can, vector, virtual)"),
])
def test_bench_arguments_are_checked_before_the_first_phase(capsys, args: list[str],
                                                            line: str) -> None:
    assert eps_rt_main(["bench", *args]) == 1
    assert _error_line(capsys) == line


def test_bench_plot_and_artifact_are_checked_before_the_first_phase(capsys,
                                                                    tmp_path: Path) -> None:
    assert eps_rt_main(["bench", "--plot", str(tmp_path)]) == 1
    assert _error_line(capsys) == f"error: --plot {tmp_path}: is a directory"
    slow = _artifact(tmp_path, "slow.json", name="slow", dt=0.002)
    assert eps_rt_main(["bench", "--controller", str(slow)]) == 1
    assert _error_line(capsys) == (f"error: {slow}: dt = 0.002 s does not match the loop "
                                   f"period 0.001 s (1000 Hz)")


@pytest.mark.parametrize("t_start", ["nan", "-5", "1e9"])
def test_report_start_outside_the_log(capsys, service_log: Path, tmp_path: Path,
                                      t_start: str) -> None:
    code = eps_rt_main(["report", str(service_log), "--scenario", "step_1nm", "--t-start",
                        t_start, "--out", str(tmp_path / "rep")])
    assert code == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"error: {service_log}: manoeuvre start {float(t_start):g} s "
                           f"(--t-start) outside the logged cycles, 0.000..")
    assert not (tmp_path / "rep").exists()             # not even an empty folder


def test_report_unknown_scenario_is_refused_before_the_log_is_read(capsys, service_log: Path,
                                                                   tmp_path: Path) -> None:
    # before: the whole log was read and analysed first ("reading ..." lines, minutes on a
    # long bench log), then the name was refused
    assert eps_rt_main(["report", str(service_log), "--scenario", "step_1Nm", "--out",
                        str(tmp_path / "rep")]) == 1
    assert _error_line(capsys) == (
        "error: unknown manoeuvre 'step_1Nm' (known: step_1nm, sine_0.2hz, sine_1hz, sine_3hz, "
        "frequency_response, steer_step_20deg, rack_force_500n, sine_steering_0.5hz_80kph)")
    assert not (tmp_path / "rep").exists()


def test_report_creates_no_folder_for_a_log_it_refuses(capsys, tmp_path: Path) -> None:
    log = tmp_path / "notes.mcap"
    log.write_text("not an MCAP log\n")
    out, csv = tmp_path / "deep" / "rep", tmp_path / "csv"
    assert eps_rt_main(["report", str(log), "--out", str(out), "--csv", str(csv)]) == 1
    err = capsys.readouterr().err                      # after the "reading ..." progress line
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith(f"error: {log} is not an MCAP file")
    assert not (tmp_path / "deep").exists() and not csv.exists()


def test_report_folders_that_cannot_be_created_are_refused_before_reading(
        capsys, binary_file: Path, tmp_path: Path) -> None:
    missing_log = tmp_path / "no_such.mcap"              # not read: the folder is refused first
    assert eps_rt_main(["report", str(missing_log), "--out", str(binary_file)]) == 1
    assert _error_line(capsys) == f"error: cannot create report folder {binary_file}: File exists"
    under = binary_file / "csv"
    assert eps_rt_main(["report", str(missing_log), "--out", str(tmp_path / "rep"), "--csv",
                        str(under)]) == 1
    assert _error_line(capsys) == f"error: cannot create CSV folder {under}: Not a directory"
    assert not (tmp_path / "rep").exists()


def test_report_start_without_scenario(capsys, service_log: Path, tmp_path: Path) -> None:
    assert eps_rt_main(["report", str(service_log), "--t-start", "1", "--out",
                        str(tmp_path / "rep")]) == 1
    assert _error_line(capsys) == ("error: --t-start is the start of the --scenario manoeuvre; "
                                   "give --scenario too (without it the manoeuvres are found "
                                   "in the log)")


# --- eps-design: bad files refused before any synthesis ----------------------------------

def _design(argv: list[str]) -> int:
    from controllers.cli import main as eps_design_main

    return eps_design_main(argv)


def test_design_build_files_that_cannot_be_read(capsys, binary_file: Path,
                                                tmp_path: Path) -> None:
    out = ["--out", str(tmp_path / "artifacts")]
    assert _design(["build", "pid", *out, "--design", str(tmp_path)]) == 1
    assert _error_line(capsys) == f"error: design file '{tmp_path}': Is a directory"
    assert _design(["build", "pid", *out, "--design", str(binary_file)]) == 1
    assert _error_line(capsys) == (f"error: design file '{binary_file}': not UTF-8 text, so "
                                   f"not TOML (byte 0: invalid start byte)")
    scalar = tmp_path / "scalar.toml"
    scalar.write_text("pid = 3\n[loop]\n[reduction]\n")
    assert _design(["build", "pid", *out, "--design", str(scalar)]) == 1
    assert _error_line(capsys) == (f"error: design file '{scalar}': pid must be a table [pid], "
                                   f"got 3")
    assert _design(["build", "pid", *out, "--params", str(tmp_path)]) == 1
    assert _error_line(capsys) == f"error: parameter file '{tmp_path}': Is a directory"
    assert not (tmp_path / "artifacts").exists()


def test_design_output_folders_that_cannot_be_created(capsys, binary_file: Path) -> None:
    assert _design(["build", "pid", "--out", str(binary_file)]) == 1
    assert _error_line(capsys) == (f"error: cannot create the artifact folder {binary_file}: "
                                   f"File exists")
    assert _design(["compare", "--out", str(binary_file)]) == 1
    assert _error_line(capsys) == (f"error: cannot create the report folder {binary_file}: "
                                   f"File exists")


def test_design_compare_refuses_artifacts_of_two_sample_times(capsys, tmp_path: Path) -> None:
    fast = _artifact(tmp_path, "fast.json", name="fast")
    slow = _artifact(tmp_path, "slow.json", name="slow", dt=0.002)
    assert _design(["compare", str(fast), str(slow), "--out", str(tmp_path / "cmp"),
                    "--models", "linear", "--samples", "0", "--no-friction-sweep"]) == 1
    assert _error_line(capsys) == (f"error: {slow}: dt = 0.002 s, but {fast} has 0.001 s; "
                                   f"compare artifacts of one sample time")


def test_design_build_of_a_name_given_twice_builds_it_once(capsys, tmp_path: Path) -> None:
    # before: `eps-design build pid pid` designed and wrote pid twice and listed it twice
    out = tmp_path / "art"
    assert _design(["build", "pid", "pid", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    rows = [line for line in captured.out.splitlines()[1:] if not line.startswith("no order")]
    assert [line.split()[0] for line in rows] == ["pid"]
    assert f"wrote 1 artifact(s) to {out}" in captured.err
    assert sorted(p.name for p in out.iterdir()) == ["pid.json"]


def test_design_compare_of_a_model_or_name_given_twice_runs_it_once(capsys,
                                                                   tmp_path: Path) -> None:
    # before: `--models linear linear` simulated every manoeuvre and printed Table 3 twice
    assert _design(["compare", "pid", "pid", "--models", "linear", "linear", "--samples", "0",
                    "--no-friction-sweep", "--out", str(tmp_path / "cmp")]) == 0
    captured = capsys.readouterr()
    assert captured.out.count("Table 3, linear model") == 1
    assert captured.err.count("pid on linear:") == 1


def test_design_compare_refusing_a_name_or_parameter_file_leaves_no_report_folder(
        capsys, tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    assert _design(["compare", "pid", "nosuch", "--out", str(out), "--models", "linear",
                    "--samples", "0", "--no-friction-sweep"]) == 1
    assert _error_line(capsys).startswith("error: no controller artifact 'nosuch' in ")
    assert _design(["compare", "pid", "--out", str(out), "--params", str(tmp_path / "no.toml"),
                    "--models", "linear", "--samples", "0", "--no-friction-sweep"]) == 1
    assert _error_line(capsys) == f"error: parameter file '{tmp_path / 'no.toml'}' not found"
    assert not out.exists()


def test_design_compare_negative_seed_is_refused_before_the_comparison(capsys,
                                                                      tmp_path: Path) -> None:
    # before: the tables ran, then numpy's default_rng(-1) ended it in a ValueError traceback
    assert _design(["compare", "pid", "--models", "linear", "--samples", "1", "--seed", "-1",
                    "--no-friction-sweep", "--out", str(tmp_path / "cmp")]) == 1
    assert _error_line(capsys) == "error: --seed must be >= 0, got -1"
    assert not (tmp_path / "cmp").exists()


def test_demo_negative_seed(capsys, tmp_path: Path) -> None:
    assert eps_rt_main(["demo", "--seed", "-1", "--manoeuvre", "step_1nm", "--out",
                        str(tmp_path / "demo")]) == 1
    assert _error_line(capsys) == "error: --seed -1: must be >= 0"
    assert not (tmp_path / "demo").exists()


def test_discontinuities_frequency_beyond_the_sampling(capsys, tmp_path: Path) -> None:
    assert _sim(["discontinuities", "--out", str(tmp_path / "d"), "--frequency-hz", "1e9",
                 "--duration-s", "0.001"]) == 1
    assert _error_line(capsys) == ("error: --frequency-hz 1e+09: must be below 500 Hz, the "
                                   "Nyquist frequency of the study's 1 ms sampling")


@pytest.mark.parametrize(("text", "message"), [
    ('name = "fast"\nvehicle_speed_kph = 500\n',
     ": vehicle_speed_kph = 500 outside the DBC range [0, 300] km/h of EPS_VehicleSpeed"),
    # 3 + 8 sin(2 pi t) first passes 10 Nm after 0.17 s; the ECU clipped it to 10 Nm silently
    ('name = "big"\nduration_s = 2\n[reference]\nkind = "sine"\namplitude = 8\noffset = 3\n'
     'frequency_hz = 1\n',
     " [reference]: 10.0105 Nm at 0.17 s outside the DBC range [-10, 10] Nm of "
     "EPS_TorqueReference"),
])
def test_sim_scenario_values_the_dbc_cannot_carry(capsys, tmp_path: Path, text: str,
                                                  message: str) -> None:
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(text)
    assert _sim(["run", "-i", "virtual", "-c", "qa-sim-scn", "--duration", "0.05",
                 "--scenario", str(scenario)]) == 1
    assert _error_line(capsys) == f"error: {scenario}{message}"


@pytest.mark.parametrize(("table", "line"), [
    ('bitrate = "fast"', "bus.bitrate = 'fast' (from file {f}): must be a positive integer "
                         "[bit/s]"),
    ("bitrate = -5", "bus.bitrate = -5 (from file {f}): must be a positive integer [bit/s]"),
    ('fd = "yes"', "bus.fd = 'yes' (from file {f}): must be true or false"),
    ("interface = 5", "bus.interface = 5 (from file {f}): must be a string"),
])
def test_run_config_bus_table_types(capsys, tmp_path: Path, monkeypatch, table: str,
                                    line: str) -> None:
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_FD"):
        monkeypatch.delenv(name, raising=False)
    config = tmp_path / "bus.toml"
    config.write_text(f"[bus]\n{table}\n")
    assert eps_rt_main(["run", "--config", str(config), "--print-config"]) == 1
    assert _error_line(capsys) == "error: " + line.format(f=config)


def test_run_stop_ramp_that_would_never_end(capsys) -> None:
    assert eps_rt_main(["run", "--ramp-time", "1e12", "--print-config"]) == 1
    assert _error_line(capsys) == ("error: safety.ramp_time_s = 1000000000000.0 (from flag): "
                                   "must be <= 10 s (SIGTERM and SAFE_STOP wait for the ramp "
                                   "to reach 0 Nm)")


# --- forged or corrupted logs: refused with the record named, nothing sent ---------------

def _rewrite(source: Path, target: Path, *, message=None, attachment=None, metadata=None,
             extra_rx: list[dict] | None = None) -> Path:
    """Copy an MCAP log record by record through the mcap writer, changing what is asked."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with source.open("rb") as f_in, target.open("wb") as f_out:
        reader = make_reader(f_in)
        summary = reader.get_summary()
        writer = Writer(f_out)
        writer.start(profile="", library="eps-rt test")
        schema_ids = {k: writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
                      for k, s in summary.schemas.items()}
        channel_ids = {c.topic: writer.register_channel(
            topic=c.topic, message_encoding=c.message_encoding, schema_id=schema_ids[c.schema_id])
            for c in summary.channels.values()}
        for record in reader.iter_metadata():     # ``metadata`` edits the eps_rt record
            values = dict(record.metadata)
            edit = metadata is not None and record.name == "eps_rt"
            writer.add_metadata(record.name, metadata(values) if edit else values)
        for a in reader.iter_attachments():
            data = attachment(a.name, a.data) if attachment else a.data
            writer.add_attachment(log_time=a.log_time, create_time=a.create_time, name=a.name,
                                  media_type=a.media_type, data=data)
        t_ns = 0
        for _, channel, msg in reader.iter_messages():
            data = message(channel.topic, msg.data) if message else msg.data
            writer.add_message(channel_ids[channel.topic], log_time=msg.log_time,
                               publish_time=msg.publish_time, data=data)
            t_ns = msg.log_time
        for k, record in enumerate(extra_rx or []):
            writer.add_message(channel_ids["/can/rx"], log_time=t_ns + k, publish_time=t_ns + k,
                               data=json.dumps(record).encode())
        writer.finish()
    return target


def test_logged_cycle_field_that_is_not_a_number(capsys, service_log: Path,
                                                 tmp_path: Path) -> None:
    def text_torque(topic: str, data: bytes) -> bytes:
        if topic != "/eps/cycle":
            return data
        record = json.loads(data)
        record["torque_nm"] = "abc"
        return json.dumps(record).encode()

    forged = _rewrite(service_log, tmp_path / "forged.mcap", message=text_torque)
    line = f"error: {forged}: /eps/cycle field 'torque_nm' holds 'abc', not a number"
    assert eps_rt_main(["replay", str(forged)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == line
    assert eps_rt_main(["report", str(forged), "--out", str(tmp_path / "rep")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == line


def test_logged_controller_or_config_the_service_would_have_refused(capsys, service_log: Path,
                                                                   tmp_path: Path) -> None:
    def slow(name: str, data: bytes) -> bytes:
        if name != "controller.json":
            return data
        return json.dumps({**json.loads(data), "dt": 0.002}).encode()

    forged = _rewrite(service_log, tmp_path / "slow.mcap", attachment=slow)
    assert eps_rt_main(["replay", str(forged)]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"error: {forged}: the attached controller has dt = 0.002 s, but the logged loop ran "
        f"at 1000 Hz")

    def rate_5_hz(values: dict[str, str]) -> dict[str, str]:
        config = json.loads(values["config"])
        config["service"]["rate_hz"] = 5.0
        return {**values, "config": json.dumps(config)}

    forged = _rewrite(service_log, tmp_path / "rate.mcap", metadata=rate_5_hz)
    assert eps_rt_main(["replay", str(forged)]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"error: {forged}: the logged config is invalid: service.rate_hz = 5.0: must be within "
        f"500..2000 Hz")


GOOD_RX = {"timestamp": 1.0, "id": 0xA0, "extended": False, "fd": False, "dlc": 4,
           "data": "00112233"}


@pytest.mark.parametrize(("bad", "why"), [
    ({"id": "zz"}, "field 'id' holds 'zz', not a number"),
    ({"id": 0x800}, "id 0x800 outside the 11-bit range"),
    ({"data": "xyz"}, "data 'xyz' is not hex bytes"),
    ({"data": "00" * 9, "dlc": 9}, "9 data bytes, more than a classic CAN frame carries"),
])
def test_forged_frames_are_not_put_on_a_bus(capsys, service_log: Path, tmp_path: Path,
                                            bad: dict, why: str) -> None:
    import can

    forged = _rewrite(service_log, tmp_path / "frames.mcap",
                      extra_rx=[GOOD_RX, {**GOOD_RX, **bad}])
    with can.Bus(interface="virtual", channel="qa-forged") as listener:
        code = eps_rt_main(["replay", str(forged), "--to-bus", "-i", "virtual", "-c",
                            "qa-forged", "--speed", "0", "--no-rt"])
        assert code == 1
        where = "/can/rx " if why.startswith("field") else "/can/rx message 1: "
        assert _error_line(capsys) == f"error: {forged}: {where}{why}"
        assert listener.recv(timeout=0.05) is None      # not even the good frame before it


def test_run_sync_timeout_that_would_hold_a_stop_for_ever(capsys) -> None:
    # with --sync a cycle waits up to this long for EPS_TorqueSensor; SIGTERM waited with it
    assert eps_rt_main(["run", "--sync", "--set", "service.sync_timeout_us=1e12",
                        "--print-config"]) == 1
    assert _error_line(capsys) == ("error: service.sync_timeout_us = 1000000000000.0 (from "
                                   "flag): must be within 0..1000000 us (a stop waits for the "
                                   "cycle)")


@pytest.mark.parametrize(("config", "why"), [
    ("[1, 2]", "metadata 'config' is not a JSON object of sections"),
    ('{"service": 5}', "the logged config's 'service' is 5, not a table of keys"),
])
def test_logged_config_that_is_not_the_services(capsys, service_log: Path, tmp_path: Path,
                                                config: str, why: str) -> None:
    forged = _rewrite(service_log, tmp_path / "config.mcap",
                      metadata=lambda values: {**values, "config": config})
    assert eps_rt_main(["replay", str(forged)]) == 1    # was "reproduced exactly" on defaults
    assert capsys.readouterr().err.strip().splitlines()[-1] == f"error: {forged}: {why}"


@pytest.mark.parametrize(("spec", "why"), [
    ("drop:rate=0.5,rate=0.1", "rate sets rate a second time"),
    ("drop:window=1-2,start=0.5", "start sets t_start_s a second time"),
])
def test_sim_fault_setting_given_twice(capsys, spec: str, why: str) -> None:
    assert _sim(["run", "-i", "virtual", "-c", "qa-sim-twice", "--duration", "0.05",
                 "--fault", spec]) == 1
    assert _error_line(capsys) == f"error: --fault {spec!r}: {why}"


def test_replay_to_bus_speed_that_would_never_send(capsys, service_log: Path) -> None:
    assert eps_rt_main(["replay", str(service_log), "--to-bus", "-i", "virtual", "-c",
                        "qa-speed", "--speed", "1e-300"]) == 1
    assert _error_line(capsys) == "error: --speed 1e-300: must be 0 (back to back) or >= 0.001"


@pytest.mark.parametrize("speed", ["inf", "nan", "-1"])
def test_replay_to_bus_speed_that_is_no_factor(capsys, service_log: Path, speed: str) -> None:
    """--speed inf was refused only by the playback, after the log was read and the bus
    opened, with 'speed factor must be >= 0, got inf', which it is."""
    assert eps_rt_main(["replay", str(service_log), "--to-bus", "-i", "virtual", "-c",
                        "qa-speed", "--speed", speed]) == 1
    assert _error_line(capsys) == (f"error: --speed {float(speed):g}: must be a finite "
                                   f"number >= 0 (0: back to back)")


# --- values a bench engineer would not accept, refused before any frame -----------------

def test_run_artifact_with_a_compensator_limit_beyond_the_dbc(capsys, tmp_path: Path) -> None:
    # the executor's torque limit would clip it, but no MotorTorqueRequest frame carries 1 MNm
    friction = {"kind": "disturbance_observer", "inertia_kgm2": 2.4e-4, "torque_gain": 0.051,
                "stiffness_nm_per_rad": 0.013, "damping_nms_per_rad": 9.5e-4,
                "angle_leak_hz": 0.2, "filter_hz": 30.0, "delay_samples": 2, "limit_nm": 1e6,
                "rate_limit_nm_per_s": 500.0}
    artifact = _artifact(tmp_path, friction_compensation=friction)
    code = eps_rt_main(["run", "--controller", str(artifact), "-i", "virtual", "-c",
                        "qa-friction-limit", "--no-rt", "--duration", "0.05"])
    assert code == 1
    assert _error_line(capsys) == (f"error: {artifact}: friction_compensation "
                                   f"(disturbance_observer): 'limit_nm' = 1e+06 Nm beyond the "
                                   f"+-10 Nm of MotorTorqueRequest (dbc/eps.dbc)")


@pytest.mark.parametrize(("setting", "line"), [
    # 1e9 s: the safety would never trip on a lost CAN reference
    ("safety.reference_timeout_s=1e9",
     "error: safety.reference_timeout_s = 1000000000.0 (from flag): must be <= 1 s (safety "
     "policy: a CAN reference older than that is lost, not late; EPS_TorqueReference comes at "
     "100 Hz or faster)"),
    ("safety.recovery_s=1e9",
     "error: safety.recovery_s = 1000000000.0 (from flag): must be <= 300 s (safety policy: a "
     "longer fault-free wait is no automatic re-arm; for none set safety.recovery = never)"),
])
def test_run_safety_times_beyond_policy(capsys, setting: str, line: str) -> None:
    assert eps_rt_main(["run", "--set", setting, "--print-config"]) == 1
    assert _error_line(capsys) == line


def test_convert_and_replay_refuse_backward_timestamps(capsys, tmp_path: Path) -> None:
    import can

    source = tmp_path / "merged.log"
    source.write_text("(1765620000.000100) vcan0 0A0#01\n(1765620000.002100) vcan0 0A1#02\n"
                      "(1765620000.001100) vcan0 0A2#03\n")
    line = (f"error: {source}: timestamps go backwards: frame 2 at 1765620000.001100 s is "
            f"earlier than frame 1 at 1765620000.002100 s (frames counted from 0; frames are "
            f"not reordered)")
    assert eps_rt_main(["convert", str(source), "-o", str(tmp_path / "m.mcap")]) == 1
    assert _error_line(capsys) == line
    assert not (tmp_path / "m.mcap").exists()
    with can.Bus(interface="virtual", channel="qa-backward") as listener:
        assert eps_rt_main(["replay", str(source), "--to-bus", "-i", "virtual", "-c",
                            "qa-backward", "--speed", "0", "--no-rt"]) == 1
        assert _error_line(capsys) == line
        assert listener.recv(timeout=0.05) is None      # sorted, 0A2 would have gone before 0A1


def test_run_reference_file_with_one_row(capsys, tmp_path: Path) -> None:
    csv = tmp_path / "one.csv"
    csv.write_text("t_s,torque_nm\n0.0,2.0\n")         # a value, no time span
    code = eps_rt_main(["run", "--controller", str(_artifact(tmp_path)), "--reference",
                        str(csv), "-i", "virtual", "-c", "qa-ref-one", "--no-rt",
                        "--duration", "0.05"])
    assert code == 1
    assert _error_line(capsys) == (f"error: reference file {csv}: 1 data row; a profile needs "
                                   f"at least 2 (t_s, torque_nm) rows spanning a time")


def test_run_rt_required_with_no_rt_sends_nothing(capsys, tmp_path: Path) -> None:
    import can

    args = ["run", "--controller", str(_artifact(tmp_path)), "-i", "virtual", "-c",
            "qa-rt-required", "--duration", "0.05"]
    with can.Bus(interface="virtual", channel="qa-rt-required") as listener:
        assert eps_rt_main([*args, "--no-rt", "--rt-required"]) == 1
        assert _error_line(capsys) == (
            "error: --rt-required with --no-rt: --no-rt turns every real-time setting off, so "
            "none could be refused and the run would have none of them; give one of the two")
        assert eps_rt_main([*args, "--no-rt", "--set", "rt.required=sched_fifo"]) == 1
        assert _error_line(capsys) == (
            "error: rt.required = ['sched_fifo'] (from flag): requires sched_fifo, but "
            "rt.sched_fifo = False (from flag) turns it off")
        assert listener.recv(timeout=0.05) is None


@pytest.mark.parametrize(("flags", "named"), [(["--cpu", "1"], "--cpu"),
                                              (["--priority", "80"], "--priority"),
                                              (["--cpu", "0", "--priority", "60"],
                                               "--cpu and --priority")])
def test_run_pinning_or_priority_with_no_rt_is_refused_not_dropped(capsys, flags: list[str],
                                                                   named: str) -> None:
    # before: --no-rt set rt.cpu = -2 over the flag, and --print-config showed cpu -2
    assert eps_rt_main(["run", "--no-rt", *flags, "--print-config"]) == 1
    assert _error_line(capsys) == (
        f"error: {named} with --no-rt: --no-rt turns pinning and SCHED_FIFO off, so {named} "
        f"would be ignored; give one of the two")


@pytest.mark.parametrize("data", ["xyz", "123"])   # not hex; an odd number of digits
def test_report_and_replay_name_a_logged_payload_that_is_not_hex(capsys, service_log: Path,
                                                                 tmp_path: Path,
                                                                 data: object) -> None:
    # one function (eps_rt.logread.frame_payload) turns logged hex into bytes for both
    forged = _rewrite(service_log, tmp_path / "payload.mcap",
                      extra_rx=[GOOD_RX, {**GOOD_RX, "data": data}])
    line = f"error: {forged}: /can/rx message 1: data {data!r} is not hex bytes"
    assert eps_rt_main(["report", str(forged), "--out", str(tmp_path / "rep")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == line
    assert not (tmp_path / "rep").exists()
    assert eps_rt_main(["replay", str(forged), "--to-bus", "-i", "virtual", "-c", "qa-hex",
                        "--speed", "0", "--no-rt"]) == 1
    assert _error_line(capsys) == line


def test_sim_run_takes_spin_minus_one_as_the_default_like_eps_rt_run(capsys) -> None:
    # eps-rt run's rt.spin_us = -1 is the default spin; eps-sim run's --spin-us -1 likewise
    assert _sim(["run", "-i", "virtual", "-c", "qa-sim-spin", "--duration", "0.05",
                 "--spin-us", "-1"]) == 0
    assert "error" not in capsys.readouterr().err


def test_convert_of_a_device_or_fifo_says_what_it_is(capsys, tmp_path: Path) -> None:
    """/dev/null and a FIFO exist: 'no such log file: /dev/null' sent the user looking for a
    missing file. They are refused for what they are, before python-can opens them (a FIFO
    would block the reader until something wrote to it)."""
    fifo = tmp_path / "capture.log"
    os.mkfifo(fifo)
    for path in ("/dev/null", str(fifo)):
        assert eps_rt_main(["convert", path, "-o", str(tmp_path / "out.mcap")]) == 1
        assert _error_line(capsys) == (f"error: {path} is not a log file: a device, FIFO or "
                                       f"socket, not a regular file")
        assert eps_rt_main(["replay", path, "--to-bus", "-i", "virtual", "-c", "q"]) == 1
        assert _error_line(capsys).startswith(f"error: {path} is not a log file")
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("command", [["report"], ["replay"], ["replay", "--to-bus", "-i",
                                                               "virtual", "-c", "q"]])
def test_report_and_replay_of_a_fifo_do_not_hang(tmp_path: Path, command: list[str]) -> None:
    """A FIFO named like a log (a capture pipe left behind): the open blocked until something
    wrote to it, so report and replay hung without a word. Refused at once instead."""
    fifo = tmp_path / "session.mcap"
    os.mkfifo(fifo)
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", *command, str(fifo)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    assert out.stderr.strip().splitlines()[-1] == (
        f"error: cannot open log {fifo}: a device, FIFO or socket, not a regular file")


@pytest.mark.parametrize(("args", "line"), [
    (["--rate", "500", "--set", "service.rate_hz=2000"],
     "error: --set service.rate_hz: --rate sets it too; give one of the two"),
    (["--no-rt", "--set", "rt.sched_fifo=true"],
     "error: --set rt.sched_fifo: --no-rt sets it too; give one of the two"),
    (["--sync", "--set", "service.sync=false"],
     "error: --set service.sync: --sync sets it too; give one of the two"),
    (["--rt-required", "--set", "rt.required=mlockall"],
     "error: --set rt.required: --rt-required sets it too; give one of the two"),
    (["--set", "rt.cpu=0", "--set", "rt.cpu=1"],
     "error: --set rt.cpu: an earlier --set rt.cpu sets it too; give one of the two"),
])
def test_run_flag_and_set_of_one_key_conflict(capsys, args: list[str], line: str) -> None:
    """Two flags for one key: the --set won without a word ('--rate 500 --set
    service.rate_hz=2000' ran at 2000 Hz, '--no-rt --set rt.sched_fifo=true' under
    SCHED_FIFO, the later of two --set the same key)."""
    assert eps_rt_main(["run", "-i", "virtual", "-c", "qa-conflict", *args,
                        "--print-config"]) == 1
    assert _error_line(capsys) == line


@pytest.mark.parametrize(("args", "argument"), [
    (["report", ""], "log"),
    (["convert", ""], "log"),
    (["replay", ""], "log"),
    (["replay", "run.mcap", "--controller", ""], "--controller"),
    (["report", "run.mcap", "--out", ""], "--out"),
    (["convert", "trace.asc", "-o", ""], "-o/--output"),
    (["hil", "step_1nm", "--log", ""], "--log"),
    (["demo", "--out", ""], "--out"),
    # the service ran on the defaults, $EPS_RT_CONFIG unread: a bench's limits not applied
    (["run", "--config", ""], "--config"),
    (["run", "--summary-json", ""], "--summary-json"),     # no summary, without a word
])
def test_an_empty_path_is_a_usage_error(args: list[str], argument: str) -> None:
    """A script's unset variable (eps-rt report "$LOG"): report and convert died with a
    ValueError traceback ('PosixPath('.') has an empty name'), replay read the current
    folder, and an empty --controller re-executed the log instead of comparing (exit 0)."""
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", *args], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1] == (
        f"eps-rt {args[0]}: error: argument {argument}: empty path (an unset variable in a "
        f"script?)")


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("setpriv"),
                    reason="needs root and setpriv to drop the file-permission override")
def test_run_summary_json_in_a_read_only_folder_is_refused_before_the_run(
        tmp_path: Path) -> None:
    """--summary-json into a folder the user cannot write: the service ran (an hour, on a
    bench) and only then failed to write it, exit 1. The file is tried before the loop."""
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    out = subprocess.run(
        ["setpriv", "--bounding-set=-dac_override,-dac_read_search",
         "--inh-caps=-dac_override,-dac_read_search", sys.executable, "-m", "eps_rt.cli",
         "run", "-i", "virtual", "-c", "qa-ro-summary", "--no-rt", "--duration", "0.5",
         "--summary-json", str(folder / "s.json")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    assert out.stderr.strip().splitlines() == [
        f"error: --summary-json {folder / 's.json'}: Permission denied"]


def test_replay_to_bus_filter_that_matches_no_frame(capsys, tmp_path: Path) -> None:
    """A mistyped --filter sent nothing and exited 0 ('sent 0 frames in 0.000 s (3 filtered
    out)'): a bench script took it for a playback. Now an error naming the log's IDs, before
    the bus opens."""
    source = tmp_path / "trace.log"
    source.write_text("(1765620000.000100) vcan0 0A0#01\n(1765620000.001100) vcan0 0A1#02\n"
                      "(1765620000.002100) vcan0 1A0#03\n")
    assert eps_rt_main(["replay", str(source), "--to-bus", "-i", "virtual", "-c",
                        "qa-filter-none", "--speed", "0", "--no-rt", "--filter", "0a00",
                        "--filter", "7ff"]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "error: --filter 0a00 7ff matches none of the 3 frames (their IDs: 0a0, 0a1, 1a0)")
    assert eps_rt_main(["replay", str(source), "--to-bus", "-i", "virtual", "-c",
                        "qa-filter-none", "--speed", "0", "--no-rt", "--filter", "0a0"]) == 0
    assert capsys.readouterr().out.startswith("sent 1 frames")


def test_replay_to_bus_frames_of_a_python_can_log_is_refused(capsys, tmp_path: Path) -> None:
    """--frames tx with a candump .log: the option chooses /can/rx or /can/tx of an MCAP
    log and was ignored without a word, the file's one stream played as it is."""
    source = tmp_path / "trace.log"
    source.write_text("(1765620000.000100) vcan0 0A0#01\n")
    assert eps_rt_main(["replay", str(source), "--to-bus", "-i", "virtual", "-c",
                        "qa-frames-log", "--speed", "0", "--no-rt", "--frames", "tx"]) == 1
    assert _error_line(capsys) == (f"error: --frames chooses the topics of an MCAP log; "
                                   f"{source} is a python-can log, one stream of frames, "
                                   f"played as it is")


@pytest.mark.parametrize(("tool", "args", "argument"), [
    ("eps-sim", ["run", "--log", ""], "--log"),
    ("eps-sim", ["run", "--summary-json", ""], "--summary-json"),
    ("eps-sim", ["run", "--params", ""], "--params"),
    ("eps-sim", ["run", "--scenario", ""], "--scenario"),
    ("eps-design", ["build", "pid", "--out", ""], "--out"),
    ("eps-design", ["build", "pid", "--design", ""], "--design"),
    ("eps-design", ["build", "pid", "--params", ""], "--params"),
    ("eps-design", ["compare", "--out", ""], "--out"),
    ("eps-design", ["compare", "--params", ""], "--params"),
    ("eps-rt", ["bench", "--config", ""], "--config"),
])
def test_an_empty_path_is_a_usage_error_in_the_other_tools_too(capsys, tool: str,
                                                                args: list[str],
                                                                argument: str) -> None:
    """The twins of eps-rt run/report/replay's path_arg (a421214, b729f30): 'eps-sim run
    --log "" --summary-json ""' ran and exited 0 with neither file, 'eps-design build --out
    ""' fell back to controllers/artifacts (the committed artifacts and DEFAULT rewritten),
    'eps-rt bench --config ""' ran on the defaults, and --params/--scenario "" read the
    current folder. Only the parser is run: before the fix these parsed, and nothing ran."""
    from eps_rt.cli import build_parser

    package, subcommands = {"eps-sim": ("bench_sim.cli", ("run",)),
                            "eps-design": ("controllers.cli", ("build", "compare")),
                            "eps-rt": ("eps_rt.cli", ("bench",))}[tool]
    parser = build_parser(tool, "", package, subcommands)
    with pytest.raises(SystemExit) as info:
        parser.parse_args(args)
    assert info.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"{tool} {args[0]}: error: argument {argument}: empty path (an unset variable in a "
        f"script?)")


def test_the_output_file_probe_leaves_a_symlink_and_its_missing_target_as_they_were(
        tmp_path: Path) -> None:
    """check_output_file opens --summary-json (eps-rt run, eps-sim run) or --plot to see that
    it can be written, and removes what it made: with a symlink to a file not yet there it
    removed the link and left an empty target ('eps-sim run --summary-json link.json
    --scenario nosuch' refused, link gone, target.json of 0 bytes)."""
    from eps_rt.cli import check_output_file

    link, target = tmp_path / "link.json", tmp_path / "target.json"
    link.symlink_to(target)
    check_output_file(str(link), "--summary-json")
    assert link.is_symlink() and not target.exists()
    plain = tmp_path / "s.json"
    check_output_file(str(plain), "--summary-json")
    assert not plain.exists()
    plain.write_text("kept")
    check_output_file(str(plain), "--summary-json")
    assert plain.read_text() == "kept"


HUGE = "1" + "0" * 400          # TOML loads an integer of any length


@pytest.mark.parametrize(("text", "line"), [
    (f'[driver_angle]\nkind = "constant"\nvalue = {HUGE}\n',
     "[driver_angle]: 'value' must be a finite number, got an integer of 401 digits, beyond "
     "the float64 range"),
    (f'[rack_force]\nkind = "table"\nt_s = [0.0, 1.0]\nvalues = [0.0, -{HUGE}]\n',
     "[rack_force]: 'values' must hold finite numbers, got an integer of 401 digits, beyond "
     "the float64 range"),
    (f'[rack_force]\nkind = "road"\nrms = 1.0\nn = {HUGE}\n',
     "[rack_force]: 'n' = an integer of 401 digits outside [1, "),
    (f'description = {HUGE}\n',
     ": 'description' must be a string, got an integer of 401 digits"),
])
def test_sim_run_scenario_with_a_huge_integer_is_one_line(capsys, tmp_path: Path, text: str,
                                                          line: str) -> None:
    """A 400-digit integer in a scenario file ended in a traceback (OverflowError from
    math.isfinite) or a refusal of 400 digits in one line; it is now refused, in one
    readable line, by its length."""
    scenario = tmp_path / "huge.toml"
    scenario.write_text('name = "huge"\n' + text)
    assert _sim(["run", "-i", "virtual", "-c", "qa-sim-huge", "--duration", "0.05",
                 "--scenario", str(scenario)]) == 1
    error = _error_line(capsys)
    assert line in error and len(error) < 250, error


@pytest.mark.parametrize(("old", "new", "line"), [
    ("m_rac_kg = 61.0", f"m_rac_kg = {HUGE}",
     "'m_rac_kg' must be finite, got an integer of 401 digits, beyond the float64 range"),
    ('name = "eps_default"', f"name = {HUGE}",
     "'name' must be a string, got an integer of 401 digits"),
])
def test_sim_modes_params_with_a_huge_integer_is_one_line(capsys, tmp_path: Path, old: str,
                                                          new: str, line: str) -> None:
    """The same for a parameter set: a 400-digit mass ended in an OverflowError traceback
    from float(), a 400-digit name in a refusal that printed all its digits."""
    from bench_sim.params import DEFAULT_PARAMS_PATH

    text = Path(DEFAULT_PARAMS_PATH).read_text()
    assert text.count(old) == 1
    params = tmp_path / "huge_params.toml"
    params.write_text(text.replace(old, new))
    assert _sim(["modes", "--params", str(params)]) == 1
    error = _error_line(capsys)
    assert line in error and len(error) < 250, error


@pytest.mark.parametrize("argv", [
    ["eps_rt.cli", "run", "--controller", "pid", "--print-config"],
    ["bench_sim.cli", "modes"],
])
def test_output_into_a_closed_pipe_stops_quietly(argv: list[str]) -> None:
    """'eps-rt run --print-config | head' (the reader gone before the output is written)
    ended in a BrokenPipeError traceback, and a second one from the interpreter's flush at
    exit. It stops quietly with 141 (128 + SIGPIPE, as a shell shows for a C tool)."""
    proc = subprocess.Popen([sys.executable, "-m", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()                            # the reader is gone before any output
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141, err
    assert err == ""


def test_a_broken_pipe_to_a_child_process_is_not_taken_for_closed_output() -> None:
    """run_main took every BrokenPipeError for the reader of its own output gone: one from
    writing to a child process that had exited (eps-rt run writes the log writer's spec into
    its stdin) sent stdout and stderr to /dev/null and ended with 141 and no word, as if
    '| head' had closed the output. Only a closed stdout or stderr is that quiet stop; any
    other broken pipe is the program's failure and shows (the traceback)."""
    script = (
        "import argparse, subprocess, sys\n"
        "from eps_rt.cli import run_main\n"
        "def func(args):\n"
        "    child = subprocess.Popen(['true'], stdin=subprocess.PIPE)\n"
        "    child.wait()                      # its reader is gone: EPIPE, deterministically\n"
        "    print('before the write')\n"
        "    child.stdin.write(b'spec')\n"
        "    child.stdin.flush()\n"
        "parser = argparse.ArgumentParser()\n"
        "parser.add_argument('--debug', action='store_true')\n"
        "parser.set_defaults(func=func)\n"
        "sys.exit(run_main(parser, []))\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    assert proc.stdout == "before the write\n"
    assert proc.stderr.splitlines()[-1] == "BrokenPipeError: [Errno 32] Broken pipe"
