#!/bin/sh
# Bring up a CAN interface for eps-rt.
#
#   can-setup.sh vcan0                  a virtual SocketCAN interface (modprobe vcan)
#   can-setup.sh can0 500000            a real adapter at 500 kbit/s
#   can-setup.sh can0 500000 2000000    CAN FD: nominal and data bit rates
#
# TXQUEUELEN (default 100) is the kernel's transmit queue: eps-rt sends with timeout 0 and
# treats "Transmit buffer full" as a bus fault, so the default of 10 frames is too short for
# a 1 kHz command plus status on a busy bus. No automatic bus-off restart is configured:
# eps-rt latches FAULT on a bus-off error frame; restart the interface (and the service)
# by hand once the cause is found (RESTART_MS=100 enables the kernel's restart anyway).
set -eu

IFACE=${1:?usage: can-setup.sh IFACE [BITRATE [DBITRATE]]}
BITRATE=${2:-}
DBITRATE=${3:-}
TXQUEUELEN=${TXQUEUELEN:-100}
RESTART_MS=${RESTART_MS:-0}

case "$IFACE" in
vcan*)
    modprobe vcan
    ip link show "$IFACE" >/dev/null 2>&1 || ip link add dev "$IFACE" type vcan
    ip link set "$IFACE" txqueuelen "$TXQUEUELEN"
    ip link set up "$IFACE"
    ;;
*)
    if [ -z "$BITRATE" ]; then
        echo "can-setup.sh: a real interface needs a bit rate, e.g. can-setup.sh $IFACE 500000" >&2
        exit 2
    fi
    ip link set "$IFACE" down 2>/dev/null || true
    if [ -n "$DBITRATE" ]; then
        ip link set "$IFACE" type can bitrate "$BITRATE" dbitrate "$DBITRATE" fd on \
            restart-ms "$RESTART_MS"
    else
        ip link set "$IFACE" type can bitrate "$BITRATE" restart-ms "$RESTART_MS"
    fi
    ip link set "$IFACE" txqueuelen "$TXQUEUELEN"
    ip link set up "$IFACE"
    ;;
esac
ip -details link show "$IFACE"
