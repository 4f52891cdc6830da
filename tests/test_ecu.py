"""The simulated ECU on a real python-can virtual bus, decoded with the real DBC."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest
from peers import ServicePeer, constant, counting, damper, lockstep_against

from bench_sim.ecu import EcuConfig, SimulatedEcu, make_plant
from bench_sim.faultspec import FaultSpec
from bench_sim.runner import SimStateLog, run_lockstep, run_realtime
from bench_sim.scenarios import load_scenario
from eps_rt.codec import Packer, Parser
from eps_rt.crc import e2e_crc

QUIET = EcuConfig(torque_noise_nm=0.0, torque_resolution_nm=0.0, velocity_noise_radps=0.0,
                  velocity_resolution_radps=0.0)


class Bench:
    """An ECU and a peer (the service's side) on one virtual bus channel."""

    def __init__(self, ecu: SimulatedEcu, channel: str) -> None:
        self.ecu = ecu
        self.ecu_bus = can.Bus(interface="virtual", channel=channel)
        self.peer_bus = can.Bus(interface="virtual", channel=channel)
        self.packer = Packer()
        self.parser = Parser(messages=["EPS_TorqueSensor", "EPS_RotorVelocity", "EPS_RackForce",
                                       "EPS_SteeringAngle", "EPS_VehicleSpeed",
                                       "EPS_TorqueReference"])
        self.received: list[can.Message] = []

    def period(self, command: Callable[[int], can.Message | None]) -> None:
        """One ECU period: frames out, the peer reads them and answers, the ECU advances."""
        for frame in self.ecu.frames():
            self.ecu_bus.send(frame)
        k = self.ecu.period_index
        while (msg := self.peer_bus.recv(timeout=0.0)) is not None:
            self.received.append(msg)
            self.parser.feed(msg, k)
        reply = command(k)
        if reply is not None:
            self.peer_bus.send(reply)
        while (msg := self.ecu_bus.recv(timeout=0.0)) is not None:
            self.ecu.receive(msg)
        self.ecu.advance()
        self.ecu.latch()

    def cmd(self, torque_nm: float, active: int = 1) -> can.Message:
        return self.packer.pack("EPS_MotorTorqueCmd",
                                {"MotorTorqueRequest": torque_nm, "ControlActive": active})

    def close(self) -> None:
        self.ecu_bus.shutdown()
        self.peer_bus.shutdown()


@pytest.fixture
def bench(request: pytest.FixtureRequest):
    made: list[Bench] = []

    def make(ecu: SimulatedEcu | None = None) -> Bench:
        b = Bench(ecu or SimulatedEcu(make_plant(), config=QUIET), f"ecu-{request.node.name}")
        made.append(b)
        return b
    yield make
    for b in made:
        b.close()


def test_sensor_frames_every_period_with_valid_e2e_and_aux_every_10ms(bench) -> None:
    b = bench()
    for _ in range(100):
        b.period(lambda k: None)
    ids = [m.arbitration_id for m in b.received]
    assert ids.count(0x0A0) == 100 and ids.count(0x0A1) == 100
    assert ids.count(0x3A0) == 10 and ids.count(0x3A1) == 10 and ids.count(0x3A2) == 10
    assert 0x0B0 not in ids      # the hold scenario publishes no reference
    for msg in b.received:
        assert msg.data[0] == e2e_crc(msg.arbitration_id, msg.data, 0)
    health = b.parser.health
    assert health["EPS_TorqueSensor"].valid == 100 and health["EPS_TorqueSensor"].rejected == 0
    assert health["EPS_RotorVelocity"].lost_frames == 0


def test_aux_and_reference_frames_once_per_slot_when_periods_are_skipped() -> None:
    """Real time after missed deadlines: the plant advances 3 periods per wake. The 10 ms
    messages and a 10 ms published reference still go out once per 10 ms slot (30 in 300
    periods), each with its counter advancing by one; before, only indices divisible by 10
    sent them (10 of 30 slots: 30 ms gaps)."""
    from bench_sim.scenarios import Scenario, constant

    scenario = Scenario("ref10", "hold, 0.3 Nm reference every 10 ms", constant(0.0),
                        constant(0.0), constant(0.3), reference_period_s=0.01)
    ecu = SimulatedEcu(make_plant(), scenario, QUIET)
    parser = Parser(messages=["EPS_RackForce", "EPS_TorqueReference"])
    counts = {"EPS_RackForce": 0, "EPS_SteeringAngle": 0, "EPS_VehicleSpeed": 0,
              "EPS_TorqueReference": 0}
    ids = {0x3A0: "EPS_RackForce", 0x3A1: "EPS_SteeringAngle", 0x3A2: "EPS_VehicleSpeed",
           0x0B0: "EPS_TorqueReference"}
    while ecu.period_index < 300:
        for msg in ecu.frames():
            if msg.arbitration_id in ids:
                counts[ids[msg.arbitration_id]] += 1
                parser.feed(msg, ecu.period_index)
        ecu.advance(3)
    assert counts == dict.fromkeys(counts, 30)
    for name in ("EPS_RackForce", "EPS_TorqueReference"):
        assert parser.health[name].valid == 30 and parser.health[name].rejected == 0


def test_aux_frames_keep_10_ms_at_an_ecu_rate_that_is_no_multiple_of_100_hz() -> None:
    """eps-sim run --rate 1250: a 10 ms slot is 12.5 periods; the 10 ms messages go at
    periods ceil(12.5 n), 100 in a second (105 before: every 12th period, 104.2 Hz)."""
    ecu = SimulatedEcu(make_plant(), config=EcuConfig(rate_hz=1250.0))
    sent = []
    while ecu.period_index < 1250:
        if any(m.arbitration_id == 0x3A0 for m in ecu.frames()):
            sent.append(ecu.period_index)
        ecu.advance()
    assert len(sent) == 100 and sent[:5] == [0, 13, 25, 38, 50]


def test_no_command_means_no_motor_torque(bench) -> None:
    b = bench()
    for _ in range(200):
        b.period(lambda k: None)
    state = b.ecu.plant.true_state()
    assert state["motor_torque_nm"] == 0.0
    assert b.ecu.stats.timeout_periods == 200
    assert abs(b.parser.latest("EPS_TorqueSensor").values["TorsionBarTorque"]) == 0.0


def test_command_acts_one_period_later_through_the_pt1(bench) -> None:
    b = bench()
    b.period(lambda k: b.cmd(1.0))   # command received in period 0
    assert b.ecu.plant.true_state()["motor_torque_req_nm"] == 0.0   # period 0 ran with none
    b.period(lambda k: b.cmd(1.0))
    assert b.ecu.plant.true_state()["motor_torque_req_nm"] == 1.0
    for _ in range(20):
        b.period(lambda k: b.cmd(1.0))
    tau_s = b.ecu.plant.params.tau_motor_s
    # 21 periods of 1 Nm through a PT1 with time constant tau
    expected = 1.0 - math.exp(-0.021 / tau_s)
    assert b.ecu.plant.motor_torque_nm == pytest.approx(expected, rel=1e-3)


def test_timeout_drops_the_request_to_zero_after_the_configured_time(bench) -> None:
    config = EcuConfig(command_timeout_s=0.005, torque_noise_nm=0.0, velocity_noise_radps=0.0)
    b = bench(SimulatedEcu(make_plant(), config=config))
    applied = []
    for k in range(30):
        b.period(lambda k: b.cmd(0.5) if k < 10 else None)
        applied.append(b.ecu.plant.true_state()["motor_torque_req_nm"])
    # last command received in period 9; its age in period 9 + n is n ms: applied while <= 5 ms
    assert applied[1:15] == [0.5] * 14
    assert applied[15:] == [0.0] * 15


def test_control_active_zero_means_zero_torque(bench) -> None:
    b = bench()
    for _ in range(50):
        b.period(lambda k: b.cmd(2.0, active=0))
    assert b.ecu.plant.motor_torque_nm == 0.0
    assert b.ecu.stats.commands_inactive == 50


def test_corrupt_commands_are_not_applied(bench) -> None:
    b = bench()

    def corrupt(k: int) -> can.Message:
        msg = b.cmd(3.0)
        data = bytearray(msg.data)
        data[0] ^= 0x55
        msg.data = data
        return msg
    for _ in range(5):
        b.period(lambda k: b.cmd(1.0))
    for _ in range(5):
        b.period(corrupt)
    assert b.ecu.plant.true_state()["motor_torque_req_nm"] == 1.0
    assert b.ecu.parser.health["EPS_MotorTorqueCmd"].crc_errors == 5
    assert b.ecu.stats.max_abs_motor_torque_req_nm == 1.0


def test_sensor_noise_and_quantisation() -> None:
    config = EcuConfig(torque_noise_nm=0.01, torque_resolution_nm=0.005,
                       velocity_noise_radps=0.2, velocity_resolution_radps=0.05, seed=7)
    ecu = SimulatedEcu(make_plant(), config=config)
    samples = np.array([ecu.sensor_values() for _ in range(4000)])   # plant at rest: truth 0
    torque, velocity = samples[:, 0], samples[:, 1]
    assert np.allclose(torque / 0.005, np.round(torque / 0.005))
    assert np.allclose(velocity / 0.05, np.round(velocity / 0.05))
    # quantisation adds step^2/12 to the variance
    assert np.std(torque) == pytest.approx(math.sqrt(0.01**2 + 0.005**2 / 12), rel=0.06)
    assert np.std(velocity) == pytest.approx(math.sqrt(0.2**2 + 0.05**2 / 12), rel=0.06)
    assert abs(np.mean(torque)) < 4 * 0.01 / math.sqrt(4000)


def test_saturated_sensor_is_clipped_to_the_dbc_range(bench) -> None:
    b = bench()
    for _ in range(300):     # 10 Nm of motor torque against a driver holding the wheel
        b.period(lambda k: b.cmd(10.0))
    assert b.ecu.plant.torque_nm < -20.0
    assert b.parser.latest("EPS_TorqueSensor").values["TorsionBarTorque"] == -20.0
    assert b.parser.health["EPS_TorqueSensor"].rejected == 0


def test_on_reference_scenario_waits_for_the_supervisor(bench) -> None:
    b = bench(SimulatedEcu(make_plant(), load_scenario("steer_step_20deg"), QUIET))
    for _ in range(50):
        b.period(lambda k: None)
    assert b.ecu.scenario_t_s is None
    assert b.ecu.plant.true_state()["driver_angle_rad"] == 0.0
    ref = b.packer.pack("EPS_TorqueReference",
                        {"SteeringTorqueReference": 0.0, "ReferenceValid": 1})
    b.period(lambda k: ref)        # the reference arrives in period 50: scenario t = 0 there
    for _ in range(110):
        b.period(lambda k: None)
    assert b.ecu.scenario_t_s == pytest.approx(0.111)   # period 50 itself plus 110
    assert b.ecu.plant.true_state()["driver_angle_rad"] == pytest.approx(math.radians(20.0))


def test_scenario_reference_is_published(bench) -> None:
    b = bench(SimulatedEcu(make_plant(), load_scenario("step_1nm_reference"), QUIET))
    for _ in range(200):
        b.period(lambda k: None)
    health = b.parser.health["EPS_TorqueReference"]
    assert health.valid == 200 and health.rejected == 0
    values = [int.from_bytes(m.data[2:4], "little", signed=True) * 0.001
              for m in b.received if m.arbitration_id == 0x0B0]
    # the step_1nm reference: 0 before 0.1 s, 1 Nm from 0.1 s on
    assert values[:100] == [0.0] * 100 and values[100:] == [1.0] * 100


def _lockstep_run(log_path: Path | None = None) -> tuple[list, dict]:
    """0.3 s of rack_force_500n in lockstep against a damper (0.5 Nm/Nm): every frame on
    the bus, and the run's summary."""
    ecu = SimulatedEcu(make_plant(), load_scenario("rack_force_500n"),
                       EcuConfig(seed=1))
    ecu.start_scenario()
    log = SimStateLog(log_path) if log_path else None
    frames = []
    try:
        peer = ServicePeer(damper(0.5))
        with can.Bus(interface="virtual", channel=peer.channel) as sniffer:
            with peer, can.Bus(interface="virtual", channel=peer.channel) as bus:
                result = run_lockstep(ecu, bus, duration_s=0.3, log=log)
            while (msg := sniffer.recv(timeout=0.0)) is not None:
                frames.append((msg.arbitration_id, bytes(msg.data)))
    finally:
        if log:
            log.close()
    return frames, result.summary()


def test_lockstep_log_times_are_when_the_periods_frames_went_out(tmp_path: Path) -> None:
    """In lockstep a period's /sim/state record (and a fault_on event) is stamped before
    its frames reach the service, as in real time, not after the service's command came
    back: the peer notes when it received each period's torque frame, and every record is
    older. Before, each was stamped after the answer (younger than every receipt)."""
    ecu = SimulatedEcu(make_plant(), config=QUIET,
                       faults=(FaultSpec("corrupt_crc", messages=("EPS_RackForce",),
                                         t_start_s=0.0195, t_end_s=0.0295),))
    result, peer = lockstep_against(constant(0.0), ecu, tmp_path / "stamps.mcap")
    received_ns = peer.received_ns
    assert result.lockstep_wait_timeouts == 0 and len(received_ns) == 40
    from mcap.reader import make_reader

    with open(tmp_path / "stamps.mcap", "rb") as handle:
        messages = [(channel_.topic, json.loads(m.data), m.log_time) for _, channel_, m in
                    make_reader(handle).iter_messages(log_time_order=False)]
    states = [log_ns for topic, _, log_ns in messages if topic == "/sim/state"]
    assert len(states) == 40
    assert all(stamp < got for stamp, got in zip(states, received_ns, strict=True))
    (fault_on,) = [log_ns for topic, r, log_ns in messages if r.get("kind") == "fault_on"]
    assert fault_on < received_ns[20]          # period 20: the window's first


def test_lockstep_advances_once_per_command_and_is_deterministic(tmp_path: Path) -> None:
    frames_a, summary = _lockstep_run(tmp_path / "sim.mcap")
    frames_b, _ = _lockstep_run()
    assert summary["periods"] == 300
    assert summary["commands_valid"] == 300
    assert summary["lockstep_wait_timeouts"] == 0
    # the ECU's frames, and the peer's commands, are the same in both runs (how the two
    # streams interleave on the bus depends on thread scheduling)
    for select in (lambda i: i != 0x0A4, lambda i: i == 0x0A4):
        assert [f for f in frames_a if select(f[0])] == [f for f in frames_b if select(f[0])]
    # the rack force step of the scenario shows in EPS_RackForce
    forces = [int.from_bytes(d[2:4], "little", signed=True) for i, d in frames_a if i == 0x3A0]
    assert max(forces) > 300
    from mcap.reader import make_reader

    with open(tmp_path / "sim.mcap", "rb") as handle:
        records = [json.loads(m.data) for _, _, m in make_reader(handle).iter_messages(
            topics=["/sim/state"])]
    assert len(records) == 300
    assert [r["t"] for r in records[:3]] == pytest.approx([0.0, 0.001, 0.002])
    assert {"torque_nm", "rack_force_n", "motor_torque_req_nm",
            "rotor_velocity_radps"} <= set(records[0])
    assert records[-1]["rack_force_n"] == pytest.approx(500.0)


def test_realtime_run_counts_periods_in_simulation_time(tmp_path: Path) -> None:
    ecu = SimulatedEcu(make_plant(), config=QUIET)
    log = SimStateLog(tmp_path / "rt.mcap", every=10, background=True)
    try:
        with ServicePeer(damper(0.5)) as peer, \
                can.Bus(interface="virtual", channel=peer.channel) as bus:
            result = run_realtime(ecu, bus, duration_s=0.2, log=log)
    finally:
        log.close()
    # simulation time is exact whatever the wall clock did (missed deadlines advance the
    # plant by as many periods); how many frames went out depends on the machine's load
    assert result.periods == 200
    assert result.send_lateness.n + result.overruns + 1 >= 200 - 1
    assert result.send_lateness.n == result.wake_lateness.n
    torque_frames_sent = result.send_lateness.n
    assert 1 <= ecu.stats.commands_valid <= torque_frames_sent
    from mcap.reader import make_reader

    with open(tmp_path / "rt.mcap", "rb") as handle:
        n = sum(1 for _ in make_reader(handle).iter_messages(topics=["/sim/state"]))
    assert 0 < n <= 20


def test_log_every_n_keeps_one_state_per_slot_when_periods_are_skipped(tmp_path: Path
                                                                     ) -> None:
    """Real time advances the plant by several periods after a missed deadline; --log-every
    10 must still log one state in each 10-period slot. Before, only an index divisible by
    10 was logged: advancing 3 periods at a time hit one every 30 periods (10 of 30)."""
    ecu = SimulatedEcu(make_plant(), config=QUIET)
    log = SimStateLog(tmp_path / "skip.mcap", every=10)
    while ecu.period_index < 300:
        log.period(ecu, ecu.period_index * 1_000_000)
        ecu.advance(3)
    log.close()
    from mcap.reader import make_reader

    with open(tmp_path / "skip.mcap", "rb") as handle:
        t_s = [json.loads(m.data)["t"] for _, _, m in make_reader(handle).iter_messages(
            topics=["/sim/state"])]
    # the first wake of each slot: 0, 12, 21, 30, ... (indices 0, 3, 6, ... ms)
    slots = [round(t / 0.001) // 10 for t in t_s]
    assert slots == list(range(30))
    assert [round(t / 0.001) for t in t_s[:4]] == [0, 12, 21, 30]


def test_cli_faults_from_the_command_line_and_the_scenario_file_are_injected(
        tmp_path: Path) -> None:
    """eps-sim run --fault (twice) beside a scenario's [[faults]]: each acts on its messages
    in its window of scenario time, as many frames as the window holds (only --fault's
    refusals were run through the command line before). Windows end half a period off the
    grid, so the counts do not hang on a rounding."""
    scenario = tmp_path / "dlc_window.toml"
    scenario.write_text('name = "dlc_window"\ndescription = "hold; wrong DLC 60-80 ms"\n'
                        '[driver_angle]\nkind = "constant"\nvalue = 0.0\n'
                        '[rack_force]\nkind = "constant"\nvalue = 0.0\n'
                        '[[faults]]\nkind = "wrong_dlc"\nt_start_s = 0.0595\n'
                        't_end_s = 0.0795\n')
    summary_path = tmp_path / "summary.json"
    out = subprocess.run(
        [sys.executable, "-m", "bench_sim.cli", "run", "-i", "virtual", "-c", "cli-faults",
         "--lockstep", "--lockstep-timeout-ms", "1", "--duration", "0.1",
         "--scenario", str(scenario), "--fault", "corrupt_crc:window=0.0195-0.0495",
         "--fault", "drop:messages=EPS_RackForce,window=0-0.0995",
         "--summary-json", str(summary_path)],
        capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    injected = json.loads(summary_path.read_text())["faults_injected"]
    # both sensor messages in 30 and 20 periods; EPS_RackForce every 10 ms in 100 ms
    assert injected == {"corrupt_crc": 60, "wrong_dlc": 40, "drop": 10}
    assert "faults injected: {" in out.stderr


def test_cli_lockstep_without_peer_times_out_each_period(tmp_path: Path) -> None:
    summary_path = tmp_path / "summary.json"
    out = subprocess.run(
        [sys.executable, "-m", "bench_sim.cli", "run", "-i", "virtual", "-c", "cli",
         "--lockstep", "--lockstep-timeout-ms", "1", "--duration", "0.03",
         "--summary-json", str(summary_path)],
        capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    summary = json.loads(summary_path.read_text())
    assert summary["periods"] == 30
    assert summary["lockstep_wait_timeouts"] == 30
    assert summary["command_timeout_periods"] == 30
    assert summary["max_abs_motor_torque_req_nm"] == 0.0


@pytest.mark.parametrize(("args", "words"), [
    (["--scenario", "nowhere"], ["unknown scenario", "nowhere"]),
    (["--fault", "explode"], ["unknown fault kind"]),
    (["--duration", "-1"], ["--duration"]),
    (["--model", "detailed", "--params", "/nonexistent.toml"], ["nonexistent"]),
    (["--lockstep", "--lockstep-timeout-ms", "nan"], ["--lockstep-timeout-ms", "nan"]),
    (["--fault", "stuck_sensor:messages=EPS_MotorTorqueCmd"],
     ["EPS_MotorTorqueCmd", "does not send"]),
    (["--fault", "drop:messages=EPS_TorqueReference"],
     ["EPS_TorqueReference", "does not send"]),
    (["--publish-reference"], ["--publish-reference", "hold"]),
])
def test_cli_bad_input_is_one_line(args: list[str], words: list[str]) -> None:
    out = subprocess.run([sys.executable, "-m", "bench_sim.cli", "run", "-i", "virtual",
                          *args], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert "Traceback" not in out.stderr
    lines = [line for line in out.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1
    for word in words:
        assert word in lines[0]


def test_publish_reference_on_a_shipped_name_that_is_also_a_manoeuvre_says_why() -> None:
    # it said "it is for manoeuvre names" of steer_step_20deg, which is one: the shipped file
    # of that name runs instead
    out = subprocess.run([sys.executable, "-m", "bench_sim.cli", "run", "-i", "virtual",
                          "--scenario", "steer_step_20deg", "--publish-reference"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert out.stderr.strip() == (
        "error: --publish-reference: 'steer_step_20deg' runs the shipped scenario file "
        "steer_step_20deg.toml (it takes the name before the manoeuvre), which has no "
        "[reference] to publish; give a file with a [reference] table, or a manoeuvre without "
        "a shipped file (step_1nm, sine_0.2hz, sine_1hz, sine_3hz, frequency_response)")


def test_linear_model_is_the_exact_zero_order_hold_of_the_four_mass_plant() -> None:
    """--model linear (ZohLinearPlant, one matrix step per period) equals the frictionless
    four-mass plant integrated with RK4 at 10 us with the inputs held over each period."""
    from bench_sim.nonlinear import FourMassPlant
    from bench_sim.params import load_params
    from bench_sim.zohplant import ZohLinearPlant

    params = load_params()
    exact, rk4 = make_plant("linear"), FourMassPlant(params, friction=False, dt_s=1e-5)
    assert isinstance(exact, ZohLinearPlant)
    for k in range(300):
        u = (math.sin(0.01 * k), 0.01 * math.cos(0.003 * k), 100.0 * math.sin(0.002 * k))
        exact.advance(1e-3, *u)
        rk4.advance(1e-3, *u)
    a, b = exact.true_state(), rk4.true_state()
    for name in ("torque_nm", "rotor_velocity_radps", "steering_angle_rad", "rack_position_m",
                 "motor_torque_nm", "rack_load_force_n"):
        assert a[name] == pytest.approx(b[name], rel=1e-7, abs=1e-9), name
    exact.reset()
    assert exact.torque_nm == 0.0 and exact.t_s == 0.0


# --------------------------------------------------------------------------------------
# Review of issue 5: the scenario clock, fault lists, a duplicated command in lockstep
# --------------------------------------------------------------------------------------

def test_a_late_started_scenario_keeps_an_exact_time_base(bench) -> None:
    """Started in period 5 (a supervisor's first reference), the scenario's 10 ms drop
    window [0.1, 0.11) hits exactly periods 105..114: scenario time is counted in whole
    periods, so no float difference of two instants moves a window edge by one frame."""
    from bench_sim.faultspec import FaultSpec
    from bench_sim.scenarios import Scenario, constant

    scenario = Scenario("late", "drop window", constant(0.0), constant(0.0),
                        start="on_reference",
                        faults=(FaultSpec("drop", messages=("EPS_TorqueSensor",),
                                          t_start_s=0.1, t_end_s=0.11),))
    b = bench(SimulatedEcu(make_plant(), scenario, QUIET))
    missing = []
    for k in range(140):
        if k == 5:
            b.ecu.start_scenario()
        before = sum(m.arbitration_id == 0x0A0 for m in b.received)
        b.period(lambda k: None)
        if sum(m.arbitration_id == 0x0A0 for m in b.received) == before:
            missing.append(k)
    assert missing == list(range(105, 115))
    assert b.ecu.scenario_t_s == 0.135        # (140 - 5) periods, exactly as 135 * 1 ms


def test_extra_faults_that_clash_with_the_scenarios_are_refused() -> None:
    from bench_sim.faultspec import FaultSpec
    from eps_rt.errors import ConfigError

    scenario = load_scenario("hold")
    scenario = type(scenario)(**{**scenario.__dict__, "faults": (
        FaultSpec("stuck_sensor", value=1.0, t_start_s=1.0, t_end_s=2.0),)})
    with pytest.raises(ConfigError, match="two stuck_sensor faults on EPS_TorqueSensor"):
        SimulatedEcu(make_plant("linear"), scenario, QUIET,
                     faults=(FaultSpec("stuck_sensor", value=2.0, t_start_s=1.5),))


def test_lockstep_a_duplicated_command_does_not_step_the_plant_twice(tmp_path: Path) -> None:
    """The peer answers sensor frame k with command k (k mNm). On sensor frame 21 it first
    sends command 20 again (a late copy: a counter repeat, rejected) and command 21 only
    20 ms later. The copy is not period 21's command: the ECU waits for command 21, so
    period k applies command k - 1 throughout, as without the copy (counting the copy would
    step the plant on and leave every later command one period late)."""
    from mcap.reader import make_reader

    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    result, _ = lockstep_against(counting(late_at=21), ecu, tmp_path / "sim.mcap")
    assert result.lockstep_wait_timeouts == 0
    assert ecu.parser.health["EPS_MotorTorqueCmd"].counter_repeats == 1
    with open(tmp_path / "sim.mcap", "rb") as handle:
        records = [json.loads(m.data) for _, _, m in make_reader(handle).iter_messages(
            topics=["/sim/state"])]
    # each record is logged before its period's step; the request it will apply is the
    # latched command: none in period 0, command k - 1 in period k
    assert len(records) == 40
    assert records[0]["command_timed_out"]
    assert [round(r["command_nm"] * 1000) for r in records[1:]] == list(range(39))


@pytest.mark.parametrize("flag", ["--duration-s", "--amplitude-nm", "--frequency-hz"])
def test_sim_discontinuities_refuses_an_infinite_setting(capsys, tmp_path: Path,
                                                         flag: str) -> None:
    """inf passed '> 0': --duration-s inf ended in an OverflowError traceback, --amplitude-nm
    inf in a report of NaNs."""
    from bench_sim.cli import main

    with pytest.raises(SystemExit) as info:
        main(["discontinuities", "--out", str(tmp_path / "d"), flag, "inf"])
    assert info.value.code == 2
    assert "must be > 0 and finite, got inf" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_a_command_with_a_stale_counter_is_not_applied(bench) -> None:
    """The ECU's E2E check: a command whose AliveCounter repeats the last one (valid CRC,
    new torque) is a stale or replayed frame; the ECU keeps the last valid command, and the
    next command in sequence is applied again."""
    b = bench()
    for _ in range(5):
        b.period(lambda k: b.cmd(1.0))
    stale = b.packer.next_counter("EPS_MotorTorqueCmd") - 1
    for _ in range(3):
        b.period(lambda k: b.packer.pack("EPS_MotorTorqueCmd", {
            "MotorTorqueRequest": 3.0, "ControlActive": 1}, counter=stale))
    assert b.ecu.plant.true_state()["motor_torque_req_nm"] == 1.0
    assert b.ecu.parser.health["EPS_MotorTorqueCmd"].counter_repeats == 3
    b.period(lambda k: b.cmd(2.0))       # counter stale + 1: in sequence again
    b.period(lambda k: b.cmd(2.0))
    assert b.ecu.plant.true_state()["motor_torque_req_nm"] == 2.0
    assert b.ecu.stats.max_abs_motor_torque_req_nm == 2.0


def test_a_command_timeout_shorter_than_a_period_is_refused() -> None:
    """A command is one period old when it acts: at 1 kHz a 0.5 ms timeout forced every
    request to 0 Nm (timeout_periods == periods), silently."""
    from eps_rt.errors import ConfigError

    with pytest.raises(ConfigError, match=r"command_timeout_s = 0.0005 is shorter than one "
                                          r"period \(0.001 s at 1000 Hz\)"):
        EcuConfig(command_timeout_s=0.0005)
    assert EcuConfig(rate_hz=500.0, command_timeout_s=0.002).command_timeout_s == 0.002


@pytest.mark.parametrize(("args", "line"), [
    # the lines named EcuConfig's fields (torque_noise_nm, command_timeout_s), not the flags
    (["--torque-noise", "-1"], "--torque-noise -1.0: must be >= 0 (and finite)"),
    (["--velocity-resolution", "nan"], "--velocity-resolution nan: must be >= 0 (and finite)"),
    # flags of the other mode, taken and never used
    (["--lockstep", "--spin-us", "300"], "--spin-us 300 with --lockstep: the lockstep "
     "simulator keeps no deadlines (it waits for each command), so it spins before none"),
    (["--lockstep-timeout-ms", "5"], "--lockstep-timeout-ms 5 without --lockstep: the "
     "real-time simulator waits for no command"),
    (["--log-every", "10"], "--log-every 10 without --log: there is no log to thin (give "
     "--log FILE.mcap)"),
    (["--spin-us", "5000"], "--spin-us 5000: must be below the period (1000 us): a spin of a "
     "whole period never sleeps"),
    (["--rate", "2000", "--spin-us", "500"], "--spin-us 500: must be below the period (500 "
     "us): a spin of a whole period never sleeps"),
    (["--rate", "500", "--command-timeout-ms", "1.5"],
     "--command-timeout-ms 1.5: shorter than one period (2 ms at --rate 500): no command "
     "would ever act"),
])
def test_cli_ecu_settings_are_refused_by_their_flag_names(capsys, args: list[str],
                                                          line: str) -> None:
    from bench_sim.cli import main as sim_main

    assert sim_main(["run", "-i", "virtual", "-c", "h43-flags", "--duration", "0.01",
                     *args]) == 1
    assert capsys.readouterr().err.strip() == f"error: {line}"


def test_a_reference_period_shorter_than_the_ecu_period_is_refused() -> None:
    # period_s = 0.5 ms at 1 kHz went out once per period: 1 kHz, not the 2 kHz asked for
    from dataclasses import replace

    from bench_sim.ecu import make_plant
    from bench_sim.scenarios import Scenario, constant
    from eps_rt.errors import ConfigError

    scenario = Scenario("ref2k", "", constant(0.0), constant(0.0), constant(1.0),
                        reference_period_s=0.0005)
    with pytest.raises(ConfigError) as info:
        SimulatedEcu(make_plant("linear"), scenario, QUIET)
    assert str(info.value) == (
        "scenario ref2k: [reference] period_s = 0.0005 s is shorter than the ECU period (0.001 "
        "s at 1000 Hz), which sends at most one reference frame per period: give a longer "
        "period_s or a rate of at least 2000 Hz")
    ecu = SimulatedEcu(make_plant("linear"), scenario, replace(QUIET, rate_hz=2000.0))
    sent = []
    for _ in range(10):
        sent += [m.arbitration_id for m in ecu.frames()]
        ecu.advance()
    assert sent.count(0x0B0) == 10     # every 0.5 ms
    # without a period_s (a manoeuvre name, a file without one) a 500 Hz ECU publishes every
    # period, as before, and a 2 kHz one every 1 ms
    for rate_hz, frames in ((500.0, 10), (2000.0, 5)):
        ecu = SimulatedEcu(make_plant("linear"), replace(scenario, reference_period_s=None),
                           replace(QUIET, rate_hz=rate_hz))
        sent = []
        for _ in range(10):
            sent += [m.arbitration_id for m in ecu.frames()]
            ecu.advance()
        assert sent.count(0x0B0) == frames


def test_the_simulator_log_says_when_each_fault_window_opens_and_closes(tmp_path: Path
                                                                        ) -> None:
    """/eps/event of eps-sim's log: scenario_start when an on_reference scenario starts,
    fault_on and fault_off at the edges of each fault's window (scenario time), with the
    hits counted by then: a fault run can be read from the simulator's log alone."""
    from mcap.reader import make_reader

    from bench_sim.faultspec import FaultSpec
    from bench_sim.scenarios import Scenario, constant

    scenario = Scenario("faulty", "two windows", constant(0.0), constant(0.0),
                        start="on_reference",
                        faults=(FaultSpec("drop", messages=("EPS_TorqueSensor",),
                                          t_start_s=0.010, t_end_s=0.015),
                                FaultSpec("bus_silence", t_start_s=0.020, t_end_s=0.022)))
    ecu = SimulatedEcu(make_plant("linear"), scenario, QUIET)
    log = SimStateLog(tmp_path / "sim.mcap", every=10)
    supervisor = Packer()
    channel = "sim-events"
    try:
        with can.Bus(interface="virtual", channel=channel) as bus, \
                can.Bus(interface="virtual", channel=channel) as peer:
            for _ in range(5):              # 5 periods before the supervisor's reference
                run_lockstep(ecu, bus, duration_s=ecu.t_s + 0.001, wait_timeout_s=0.001,
                             log=log)
            peer.send(supervisor.pack("EPS_TorqueReference", {
                "SteeringTorqueReference": 0.0, "ReferenceValid": 1}))
            run_lockstep(ecu, bus, duration_s=0.04, wait_timeout_s=0.001, log=log)
    finally:
        log.close()
    with open(tmp_path / "sim.mcap", "rb") as handle:
        events = [json.loads(m.data) for _, _, m in make_reader(handle).iter_messages(
            topics=["/eps/event"])]
    assert [(e["kind"], round(e["t"], 6)) for e in events] == [
        ("scenario_start", 0.005), ("fault_on", 0.015), ("fault_off", 0.020),
        ("fault_on", 0.025), ("fault_off", 0.027)]
    assert events[1]["detail"] == "drop on EPS_TorqueSensor, rate 1"
    assert events[2]["detail"] == "drop on EPS_TorqueSensor: 5 drop hits so far"
    assert events[3]["detail"].startswith("bus_silence on every message")


@pytest.mark.parametrize("rate_hz", [500.0, 1000.0, 2000.0])
def test_every_shipped_scenario_runs_across_the_supported_loop_rates(rate_hz: float) -> None:
    """The service runs at 500 Hz - 2 kHz, so every shipped scenario must too: the reference
    scenario once said period_s = 0.001, which a 500 Hz ECU refuses (shorter than its period)."""
    from dataclasses import replace

    from bench_sim.scenarios import builtin_scenarios

    for name in builtin_scenarios():
        ecu = SimulatedEcu(make_plant("linear"), load_scenario(name), replace(QUIET,
                                                                              rate_hz=rate_hz))
        sent = []
        for _ in range(10):
            sent += [m.arbitration_id for m in ecu.frames()]
            ecu.advance()
        assert sent.count(0x0A0) == 10, name       # a torque frame every period
