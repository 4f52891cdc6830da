#!/bin/sh
# PID 1 of the eps-rt SocketCAN test VM (deploy/vm/run_socketcan_tests.py boots it).
#
# The guest's root is the host's root, read-only over virtio-9p: this script lives in the
# checkout (not in /tmp, which gets a tmpfs below), writes only to tmpfs, runs the job file the
# runner wrote (its path is the kernel argument eps_job=...), and powers off through sysrq, so
# qemu (-no-reboot) exits. Everything reaches the host through the serial console.
PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
export PATH

mount -t proc proc /proc 2>/dev/null
mount -t sysfs sysfs /sys 2>/dev/null
mount -t devtmpfs devtmpfs /dev 2>/dev/null
mkdir -p /dev/pts 2>/dev/null
mount -t devpts devpts /dev/pts 2>/dev/null
mkdir -p /dev/shm
# A checkout under /tmp (eps_repo=PATH, e.g. a CI clone) would vanish under the tmpfs: keep
# the host's /tmp reachable under /run first, then bind the checkout back to its own path.
repo="${eps_repo:-}"
mount -t tmpfs -o mode=1777 tmpfs /run || echo "eps-vm: cannot mount tmpfs on /run"
case "$repo" in
    /tmp/*) mkdir -p /run/host-tmp && mount --bind /tmp /run/host-tmp ;;
esac
for dir in /tmp /mnt /dev/shm; do
    mount -t tmpfs -o mode=1777 tmpfs "$dir" || echo "eps-vm: cannot mount tmpfs on $dir"
done
case "$repo" in
    /tmp/*) mkdir -p "$repo" && mount --bind "/run/host-tmp/${repo#/tmp/}" "$repo" \
                || echo "eps-vm: cannot make $repo visible in the guest" ;;
esac
# Without this a hung guest would keep qemu alive until the host-side timeout.
echo 1 > /proc/sys/kernel/sysrq

poweroff_now() {
    sync
    echo o > /proc/sysrq-trigger
    # PID 1 must not exit before the power-off completes (the kernel would panic)
    while true; do sleep 1; done
}

# The job file's path arrives as the kernel argument eps_job=PATH (in init's environment).
job="${eps_job:-}"
if [ -z "$job" ] || [ ! -r "$job" ]; then
    echo "=== EPS-VM-BEGIN ==="
    echo "eps-vm: no readable job file (eps_job='$job')"
    echo "=== EPS-VM-END rc=97 ==="
    poweroff_now
fi

# Watchdog: power off whatever happens after the job's time budget.
( sleep "${eps_timeout_s:-600}"; echo "=== EPS-VM-END rc=98 (guest watchdog) ==="; poweroff_now ) &

ip link set lo up
modprobe can 2>&1
modprobe can_raw 2>&1
modprobe vcan 2>&1
ip link add dev vcan0 type vcan 2>&1
ip link set up vcan0 2>&1

export HOME=/tmp
export PYTHONDONTWRITEBYTECODE=1
export PYTHONPYCACHEPREFIX=/tmp/pycache
export MPLCONFIGDIR=/tmp/mpl
export EPS_RT_IN_VM=1

echo "=== EPS-VM-BEGIN ==="
ip -details link show vcan0 2>&1
sh "$job"
rc=$?
echo "=== EPS-VM-END rc=$rc ==="
poweroff_now
