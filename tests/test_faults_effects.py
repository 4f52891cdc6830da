"""Each fault kind's documented effect frame by frame, with hand-computed counters.

Written for hand mutations of bench_sim/faults.py that test_faults let through: the counter
a freeze_counter hit repeats, the count of a frame two faults of one kind hit, ..."""

from __future__ import annotations

import itertools

import can
import pytest

from bench_sim.faults import FaultInjector
from bench_sim.faultspec import FaultSpec
from eps_rt.codec import Packer, Parser

PERIOD_S = 0.001


def _send(specs: list[FaultSpec], n: int, seed: int = 0) -> tuple[list[can.Message],
                                                                   FaultInjector]:
    """``n`` EPS_TorqueSensor frames (one per ms, value 1 mNm per ms) through the faults."""
    injector, packer = FaultInjector(tuple(specs), seed=seed), Packer()
    out: list[can.Message] = []
    for k in range(n):
        t_s = k * PERIOD_S
        out += injector.transmit("EPS_TorqueSensor",
                                 {"TorsionBarTorque": 0.001 * k, "TorqueSensorStatus": 0},
                                 t_s, packer)
        out += injector.due(t_s)
    return out, injector


def _counter(msg: can.Message) -> int:
    return msg.data[1] & 0x0F


def test_a_freeze_counter_hit_at_a_rate_repeats_the_counter_of_the_frame_before_it() -> None:
    """One hit (rate 0.999 in a 1 ms window, seed 0 draws it) on frame 10: frame 10 carries
    frame 9's counter 9, frame 11 goes on with 10 (the sender's counter did not advance)."""
    frames, injector = _send([FaultSpec("freeze_counter", rate=0.999, t_start_s=0.010,
                                        t_end_s=0.011)], 14)
    assert injector.counts["freeze_counter"] == 1
    assert [_counter(m) for m in frames] == [*range(10), 9, 10, 11, 12]


def test_freeze_counter_hits_at_a_rate_repeat_across_the_counter_wrap() -> None:
    """Every frame either continues (+1 mod 16) or repeats the one before; a hit where the
    sender's next counter is 0 repeats 15 (from frame 1 on: frame 0 has none before it)."""
    frames, injector = _send([FaultSpec("freeze_counter", rate=0.5, t_start_s=0.001,
                                        t_end_s=1.0)], 400, seed=2)
    counters = [_counter(m) for m in frames]
    repeats = 0
    wrap_repeats = 0
    for before, now in itertools.pairwise(counters):
        assert now in (before, (before + 1) % 16)
        repeats += now == before
        wrap_repeats += now == before == 15
    assert repeats == injector.counts["freeze_counter"]
    assert wrap_repeats > 0


def test_two_overlapping_stuck_sensor_faults_count_each_frame_once() -> None:
    """Windows 10-20 ms and 15-25 ms of equal settings: 15 frames are stuck, counted 15."""
    frames, injector = _send([FaultSpec("stuck_sensor", t_start_s=0.010, t_end_s=0.020),
                              FaultSpec("stuck_sensor", t_start_s=0.015, t_end_s=0.025)], 30)
    parser = Parser(messages=["EPS_TorqueSensor"])
    values = [parser.feed(m, k).values["TorsionBarTorque"] for k, m in enumerate(frames)]
    assert values[10:15] == [pytest.approx(0.010)] * 5
    assert injector.counts["stuck_sensor"] == 15


def test_a_frame_held_by_reorder_leaves_after_the_next_frame_even_a_corrupted_one() -> None:
    """reorder on frame 16, corrupt_crc on frame 17: 17 (bad CRC) goes out, then 16."""
    frames, _ = _send([FaultSpec("reorder", t_start_s=0.016, t_end_s=0.017),
                       FaultSpec("corrupt_crc", t_start_s=0.017, t_end_s=0.018)], 20)
    assert [_counter(m) for m in frames[14:20]] == [14, 15, 1, 0, 2, 3]
    parser = Parser(messages=["EPS_TorqueSensor"])
    assert parser.feed(frames[16], 0) is None      # 17: the corrupted one
    assert parser.health["EPS_TorqueSensor"].crc_errors == 1


def test_delayed_frames_due_together_leave_in_the_order_they_were_sent() -> None:
    """Torque then velocity frame, both delayed 2 ms at 5 ms: at 7 ms torque first."""
    injector, packer = FaultInjector((FaultSpec("delay", delay_s=0.002, t_start_s=0.005,
                                                t_end_s=0.006),)), Packer()
    messages = {"EPS_TorqueSensor": {"TorsionBarTorque": 0.0, "TorqueSensorStatus": 0},
                "EPS_RotorVelocity": {"RotorVelocity": 0.0, "RotorVelocityStatus": 0}}
    ids = {name: packer.frame_id(name) for name in messages}
    released = []
    for k in range(10):
        t_s = k * PERIOD_S
        for name, values in messages.items():
            injector.transmit(name, values, t_s, packer)
        released.append([m.arbitration_id for m in injector.due(t_s)])
    assert released[7] == [ids["EPS_TorqueSensor"], ids["EPS_RotorVelocity"]]
    assert [k for k, r in enumerate(released) if r] == [7]


def test_a_command_line_fault_names_several_messages_with_plus() -> None:
    from bench_sim.faultspec import parse_fault

    spec = parse_fault("drop:messages=EPS_TorqueSensor+EPS_RackForce,rate=0.5")
    assert spec.messages == ("EPS_TorqueSensor", "EPS_RackForce")
    frames, injector = _send([spec], 10)
    assert injector.counts["drop"] + len(frames) == 10


def test_a_stuck_sensor_at_its_onset_overlapping_one_at_a_value_says_why() -> None:
    from bench_sim.faultspec import specs_from_list
    from eps_rt.errors import ConfigError

    with pytest.raises(ConfigError, match=r"faults\[0\] and faults\[1\]: two stuck_sensor "
                                          r"faults on EPS_TorqueSensor overlap in \[1, 2\) s "
                                          r"\(each freezes its own onset value;"):
        specs_from_list([{"kind": "stuck_sensor", "value": 2.5, "t_start_s": 0.0,
                          "t_end_s": 2.0},
                         {"kind": "stuck_sensor", "t_start_s": 1.0, "t_end_s": 3.0}], "s.toml")
