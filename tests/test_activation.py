"""Arming and re-arming: the executor's bumpless start (``eps_rt.executor.bumpless_state``).

Two ways it failed, each measured on the simulated bench:
- reading one noisy sensor sample as a steady error: with hinf_modified's near-integrator that
  loaded the state of a 1.9 Nm command, and every activation at rest bumped the torque by
  0.27-0.50 Nm (an activation at t = 0 on exactly zero torque did not), and re-arming inside
  a 1 Nm step drove the torque to 15.4 Nm;
- setting every mode as if the error were zero instead (5cabd8b): then pid's and cascade's
  derivative filters kicked at a re-arm inside the step, the torque swinging to -0.85 and
  -0.89 Nm from 0.67.
Closed loops: the simulated ECU and the service in lockstep on python-can's virtual bus, and
the executor on the nonlinear four-mass plant with one sample of delay.
"""

from __future__ import annotations

import math
import time

import can
import numpy as np
import pytest

from bench_sim.ecu import EcuConfig, SimulatedEcu, make_plant
from bench_sim.scenarios import load_scenario
from eps_rt.artifact import load_artifact
from eps_rt.codec import Packer
from eps_rt.config import load_config
from eps_rt.executor import ControllerExecutor
from eps_rt.service import Service

ARTIFACTS = ["hinf_modified", "hinf_modified_fc", "hinf_sksT", "lqg", "pid", "cascade"]


def _activation_at_rest(rest_s: float, seed: int, after_s: float = 0.5) -> np.ndarray:
    """Torque [Nm] measured in the ``after_s`` after the service armed, the plant having
    stood ``rest_s`` with the service in INIT (no reference yet)."""
    config = load_config({"service.reference": "can", "rt.sched_fifo": False, "rt.cpu": -2,
                          "rt.mlockall": False, "rt.timer_slack_ns": 0,
                          "rt.gc_freeze": False}, env={})
    artifact = load_artifact(config["service.controller"], expected_dt_s=config.dt_s)
    ecu = SimulatedEcu(make_plant("nonlinear"), load_scenario("hold"), EcuConfig(seed=seed))
    channel = f"activation-{time.monotonic_ns()}"
    service_bus, bench_bus = (can.Bus(interface="virtual", channel=channel,
                                      receive_own_messages=False) for _ in range(2))
    packer = Packer()
    torque = []
    try:
        service = Service(config, service_bus, artifact)
        for k in range(round((rest_s + after_s) / config.dt_s)):
            for frame in ecu.frames():
                bench_bus.send(frame)
            if k * config.dt_s >= rest_s - 1e-12:
                bench_bus.send(packer.pack("EPS_TorqueReference", {
                    "SteeringTorqueReference": 0.0, "ReferenceValid": 1}))
            record = service.cycle(k * config.period_ns, k, k * config.period_ns)
            while (msg := bench_bus.recv(timeout=0.0)) is not None:
                ecu.receive(msg)
            ecu.advance()
            ecu.latch()
            if k * config.dt_s >= rest_s - 1e-12:
                assert record.state.name == "ACTIVE"
                torque.append(record.torque_nm)
    finally:
        service_bus.shutdown()
        bench_bus.shutdown()
    return np.asarray(torque)


@pytest.mark.parametrize("seed", [0, 3])
def test_arming_at_rest_does_not_bump_the_torque(seed: int) -> None:
    """Armed after 2 s at rest: the torque stays at the noise level (5 mNm quantisation,
    5 mNm noise); it rose to 0.275 Nm within 0.1 s with the steady state of the first
    sample, and the same loop armed at t = 0 stays within 15 mNm. Seeds 0 and 3 arm on a
    torque sample of +5 and -5 mNm; seeds 1 and 2 on one quantised to exactly 0, where the
    old bumpless start gave no bump either (0.020 Nm), so they would test nothing."""
    torque = _activation_at_rest(2.0, seed)
    assert np.max(np.abs(torque)) <= 0.03


def test_a_restart_on_a_noisy_sample_does_not_load_the_integrator() -> None:
    """Reset on one sample of sensor noise (5 mNm, 0.05 rad/s, 1 sigma), then the inputs of a
    loop at rest on its reference: hinf_modified's command stays at the noise level (13.6 mNm
    measured); with the steady state of the sample in its near-integrator it wandered to
    1.45 Nm within 0.3 s."""
    artifact = load_artifact("hinf_modified")
    executor = ControllerExecutor(artifact, torque_limit_nm=4.0, rate_limit_nm_per_s=1000.0)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(5):
        executor.reset(0.0, rng.normal() * 0.005, rng.normal() * 0.05, motor_torque_nm=0.0)
        worst = max(worst, *(abs(executor.step(0.0, 0.0, 0.0)) for _ in range(300)))
    assert worst <= 0.03


def _rearm_in_a_step(name: str) -> tuple[float, np.ndarray]:
    """A 1 Nm step at 0.1 s on the nonlinear four-mass plant; at 0.5 s the command ramps to
    0 at 10 Nm/s (a stop), and at 0.9 s the executor re-arms on the inputs of that instant
    (torque about 0.67 Nm, rotor moving) at 0 Nm, as the core does. The torque at the re-arm
    and the torque from it to 1.5 s [Nm]."""
    artifact = load_artifact(name)
    executor = ControllerExecutor(artifact, torque_limit_nm=4.0, rate_limit_nm_per_s=1000.0)
    plant = make_plant("nonlinear")
    plant.reset()
    dt_s = artifact.dt_s
    executor.reset(0.0, 0.0, 0.0, 0.0)
    applied, torque, at_rearm = 0.0, [], 0.0
    for k in range(round(1.5 / dt_s)):
        r = 0.0 if k < 100 else 1.0
        y, w = plant.torque_nm, plant.rotor_velocity_radps
        if 500 <= k < 900:
            command = math.copysign(max(abs(applied) - 0.01, 0.0), applied)
        else:
            if k == 900:
                at_rearm = y
                executor.reset(r, y, w, motor_torque_nm=applied)
            command = executor.step(r, y, w)
        if k >= 900:
            torque.append(y)
        plant.advance(dt_s, applied, 0.0, 0.0)
        applied = command
    return at_rearm, np.asarray(torque)


@pytest.mark.parametrize("name", ARTIFACTS)
def test_rearming_inside_a_step_neither_kicks_nor_runs_away(name: str) -> None:
    """Re-armed at about 0.67 Nm of a 1 Nm step: the torque goes on towards the reference,
    never more than 0.1 Nm the wrong way (Table 2's overshoot as the scale) nor more than
    0.2 Nm beyond it. Measured: at most 0.09 Nm back (hinf_modified_fc) and 0.17 Nm over.
    Before, hinf_modified ran away to 15.4 Nm, and with every mode at zero error pid and
    cascade swung to -0.85 and -0.89 Nm."""
    at_rearm, torque = _rearm_in_a_step(name)
    assert 0.6 < at_rearm < 0.75
    assert torque.min() >= at_rearm - 0.1
    assert torque.max() <= 1.2
