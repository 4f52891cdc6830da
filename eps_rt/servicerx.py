"""The receive side of a service cycle: drain the queue, drop own echoes, keep the newest samples.

:class:`ReceiveSide` is a part of :class:`eps_rt.service.Service` (a base class, not an object
of its own): the 1 kHz cycle reads the samples kept here as the service's own attributes
(``self._torque``, ``self._torque_k``, ...), as it did before this was split out, so the split
adds no attribute lookup or call to the hot path. It owns

- the drain of one cycle (:meth:`ReceiveSide._drain`): everything queued, read with
  ``bus.recv(timeout=0)``; the bus's echoes of the service's own frames dropped
  (:mod:`eps_rt.echo`, udp_multicast); every other frame handed to the logger and checked by
  the codec's :class:`~eps_rt.codec.Parser`; the newest valid, status-OK sample of torque,
  rotor velocity and CAN reference kept with the grid index of the cycle it came in (its age
  in cycles); error frames (bus-off) and ``CanError`` from the receive as fault bits;
- the frames the ``--sync`` loop received while waiting for the sensor frame
  (``_pending_rx``, :mod:`eps_rt.loop`), processed first by the next drain;
- the backlog dropped before the loop starts (:meth:`ReceiveSide.discard_backlog`);
- the receive counters the summary reports (``rx_errors``, ``error_frames``,
  ``backlog_discarded``, the echo filter's ``echoes``).
"""

from __future__ import annotations

import math
import time
from typing import Any

import can

from eps_rt.codec import CAN_ERR_BUSOFF, Parser
from eps_rt.echo import EchoFilter, echoes_own_frames
from eps_rt.safety import Fault
from eps_rt.servicestats import DECODE, LOG, RECEIVE

SENSOR, VELOCITY, REFERENCE = "EPS_TorqueSensor", "EPS_RotorVelocity", "EPS_TorqueReference"
"""The messages the service receives (EPS_TorqueReference only with ``--reference can``)."""
_NAN = math.nan
_pc = time.perf_counter_ns


class ReceiveSide:
    """The receive state of a :class:`~eps_rt.service.Service` and the drain that updates it.

    Uses the service's ``bus``, ``log``, ``log_frames`` and ``phase_ns``
    (:class:`~eps_rt.servicestats.RunStatistics`), set before :meth:`_init_receive`.
    """

    bus: can.BusABC
    log: Any
    log_frames: bool
    phase_ns: list[int]

    def _init_receive(self, parser: Parser) -> None:
        """Set the receive state: no sample yet (NaN, index -1), nothing pending."""
        self.parser = parser
        self.backlog_discarded = 0
        """Frames queued before the real-time loop started, dropped unparsed (`run`)."""
        self.rx_errors = 0
        self.error_frames = 0
        self.echo = EchoFilter() if echoes_own_frames(self.bus) else None
        """Consumes this node's own frames handed back by the bus (udp_multicast); the send
        side registers each frame it sends (``echo.sent``)."""
        self._torque = self._velocity = self._ref = _NAN
        self._torque_k = self._velocity_k = self._ref_k = -1
        """Grid index of the cycle each sample came in (-1: none yet)."""
        self._ref_valid = False
        self._pending_rx: list[can.Message] = []

    def _drain(self, k: int, now_ns: int) -> int:
        """Receive everything queued; update samples; the fault bits seen."""
        faults = 0
        recv = self.bus.recv
        parser = self.parser
        echo = self.echo
        pending, self._pending_rx = self._pending_rx, []
        phase_ns = self.phase_ns
        # one clock read per boundary: each stretch goes to the phase it ends
        t_ns = _pc()
        while True:
            if pending:
                msg = pending.pop(0)
            else:
                try:
                    msg = recv(timeout=0)
                except can.CanError:
                    self.rx_errors += 1
                    faults |= Fault.BUS_ERROR
                    break
                finally:
                    t1_ns = _pc()
                    phase_ns[RECEIVE] += t1_ns - t_ns
                    t_ns = t1_ns
                if msg is None:
                    break
            if echo is not None and echo.is_echo(msg):
                continue
            if self.log_frames:
                self.log.frame(now_ns, msg, False)
                t1_ns = _pc()
                phase_ns[LOG] += t1_ns - t_ns
                t_ns = t1_ns
            if msg.is_error_frame:
                self.error_frames += 1
                if msg.arbitration_id & CAN_ERR_BUSOFF:
                    faults |= Fault.BUS_OFF
                parser.feed(msg, now_ns)
                continue
            frame = parser.feed(msg, now_ns)
            if frame is None:
                t1_ns = _pc()
                phase_ns[DECODE] += t1_ns - t_ns
                t_ns = t1_ns
                continue
            name, values = frame.name, frame.values
            if name == SENSOR:
                if values["TorqueSensorStatus"] == 0:
                    self._torque, self._torque_k = values["TorsionBarTorque"], k
                else:
                    faults |= Fault.SENSOR_STATUS
            elif name == VELOCITY:
                if values["RotorVelocityStatus"] == 0:
                    self._velocity, self._velocity_k = values["RotorVelocity"], k
                else:
                    faults |= Fault.SENSOR_STATUS
            elif name == REFERENCE:
                self._ref, self._ref_k = values["SteeringTorqueReference"], k
                self._ref_valid = values["ReferenceValid"] == 1
            t1_ns = _pc()
            phase_ns[DECODE] += t1_ns - t_ns
            t_ns = t1_ns
        return faults

    def discard_backlog(self, max_frames: int = 100_000) -> int:
        """Drop the frames queued before the loop starts; how many (at most ``max_frames``).

        The ECU sends while the service imports, loads and starts its logger (seconds):
        the first cycle would drain that whole queue (3 ms seen, a missed deadline) and
        take samples from before the run for fresh ones. Dropping them before any frame is
        parsed leaves no counter history, so the first frame of the run is not a jump.
        """
        self._pending_rx.clear()
        recv = self.bus.recv
        count = 0
        while count < max_frames:
            try:
                msg = recv(timeout=0)
            except can.CanError:
                break                           # the first cycle's drain reports it
            if msg is None:
                break
            count += 1
        self.backlog_discarded = count
        return count
