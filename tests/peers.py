"""A scripted service for the simulated ECU's tests: the other end of its virtual bus.

The simulated ECU (:class:`bench_sim.ecu.SimulatedEcu`, run by :mod:`bench_sim.runner`) sends
EPS_TorqueSensor every period and takes the service's EPS_MotorTorqueCmd back. A test that
runs it on a real python-can virtual bus needs something in the service's place; this is
it, so that test_ecu and test_sim_runner do not each carry their own copy.

:class:`ServicePeer` is a thread on a fresh virtual channel of its own that answers each
EPS_TorqueSensor frame it receives (decoded by the real :class:`eps_rt.codec.Parser`, so a
frame the service would refuse gets no answer) with one EPS_MotorTorqueCmd (ControlActive
= 1); what it asks for comes from an *answer* script, ``answer(peer, k, torque_nm)``, called
with the frame's index ``k`` (0, 1, ...) and its TorsionBarTorque, returning the
MotorTorqueRequest [Nm]. A script may send other frames first (``peer.send``) or take its
time (a late answer). The scripts the tests use are below: :func:`constant`,
:func:`damper`, :func:`counting`.

Not :class:`eps_rt.peer.ScriptedEcu`: that one stands in for the ECU (it answers commands
with sensor frames), this one for the service.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from types import TracebackType

import can

from bench_sim.ecu import SimulatedEcu
from bench_sim.runner import RunResult, SimStateLog, run_lockstep
from eps_rt.codec import Packer, Parser

Answer = Callable[["ServicePeer", int, float], float]
"""``answer(peer, k, torque_nm)``: the MotorTorqueRequest [Nm] for torque frame ``k``."""


class ServicePeer:
    """A scripted service answering torque frames on a virtual bus, in a thread.

    Use it as a context manager: entering starts the thread and waits (at most 10 s) until
    its bus is open, so no frame the test sends afterwards is missed; leaving stops and
    joins it, and raises whatever the script raised in the thread.

    Parameters
    ----------
    answer : Answer
        The script (module docstring).
    prefix : str
        Start of the channel's name; a random suffix keeps it apart from every other
        test's channel (virtual channels are global to the process).

    Attributes
    ----------
    channel : str
        The virtual channel: open the ECU's bus on it.
    received_ns : list[int]
        ``time.monotonic_ns()`` at the receipt of each torque frame, before it is answered.
    last : can.Message or None
        The last EPS_MotorTorqueCmd sent.
    packer : eps_rt.codec.Packer
        The peer's packer (its counters and CRCs), for frames a script sends itself.
    """

    def __init__(self, answer: Answer, prefix: str = "service-peer") -> None:
        self.answer = answer
        self.channel = f"{prefix}-{uuid.uuid4().hex[:8]}"
        self.received_ns: list[int] = []
        self.last: can.Message | None = None
        self.packer = Packer()
        self._bus: can.BusABC | None = None
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True, name=self.channel)

    def send(self, msg: can.Message) -> None:
        """Send ``msg`` on the peer's bus (from a script)."""
        assert self._bus is not None
        self._bus.send(msg)

    def command(self, torque_nm: float) -> can.Message:
        """Pack an EPS_MotorTorqueCmd of ``torque_nm`` with ControlActive = 1."""
        return self.packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": torque_nm,
                                                       "ControlActive": 1})

    def _run(self) -> None:
        parser = Parser(messages=["EPS_TorqueSensor"])
        try:
            with can.Bus(interface="virtual", channel=self.channel) as bus:
                self._bus = bus
                self._ready.set()
                k = 0
                while not self._stop.is_set():
                    msg = bus.recv(timeout=0.05)
                    if msg is None:
                        continue
                    now_ns = time.monotonic_ns()
                    frame = parser.feed(msg, 0)
                    if frame is None:
                        continue
                    self.received_ns.append(now_ns)
                    torque_nm = self.answer(self, k, frame.values["TorsionBarTorque"])
                    self.last = self.command(torque_nm)
                    bus.send(self.last)
                    k += 1
        except BaseException as error:  # handed to the test in __exit__
            self._error = error
        finally:
            self._ready.set()

    def __enter__(self) -> ServicePeer:
        self._thread.start()
        assert self._ready.wait(timeout=10), "the service peer's bus did not open in 10 s"
        if self._error is not None:
            raise self._error
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        if self._error is not None and error is None:
            raise self._error


def constant(torque_nm: float) -> Answer:
    """Every torque frame answered with ``torque_nm``."""
    return lambda peer, k, torque: torque_nm


def damper(gain: float, limit_nm: float = 4.0) -> Answer:
    """Each torque frame answered with ``-gain * torque``, held within +-``limit_nm``."""
    return lambda peer, k, torque: max(-limit_nm, min(limit_nm, -gain * torque))


def counting(late_at: int | None = None,
             before_late: Iterable[tuple[str, Mapping[str, float]]] = (),
             late_s: float = 0.02) -> Answer:
    """Torque frame ``k`` answered with command ``k`` (k mNm). At frame ``late_at`` the peer
    first sends the previous command again (a copy, not this frame's answer), then each
    ``(message name, signals)`` of ``before_late``, and command ``k`` only ``late_s`` later."""
    before_late = tuple(before_late)

    def answer(peer: ServicePeer, k: int, torque_nm: float) -> float:
        if k == late_at:
            assert peer.last is not None
            peer.send(peer.last)
            for name, signals in before_late:
                peer.send(peer.packer.pack(name, dict(signals)))
            time.sleep(late_s)
        return 0.001 * k

    return answer


def lockstep_against(answer: Answer, ecu: SimulatedEcu, log_path: Path, *,
                     duration_s: float = 0.04) -> tuple[RunResult, ServicePeer]:
    """``duration_s`` (40 periods) of ``ecu`` in lockstep against a :class:`ServicePeer`
    running ``answer``, logged to ``log_path``; the peer is stopped and the log closed
    whatever happens. The wait for each command is 5 s: long on any machine, and no test
    here measures it."""
    log = SimStateLog(log_path)
    try:
        with ServicePeer(answer) as peer, \
                can.Bus(interface="virtual", channel=peer.channel) as bus:
            result = run_lockstep(ecu, bus, duration_s=duration_s, wait_timeout_s=5.0, log=log)
    finally:
        log.close()
    return result, peer
