"""Own-frame echoes: recognise the frames a bus hands back to the node that sent them.

python-can's ``udp_multicast`` interface loops every datagram back to its sender (the
multicast loopback that lets processes on one host hear each other, and python-can does not
implement ``receive_own_messages=False`` for it), so a node on it receives each of its own
frames once more. On SocketCAN and the virtual bus no echo arrives, unless the bus was
opened with ``receive_own_messages=True``, and then each sent frame comes back. An echo is
not traffic from another node: it must not be logged as ``/can/rx`` (a replay to the bus
would send the node's own commands again), nor parsed, nor counted as bus health.
:class:`EchoFilter` remembers the last frames sent (ID and payload; the payload carries
AliveCounter and CRC, so it is unique within 16 frames of one message) and consumes each
echo once; a frame with one of the node's IDs but another payload is another node's and
passes.
"""

from __future__ import annotations

from collections import deque

import can

ECHOING_INTERFACES = ("UdpMulticastBus",)
"""python-can bus classes that hand a node its own frames back."""


def echoes_own_frames(bus: can.BusABC) -> bool:
    """Whether ``bus`` returns the frames it sent to its own ``recv``: always on
    ``udp_multicast``; on the virtual bus and SocketCAN when it was opened with
    ``receive_own_messages=True`` (python-can's ``--bus-kwargs``, or its config file)."""
    kind = type(bus).__name__
    if kind in ECHOING_INTERFACES:
        return True
    if kind == "VirtualBus":
        return bool(getattr(bus, "receive_own_messages", False))
    if kind == "SocketcanBus":
        from can.interfaces.socketcan import constants

        try:                            # the option python-can set on the socket
            return bool(bus.socket.getsockopt(constants.SOL_CAN_RAW,
                                              constants.CAN_RAW_RECV_OWN_MSGS))
        except (AttributeError, OSError):
            return False
    return False


class EchoFilter:
    """Consume the echoes of frames this node sent.

    Parameters
    ----------
    depth : int
        Frames remembered [frames]; an echo older than ``depth`` later sends is not
        recognised (on a loopback the echo arrives within the next receive).

    Attributes
    ----------
    echoes : int
        Echoes consumed so far.
    """

    def __init__(self, depth: int = 64) -> None:
        self._order: deque[tuple[int, bytes]] = deque()
        self._pending: dict[tuple[int, bytes], int] = {}
        self.depth = depth
        self.echoes = 0

    def sent(self, msg: can.Message) -> None:
        """Remember a frame that was sent (call after a successful ``bus.send``)."""
        key = (msg.arbitration_id, bytes(msg.data))
        self._order.append(key)
        self._pending[key] = self._pending.get(key, 0) + 1
        if len(self._order) > self.depth:
            self._forget(self._order.popleft())

    def is_echo(self, msg: can.Message) -> bool:
        """True, and the echo consumed, when ``msg`` is one of this node's frames."""
        if not self._pending:
            return False
        key = (msg.arbitration_id, bytes(msg.data))
        if key not in self._pending:
            return False
        self._forget(key)
        self._order.remove(key)
        self.echoes += 1
        return True

    def _forget(self, key: tuple[int, bytes]) -> None:
        left = self._pending[key] - 1
        if left:
            self._pending[key] = left
        else:
            del self._pending[key]
