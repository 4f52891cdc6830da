"""Opening the CAN bus of a command line tool the python-can way, with one-line errors.

Every command that talks to a bus (``eps-rt run``, ``hil``, ``replay --to-bus``, ``eps-sim
run``, the scripted peer) opens it here: python-can's ``create_bus_from_namespace`` with its
``-i/-c/-b/--fd`` options, CAN_INTERFACE/CAN_CHANNEL and its config file, but

- every failure (python-can wraps the real reason in an ``argparse.ArgumentError`` that dumps
  the whole namespace) becomes one :class:`~eps_rt.errors.BusError` line naming the interface,
  the channel and the reason; SocketCAN on a kernel without CAN support says so;
- ``udp_multicast`` is refused in a network namespace that has any interface besides ``lo``
  (the host's network): its datagrams and multicast joins would leave the machine. Create a
  namespace of its own for it (``ip netns add``, see DESIGN.md), or set
  ``EPS_RT_ALLOW_UDP_MULTICAST=1`` to use it on a network on purpose.
"""

from __future__ import annotations

import argparse
import configparser
import errno
import json
import logging
import os
import socket
from typing import Any

from eps_rt.errors import BusError

ALLOW_MULTICAST_ENV = "EPS_RT_ALLOW_UDP_MULTICAST"
"""Environment variable that allows ``udp_multicast`` beside other network interfaces."""

_BUS_KEYS = ("interface", "channel", "bitrate", "fd")
NO_INTERFACE = ("cannot open the CAN bus: no interface given (-i/--interface, CAN_INTERFACE "
                "or python-can's config file)")
"""The refusal when no source names an interface (``--print-config`` shows it as null)."""


def resolved_bus_config(args: argparse.Namespace, **defaults: Any) -> dict[str, Any]:
    """The interface and channel python-can will use: flags, then ``defaults``, then its own
    sources (CAN_INTERFACE/CAN_CHANNEL, config file)."""
    import can.util

    given = {k: v for k, v in defaults.items() if v is not None}
    given.update({k: getattr(args, k) for k in _BUS_KEYS if getattr(args, k, None) is not None})
    _can_config_env()  # python-can's own parse would be blamed on the interface
    try:
        config = dict(can.util.load_config(config=given))
    except configparser.Error as error:   # python-can's config file is no INI file
        raise BusError(_config_file_error(error)) from None
    except Exception as error:  # an unknown interface name from the environment or a file
        source = _source("interface", args, defaults)
        if source is None:
            raise BusError(NO_INTERFACE) from None
        raise BusError(f"cannot open the CAN bus: {error}, from {source}") from None
    bitrate = config.get("bitrate")
    if bitrate is not None and (isinstance(bitrate, bool) or not isinstance(bitrate, int)
                                or bitrate <= 0):
        # python-can makes a number of a numeric CAN_BITRATE and passes anything else on
        raise BusError(f"cannot open the CAN bus: bitrate {bitrate!r} from "
                       f"{_source('bitrate', args, defaults)}: not a positive whole number "
                       f"of bit/s")
    return config


_FLAGS = {"interface": "-i/--interface", "bitrate": "-b/--bitrate"}


def _source(key: str, args: argparse.Namespace, defaults: dict[str, Any]) -> str | None:
    """Where python-can took ``key`` (interface or bitrate) from, for a refusal: the flag, the
    ``[bus]`` table, the environment, its config file; None when none of them gives it."""
    import can.util

    if getattr(args, key, None) is not None:
        return _FLAGS[key]
    if defaults.get(key) is not None:
        return "the [bus] table of the config file"
    if os.environ.get(f"CAN_{key.upper()}"):
        return f"CAN_{key.upper()}"
    if key in _can_config_env():
        return "CAN_CONFIG"
    if can.util.load_file_config().get(key):
        return "python-can's config file (" + ", ".join(can.util.CONFIG_FILES) + ")"
    return None


def _can_config_env() -> dict[str, Any]:
    """python-can's ``CAN_CONFIG`` variable: a JSON object of bus settings ({} when unset).

    Raises
    ------
    BusError
        If it is set and not a JSON object.
    """
    text = os.environ.get("CAN_CONFIG")
    if text is None:
        return {}
    try:
        value = json.loads(text)
    except ValueError as error:
        raise BusError(f"cannot open the CAN bus: CAN_CONFIG is not JSON ({error})") from None
    if not isinstance(value, dict):
        raise BusError(f"cannot open the CAN bus: CAN_CONFIG is not a JSON object: {text!r}")
    return value


def _config_file_error(error: configparser.Error) -> str:
    """One line for a python-can config file that configparser cannot read (its message
    spans lines: what, file and line, the offending text)."""
    text = "; ".join(line.strip() for line in str(error).splitlines() if line.strip())
    return f"cannot read python-can's config file: {text}"


def _describe(config: dict[str, Any]) -> str:
    where = ", ".join(f"{k} {config[k]}" for k in ("interface", "channel")
                      if config.get(k) not in (None, ""))
    return where or "python-can's defaults: no interface given (-i, CAN_INTERFACE)"


