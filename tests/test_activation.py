"""Activation at rest: the service arms on a reference while the plant has stood still.

The executor's bumpless start (``eps_rt.executor.bumpless_state``) must not read one noisy
sensor sample as a steady error: with hinf_modified's near-integrator that loaded the state of
a 1.9 Nm command, and every activation at rest bumped the torque by 0.27-0.50 Nm on the
simulated bench (in lockstep and in real time), while an activation at t = 0, on exactly
zero torque, did not. Closed loop in lockstep: the simulated ECU (nonlinear four-mass model,
sensor noise) and the service on python-can's virtual bus, the reference 0 Nm from CAN.
"""

from __future__ import annotations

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


@pytest.mark.parametrize("name", ARTIFACTS)
def test_a_restart_on_a_noisy_sample_starts_from_rest(name: str) -> None:
    """Reset on one sample of sensor noise (5 mNm, 0.05 rad/s, 1 sigma), then inputs of a
    loop at rest on its reference: the command stays at the noise's direct-feedthrough
    level. With the steady state of the sample itself, hinf_modified wandered to 1.45 Nm
    within 0.3 s and lqg to 0.078 Nm."""
    artifact = load_artifact(name)
    executor = ControllerExecutor(artifact, torque_limit_nm=4.0, rate_limit_nm_per_s=1000.0)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(5):
        executor.reset(0.0, rng.normal() * 0.005, rng.normal() * 0.05, motor_torque_nm=0.0)
        worst = max(worst, *(abs(executor.step(0.0, 0.0, 0.0)) for _ in range(300)))
    assert worst <= (0.005 if name.startswith("hinf_modified") else 0.05)
