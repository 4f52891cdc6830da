"""A signal during ``eps-rt hil`` is acted on at the next tick, never inside a bus call.

Before, the runner's SIGTERM handler (and Python's SIGINT handler) raised wherever the loop
was. Raised inside python-can's virtual-bus send, it left the channel's queue lock held: the
withdrawal of the reference that follows, and the ECU thread on the same channel, then waited
on it for ever (helper-49 caught a test run hanging so, with gdb). Here the signal comes in the
middle of the runner's 50th send, before its frame goes out: that frame must still arrive,
then the interruption (ReferenceValid = 0 for the tail).
"""

from __future__ import annotations

import os
import signal
import uuid

import can
import pytest
from can.interfaces.virtual import VirtualBus

from eps_rt.codec import Parser
from eps_rt.hil import REFERENCE_ID, HilRunner, Terminated


class _SignalInSend(VirtualBus):
    """A virtual bus whose ``at``-th send delivers ``signum`` to this process before sending."""

    def __init__(self, channel: str, signum: int, at: int) -> None:
        super().__init__(channel=channel)
        self.signum, self.at, self.sends = signum, at, 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sends += 1
        if self.sends == self.at:
            os.kill(os.getpid(), self.signum)    # handled before the next line runs
        super().send(msg, timeout)


@pytest.fixture
def sigint_raises():
    """Python's own SIGINT handler, as in an interactive shell (a background job inherits
    SIGINT ignored)."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


@pytest.mark.parametrize(("signum", "raised"), [(signal.SIGINT, KeyboardInterrupt),
                                                (signal.SIGTERM, Terminated),
                                                (signal.SIGHUP, Terminated)])
def test_the_send_in_progress_completes_and_the_stop_comes_at_the_next_tick(
        sigint_raises, signum: int, raised: type) -> None:
    channel = f"hil-safepoint-{uuid.uuid4().hex}"
    # SIGHUP (the terminal or ssh session closed) killed the runner with the reference still
    # valid on the bus and the log unfinished: it withdraws the reference as SIGTERM does
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM,
                                                     signal.SIGHUP)}
    with can.Bus(interface="virtual", channel=channel) as ecu, \
            _SignalInSend(channel, signum, at=50) as bus:
        runner = HilRunner(bus, "sine_1hz", spin_us=0, tail_s=0.02, settle_s=0.0)
        with pytest.raises(raised) as stop:
            runner.run()
        assert type(stop.value) is raised
        if raised is Terminated:
            assert stop.value.signal_name == signal.Signals(signum).name
        parser = Parser(messages=["EPS_TorqueReference"])
        valid = []
        while (msg := ecu.recv(timeout=0.0)) is not None:
            if msg.arbitration_id == REFERENCE_ID:
                frame = parser.feed(msg, 0)
                assert frame is not None
                valid.append(frame.values["ReferenceValid"])
    # the 50 sends of the manoeuvre, the one the signal came in included, then the tail's 20
    assert valid == [1] * 50 + [0] * 20
    assert {sig: signal.getsignal(sig) for sig in before} == before