def describe_bus(bus: Any, args: argparse.Namespace, **defaults: Any) -> str:
    """The open bus for a console line: python-can's ``channel_info`` where the interface sets
    one (``Virtual bus channel x``, ``socketcan channel 'vcan0'``), else the interface and
    channel it was opened with (``udp_multicast`` leaves ``channel_info`` at ``unknown``).

    Parameters
    ----------
    bus : can.BusABC
        Opened by :func:`open_bus` with the same ``args`` and ``defaults``.
    """
    info = str(getattr(bus, "channel_info", "") or "")
    if info and info != "unknown":
        return info
    try:
        return _describe(resolved_bus_config(args, **defaults))
    except BusError:
        return info or "unknown"


def check_network_isolation(interface: Any) -> None:
    """Refuse ``udp_multicast`` where it would talk on a real network.

    Raises
    ------
    BusError
        ``interface`` is ``udp_multicast``, this network namespace has an interface besides
        ``lo`` and ``EPS_RT_ALLOW_UDP_MULTICAST`` is not ``1``.
    """
    if str(interface) != "udp_multicast" or os.environ.get(ALLOW_MULTICAST_ENV) == "1":
        return
    others = [name for _, name in socket.if_nameindex() if name != "lo"]
    if others:
        raise BusError(f"refusing udp_multicast: this network namespace has interfaces "
                       f"besides lo ({', '.join(others)}), so its multicast would leave this "
                       f"machine; run it in a namespace of its own (ip netns add ...; ip netns "
                       f"exec ...) or set {ALLOW_MULTICAST_ENV}=1")


def open_bus(args: argparse.Namespace, **defaults: Any) -> Any:
    """``can.cli.create_bus_from_namespace(args, **defaults)`` with one-line errors.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed with ``can.cli.add_bus_arguments``.
    **defaults
        Bus keys used where no flag set them (e.g. an ``[bus]`` table of a config file).

    Returns
    -------
    can.BusABC

    Raises
    ------
    BusError
        The bus cannot be opened, or ``udp_multicast`` outside a private network namespace.
    """
    import can
    import can.cli

    config = resolved_bus_config(args, **defaults)
    check_network_isolation(config.get("interface"))
    with _CanWarnings() as said:
        try:
            return can.cli.create_bus_from_namespace(args, **defaults)
        except (argparse.ArgumentError, can.CanError, ValueError, OSError,
                ImportError) as error:
            cause = error.__cause__ if isinstance(error, argparse.ArgumentError) else error
            cause = cause or error
            reason = str(cause) or type(cause).__name__
            below = cause.__cause__
            if isinstance(cause, can.CanError) and isinstance(below, OSError):
                # 'could not create or configure socket' (udp_multicast): the OS's reason
                reason += f" ({below.strerror or below})"
            _free_half_made_bus(error)
            said.records[:] = [r for r in said.records      # its __del__: the bus never was
                               if not r.getMessage().endswith("was not properly shut down")]
            reason += _multicast_hint(config)
            if (isinstance(cause, OSError) and cause.errno == errno.EAFNOSUPPORT
                    and config.get("interface") == "socketcan"):
                reason += " (this kernel has no SocketCAN: load the can/vcan modules or use " \
                          "a machine that has them)"
            if said.records:  # what python-can logged on the way, often the real reason
                reason += " (python-can: " + "; ".join(
                    dict.fromkeys(r.getMessage().strip() for r in said.records)) + ")"
            said.records.clear()   # said in the error line: not repeated on stderr
            raise BusError(f"cannot open the CAN bus ({_describe(config)}): {reason}") \
                from error


def _multicast_hint(config: dict[str, Any]) -> str:
    """For udp_multicast on a channel that is an IP address but no multicast group: say so."""
    import ipaddress

    if config.get("interface") != "udp_multicast":
        return ""
    try:
        address = ipaddress.ip_address(str(config.get("channel")))
    except ValueError:
        return ""
    return "" if address.is_multicast else (f": {address} is no multicast group (IPv4 "
                                            f"224.0.0.0/4 or IPv6 ff00::/8, e.g. 239.74.163.2)")


def _free_half_made_bus(error: BaseException) -> None:
    """Drop the tracebacks of ``error``'s chain, so that a bus whose ``__init__`` raised is
    freed now, while python-can's log is still collected: freed later, its ``__del__`` logs
    '... was not properly shut down' as a second line after the refusal."""
    import gc

    seen: set[int] = set()
    todo: list[BaseException | None] = [error]
    while todo:
        e = todo.pop()
        if e is None or id(e) in seen:
            continue
        seen.add(id(e))
        e.__traceback__ = None
        todo += [e.__cause__, e.__context__]
    gc.collect()


class _CanWarnings(logging.Handler):
    """Collect what python-can logs (``can`` logger, warning and above) while a bus opens.

    An interface module that cannot load logs its reason ("Kvaser canlib is unavailable.")
    and then fails with a less telling exception; the refusal puts both on one line. When
    the bus opens, the records are passed on to the ``can`` logger's usual handling.
    """

    def __init__(self) -> None:
        super().__init__(level=logging.WARNING)
        self.records: list[logging.LogRecord] = []
        self._logger = logging.getLogger("can")

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def __enter__(self) -> _CanWarnings:
        self._propagate = self._logger.propagate
        self._logger.addHandler(self)
        self._logger.propagate = False
        return self

    def __exit__(self, *exc: object) -> None:
        self._logger.removeHandler(self)
        self._logger.propagate = self._propagate
        for record in self.records:       # the bus opened: python-can's warnings as ever
            self._logger.handle(record)
