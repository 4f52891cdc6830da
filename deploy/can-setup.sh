#!/bin/sh
# Bring up a CAN interface for eps-rt (as root).
#
#   can-setup.sh vcan0                  a virtual SocketCAN interface (modprobe vcan; created
#                                       if missing); it has no bit rate and no transmit queue
#   can-setup.sh can0 500000            a real adapter at 500 kbit/s (1..1000000 bit/s)
#   can-setup.sh can0 500000 2000000    CAN FD: nominal and data bit rates [bit/s]
#
# Only an interface the kernel lists as CAN (link/can) is touched: anything else (a typo for
# the Ethernet port of the bench PC, say) is refused before it is taken down.
#
# A real adapter gets its bit rate, restart-ms and a transmit queue:
# TXQUEUELEN (default 100 frames): eps-rt sends with timeout 0 and treats "Transmit buffer
#   full" as a bus fault, so the kernel's default of 10 frames is too short for a 1 kHz
#   command plus status on a busy bus.
# RESTART_MS (default 0: no automatic bus-off restart): eps-rt latches FAULT on a bus-off
#   error frame (safety.latch has bus_off by default); restart the interface (and the
#   service) by hand once the cause is found. RESTART_MS=100 lets the kernel restart the
#   controller 100 ms after a bus-off, for a config that does not latch it.
#
# Exit status: 0 done; 2 bad arguments; 1 the interface is missing, is not CAN, or a step
# failed. Every error is one line on stderr.
set -eu

prog=${0##*/}    # as installed: eps-rt-can-setup (deploy/eps-rt.service)
usage="usage: $prog IFACE [BITRATE [DBITRATE]] (vcan*: no bit rate; an adapter: bit/s)"

die() {  # die STATUS MESSAGE
    echo "$prog: $2" >&2
    exit "$1"
}

run() {  # run COMMAND...: its error output folded into one line
    if ! out=$("$@" 2>&1); then
        die 1 "$*: $(printf '%s' "$out" | tr '\n' ' ' | sed 's/ *$//')"
    fi
}

is_count() {
    case "$1" in
    '' | *[!0-9]*) return 1 ;;
    esac
}

within() {  # within VALUE MIN [MAX]: a whole number from MIN (to MAX); 10 digits at most
    is_count "$1" && [ ${#1} -le 10 ] && [ "$1" -ge "$2" ] &&
        { [ -z "${3:-}" ] || [ "$1" -le "$3" ]; }
}

case "${1:-}" in
-h | --help)
    sed -n '2,/^set -eu/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'
    exit 0
    ;;
'')
    die 2 "$usage"
    ;;
-*)
    die 2 "unknown option $1; $usage"
    ;;
esac
[ $# -le 3 ] || die 2 "$# arguments, at most 3; $usage"

IFACE=$1
BITRATE=${2:-}
DBITRATE=${3:-}
TXQUEUELEN=${TXQUEUELEN:-100}
RESTART_MS=${RESTART_MS:-0}

# Checked before the first 'ip': the kernel refuses a bit rate of 0 only after the adapter
# was taken down, and a queue of 0 frames makes every send "Transmit buffer full".
if [ -n "$BITRATE" ] && ! within "$BITRATE" 1 1000000; then
    die 2 "BITRATE '$BITRATE': a whole number of bit/s, 1..1000000 (CAN's nominal bit rate is at most 1 Mbit/s), e.g. 500000"
fi
if [ -n "$DBITRATE" ] && ! within "$DBITRATE" 1; then
    die 2 "DBITRATE '$DBITRATE': a whole number of bit/s, at least 1, e.g. 2000000"
fi
within "$TXQUEUELEN" 1 || die 2 "TXQUEUELEN '$TXQUEUELEN': a whole number of frames, at least 1"
is_count "$RESTART_MS" || die 2 "RESTART_MS '$RESTART_MS': a whole number of ms (0: off)"

# What the kernel says the interface is: line 2 holds the link type, line 3 the kind.
if info=$(ip -details link show dev "$IFACE" 2>/dev/null); then
    link=$(printf '%s\n' "$info" | awk 'NR == 2 { print $1 }')
    kind=$(printf '%s\n' "$info" | awk 'NR == 3 { print $1 }')
    [ "$link" = "link/can" ] || die 1 "$IFACE is not a CAN interface (${link:-no link type}): left as it is"
else
    case "$IFACE" in
    vcan*) kind=new-vcan ;;
    *) die 1 "no interface $IFACE (adapter unplugged or its driver not loaded? 'ip link show' lists them)" ;;
    esac
fi

case "$kind" in
vcan | new-vcan)
    [ -z "$BITRATE" ] || die 2 "$IFACE is a virtual CAN interface: it has no bit rate (give none)"
    if [ "$kind" = new-vcan ]; then
        run modprobe vcan
        run ip link add dev "$IFACE" type vcan
    fi
    run ip link set dev "$IFACE" up
    ;;
can)
    [ -n "$BITRATE" ] || die 2 "$IFACE is a CAN adapter: give its bit rate, e.g. $prog $IFACE 500000"
    run ip link set dev "$IFACE" down
    if [ -n "$DBITRATE" ]; then
        run ip link set dev "$IFACE" type can bitrate "$BITRATE" dbitrate "$DBITRATE" fd on \
            restart-ms "$RESTART_MS"
    else
        run ip link set dev "$IFACE" type can bitrate "$BITRATE" restart-ms "$RESTART_MS"
    fi
    run ip link set dev "$IFACE" txqueuelen "$TXQUEUELEN"
    run ip link set dev "$IFACE" up
    ;;
*)
    die 1 "$IFACE is a CAN link of kind '${kind:-unknown}', neither vcan nor an adapter: left as it is"
    ;;
esac
ip -details link show dev "$IFACE"
