#!/usr/bin/env python3
"""Run the tests marked ``socketcan`` on a real vcan0 inside a qemu VM.

The host kernel of the development machine has no CAN. This runner boots the installed Debian
kernel under qemu (TCG), with the host's root file system mounted read-only over virtio-9p, so
the guest sees this very checkout and its virtual environment. The guest's init
(``guest_init.sh``) loads ``vcan``, brings ``vcan0`` up, runs ``python -m pytest -m socketcan``
against the checkout and prints the output between ``=== EPS-VM-BEGIN ===`` and
``=== EPS-VM-END rc=N ===`` on the serial console, then powers off.

Usage::

    python deploy/vm/run_socketcan_tests.py                 # all socketcan tests
    python deploy/vm/run_socketcan_tests.py -- -k candump   # extra pytest arguments

Exit status: the in-VM pytest's exit status (0-5); 75 when the VM could not run (missing qemu or
kernel, boot failure, timeout); the reason is printed on stderr; 130 Ctrl-C, 143 SIGTERM,
129 SIGHUP (qemu stopped). qemu dies with the runner, also when the runner is SIGKILLed.
Needs, on Debian: ``apt-get install qemu-system-x86 linux-image-amd64 initramfs-tools can-utils``.

On a bench PC with a real vcan0 none of this is needed: ``pytest -m socketcan``.
"""

from __future__ import annotations

import argparse
import ctypes
import functools
import hashlib
import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import BinaryIO

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
GUEST_INIT = HERE / "guest_init.sh"
INITRD_MODULES = ("9p", "9pnet", "9pnet_virtio", "virtio_pci", "netfs")
BEGIN_MARKER = "=== EPS-VM-BEGIN ==="
END_PATTERN = re.compile(r"=== EPS-VM-END rc=(\d+)")
EXIT_VM_FAILED = 75
"""The VM could not run (sysexits' EX_TEMPFAIL): not one of pytest's own statuses 0-5, so an
internal error of the pytest in the VM (3) is never taken for a VM that could not start."""


class VmError(RuntimeError):
    """The VM could not be prepared or booted; the message names the missing piece."""


def cache_dir() -> Path:
    """Where initrds and job files live (``$EPS_RT_VM_CACHE``, else ``~/.cache/eps-rt/vm``).

    It must not be under /tmp: the guest mounts a tmpfs over /tmp and would not see it.
    """
    env = os.environ.get("EPS_RT_VM_CACHE")
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    path = base if env else base / "eps-rt" / "vm"
    if str(path.resolve()).startswith("/tmp"):
        raise VmError(f"VM cache {path} is under /tmp, which the guest cannot see")
    path.mkdir(parents=True, exist_ok=True)
    return path


def find_kernel() -> tuple[Path, str]:
    """Newest ``/boot/vmlinuz-*`` with its modules installed; returns (path, version)."""
    candidates = sorted(Path("/boot").glob("vmlinuz-*"), key=lambda p: p.stat().st_mtime)
    for kernel in reversed(candidates):
        version = kernel.name.removeprefix("vmlinuz-")
        if (Path("/lib/modules") / version / "modules.dep").exists():
            return kernel, version
    raise VmError("no /boot/vmlinuz-* with modules in /lib/modules: "
                  "apt-get install linux-image-amd64")


def build_initrd(version: str) -> Path:
    """An initrd that mounts the host root over virtio-9p (cached per kernel version).

    Built with ``mkinitramfs -d CONFDIR`` from a copy of /etc/initramfs-tools with
    ``MODULES=list`` and the 9p modules listed, so it stays small and fast to unpack.
    """
    digest = hashlib.sha256(" ".join(INITRD_MODULES).encode()).hexdigest()[:8]
    initrd = cache_dir() / f"initrd-{version}-9p-{digest}.img"
    if initrd.exists() and initrd.stat().st_size > 0:
        return initrd
    if shutil.which("mkinitramfs") is None:
        raise VmError("mkinitramfs not found: apt-get install initramfs-tools")
    with tempfile.TemporaryDirectory() as tmp:
        conf = Path(tmp) / "initramfs-tools"
        shutil.copytree("/etc/initramfs-tools", conf, symlinks=True)
        text = (conf / "initramfs.conf").read_text()
        text = re.sub(r"(?m)^MODULES=.*$", "MODULES=list", text)
        (conf / "initramfs.conf").write_text(text)
        with open(conf / "modules", "a") as modules:
            modules.write("\n" + "\n".join(INITRD_MODULES) + "\n")
        partial = initrd.with_suffix(".partial")
        out = subprocess.run(["mkinitramfs", "-d", str(conf), "-o", str(partial), version],
                             capture_output=True, text=True)
        if out.returncode != 0:
            raise VmError(f"mkinitramfs failed: {out.stderr.strip()[-500:]}")
        partial.rename(initrd)
    return initrd


def socketcan_test_files(repo: Path) -> list[str]:
    """Test files that mark tests ``socketcan`` (collecting only these keeps the slow,
    emulated guest from importing the whole suite, and from failing on an unrelated file)."""
    return sorted(str(path.relative_to(repo)) for path in (repo / "tests").glob("test_*.py")
                  if "mark.socketcan" in path.read_text(errors="replace"))


def guest_python(repo: Path) -> str:
    """The interpreter the guest runs: this one if it is a virtual environment's, else the
    checkout's ``.venv`` (the README's set-up), else this one."""
    if sys.prefix != sys.base_prefix:
        return sys.executable
    venv_python = repo / ".venv" / "bin" / "python"
    return str(venv_python) if venv_python.exists() else sys.executable


NUMBA_ENV = {"NUMBA_CPU_NAME": "generic"}
"""The guest's CPU (TCG ``-cpu max``) is not the host's: kernels compiled for a generic x86-64
CPU load on both, and compiling them inside the emulated guest would take minutes."""

WARM_UP = "from bench_sim.ecu import SimulatedEcu, make_plant; SimulatedEcu(make_plant())"


def prepare_numba_cache(repo: Path) -> Path:
    """Compile the simulator's numba kernels on the host for a generic CPU, into the VM cache
    (the guest copies them to its tmpfs: numba wants a writable cache directory)."""
    path = cache_dir() / "numba"
    env = {**os.environ, **NUMBA_ENV, "NUMBA_CACHE_DIR": str(path)}
    out = subprocess.run([guest_python(repo), "-c", WARM_UP], cwd=repo, env=env,
                         capture_output=True, text=True)
    if out.returncode != 0:
        raise VmError(f"compiling the simulator's kernels failed: {out.stderr.strip()[-300:]}")
    return path


JOB_NAME = re.compile(r"job-(\d+)-(\d+)-[^-]+\.sh")
"""A job file's name: ``job-PID-START-XXXXXXXX.sh``, the runner that wrote it (its pid and
start time: a pid alone is reused) and mkstemp's random part."""


def _process_start(pid: int) -> str | None:
    """Start time of process ``pid`` (clock ticks after boot: field 22 of /proc/PID/stat), or
    None when it has ended (no such process, or a zombie not yet reaped)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return None if fields[0] == "Z" else fields[19]


def remove_stale_jobs(folder: Path) -> list[Path]:
    """Remove the job files in ``folder`` of runners no longer alive; returns those removed.

    A runner removes its own job file when it ends, except when it is SIGKILLed (nothing of
    it runs then: tests/test_vm.py's subprocess.run timeout, the OOM killer), and the file
    stayed in the cache for good. Files of a live runner (the pid runs, with the start time
    the name gives) and files not named as :data:`JOB_NAME` are left alone.
    """
    removed = []
    for path in folder.glob("job-*.sh"):
        named = JOB_NAME.fullmatch(path.name)
        if named and _process_start(int(named.group(1))) != named.group(2):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def write_job(pytest_args: list[str], repo: Path, numba_cache: Path | None = None,
              shell: str | None = None) -> Path:
    """The shell script the guest runs (the guest reads it from the host over 9p); ``shell``
    replaces the pytest run by a command of one's own (diagnostics). Named after this
    runner (:data:`JOB_NAME`); the job files of runners that died without removing theirs
    are removed first (:func:`remove_stale_jobs`)."""
    # test paths given: pytest collects those; otherwise only the files that mark socketcan
    # tests (the value of -k or -m is no path, so '-- -k bench' still collects only these)
    given = any((repo / a.split("::")[0]).exists() for a in pytest_args if not a.startswith("-"))
    files = [] if given else socketcan_test_files(repo)
    command = [guest_python(repo), "-m", "pytest", "-p", "no:cacheprovider", "-m", "socketcan",
               "-o", "addopts=--strict-markers", "-rA", "-q", "--color=no", *files,
               *pytest_args]
    lines = ["#!/bin/sh", f"cd {shlex.quote(str(repo))} || exit 96"]
    if numba_cache is not None:
        lines += ["mkdir -p /tmp/numba",
                  f"cp -a {shlex.quote(str(numba_cache))}/. /tmp/numba/ 2>/dev/null",
                  "export NUMBA_CACHE_DIR=/tmp/numba",
                  *(f"export {k}={v}" for k, v in NUMBA_ENV.items())]
    lines.append(shell if shell is not None else shlex.join(command))
    folder = cache_dir()
    remove_stale_jobs(folder)
    pid = os.getpid()
    fd, name = tempfile.mkstemp(prefix=f"job-{pid}-{_process_start(pid)}-", suffix=".sh",
                                dir=folder)
    with os.fdopen(fd, "w") as job:
        job.write("\n".join(lines) + "\n")
    os.chmod(name, 0o644)
    return Path(name)


def find_qemu() -> str:
    """Path of qemu-system-x86_64 (VmError naming the Debian package if it is not on PATH)."""
    qemu = shutil.which("qemu-system-x86_64")
    if qemu is None:
        raise VmError("qemu-system-x86_64 not found: apt-get install qemu-system-x86")
    return qemu


def qemu_command(kernel: Path, initrd: Path, job: Path, guest_timeout_s: float,
                 memory_mb: int = 2048, cpus: int = 2, repo: Path = REPO) -> list[str]:
    """The qemu invocation of DESIGN.md's recipe (TCG: KVM hangs on this host).

    ``eps_repo`` tells the guest's init where the checkout is, so that one under /tmp (a CI
    clone) stays visible when the guest mounts its tmpfs over /tmp.
    """
    qemu = find_qemu()
    append = " ".join([
        "root=hostroot", "rootfstype=9p",
        "rootflags=trans=virtio,version=9p2000.L,msize=262144,cache=loose", "ro",
        f"init={GUEST_INIT}", "console=ttyS0", "quiet", "loglevel=3", "panic=-1",
        f"eps_job={job}", f"eps_timeout_s={int(guest_timeout_s)}",
        f"eps_repo={repo.resolve()}",
    ])
    return [qemu, "-accel", "tcg,thread=multi", "-cpu", "max", "-smp", str(cpus),
            "-m", str(memory_mb), "-nographic", "-no-reboot", "-net", "none",
            "-fsdev", "local,id=r,path=/,security_model=none,readonly=on,multidevs=remap",
            "-device", "virtio-9p-pci,fsdev=r,mount_tag=hostroot",
            "-kernel", str(kernel), "-initrd", str(initrd), "-append", append]


PR_SET_PDEATHSIG = 1
"""prctl(2) option: the signal the kernel sends this process when its parent dies."""


def _die_with(parent: int) -> None:
    """``preexec_fn`` of qemu: SIGKILL it when the runner dies, however it dies (SIGKILL from
    tests/test_vm.py's subprocess.run timeout included, where no ``finally`` runs). Were the
    runner gone already between the fork and the prctl, qemu ends at once."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0 or os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGKILL)


def launch(command: list[str]) -> subprocess.Popen:
    """Start qemu (``command``) with its serial console on a pipe; it dies with the runner."""
    return subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT,
                            preexec_fn=functools.partial(_die_with, os.getpid()))


def run_console(command: list[str], timeout_s: float,
                log: BinaryIO | None = None) -> tuple[bytes, int]:
    """:func:`launch` ``command``, collect its console until it exits; (console, status).

    Raises
    ------
    VmError
        Still running ``timeout_s`` seconds after the start. On that, any other error, Ctrl-C
        or a stop signal (:func:`_on_stop_signal`) qemu is killed before this returns: no VM
        is left running on its own.
    """
    proc: subprocess.Popen | None = None
    try:
        proc = launch(command)
        deadline = time.monotonic() + timeout_s
        assert proc.stdout is not None
        os.set_blocking(proc.stdout.fileno(), False)
        buffer = b""
        while True:
            chunk = proc.stdout.read()
            if chunk:
                buffer += chunk
                if log:
                    log.write(chunk)
                    log.flush()
            elif proc.poll() is not None:
                break
            else:
                time.sleep(0.05)
            if time.monotonic() > deadline:
                raise VmError(f"VM did not finish within {timeout_s:.0f} s "
                              f"(last console: {_tail(buffer)!r})")
        return buffer, proc.returncode
    finally:
        if proc is not None and proc.poll() is None:    # the timeout, an error, Ctrl-C:
            proc.kill()                                 # no VM left running on its own
            proc.wait()


def run_vm(pytest_args: list[str], timeout_s: float, console_log: Path | None = None,
           repo: Path = REPO, shell: str | None = None) -> tuple[int, str]:
    """Boot the VM, run the socketcan tests, return (in-VM pytest status, output between markers).

    Raises
    ------
    VmError
        When qemu, the kernel or the initrd is missing, the VM dies before the end marker, or
        the host-side timeout (``timeout_s``, seconds) expires.
    """
    find_qemu()         # first: without it nothing else is worth finding or building
    kernel, version = find_kernel()
    initrd = build_initrd(version)
    # before the job and qemu: a log that cannot be opened once raised with the VM running
    log = open(console_log, "wb") if console_log else None
    job = write_job(pytest_args, repo, prepare_numba_cache(repo), shell)
    command = qemu_command(kernel, initrd, job, guest_timeout_s=max(timeout_s - 20, 30),
                           repo=repo)
    lines: list[str] = []
    try:
        buffer, qemu_status = run_console(command, timeout_s, log)
        text = buffer.decode("utf-8", "replace").replace("\r\n", "\n")
    finally:
        if log:
            log.close()
        job.unlink(missing_ok=True)
    inside = False
    for line in text.splitlines():
        if BEGIN_MARKER in line:
            inside = True
            continue
        match = END_PATTERN.search(line)
        if match and inside:
            return int(match.group(1)), "\n".join(lines)
        if inside:
            lines.append(line)
    raise VmError(f"VM exited (qemu status {qemu_status}) without the end marker "
                  f"(last console: {_tail(buffer)!r})")


def _tail(buffer: bytes, n_chars: int = 600) -> str:
    return buffer[-n_chars:].decode("utf-8", "replace")


STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
"""Signals that stop the runner as Ctrl-C does (``kill``, ``timeout``, a cancelled CI job;
the ssh session dropped): qemu killed, the job file removed, 128 + the signal's number."""


class _Stopped(BaseException):
    """A stop signal, raised in the main thread so that every ``finally`` runs (as Ctrl-C's
    KeyboardInterrupt); Python's default action ended the runner at once and qemu ran on
    until the guest's own watchdog."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _on_stop_signal(signum: int, frame: object) -> None:
    for stop in (*STOP_SIGNALS, signal.SIGINT):     # a second one must not cut the clean-up
        signal.signal(stop, signal.SIG_IGN)
    raise _Stopped(signum)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timeout", type=float, default=300.0,
                        help="host-side limit for the whole VM run, seconds (default 300)")
    parser.add_argument("--console-log", type=Path, default=None,
                        help="also write the raw serial console to this file")
    parser.add_argument("--shell", metavar="COMMAND", default=None,
                        help="run this shell command in the guest instead of pytest")
    parser.add_argument("pytest_args", nargs="*", help="extra pytest arguments (after --)")
    args = parser.parse_args(argv)
    if not (args.timeout > 0 and math.isfinite(args.timeout)):  # else the VM boots and times out
        parser.error(f"--timeout {args.timeout:g}: must be more than 0 s")
    if args.console_log is not None:    # refused before the VM boots, not with it running
        try:
            open(args.console_log, "ab").close()
        except OSError as error:
            parser.error(f"--console-log {args.console_log}: {error.strerror}")
    started = time.monotonic()
    for stop in STOP_SIGNALS:           # one ignored stays so: `nohup run_socketcan_tests.py`
        if signal.getsignal(stop) is not signal.SIG_IGN:
            signal.signal(stop, _on_stop_signal)
    try:
        status, output = run_vm(args.pytest_args, args.timeout, args.console_log,
                                shell=args.shell)
    except VmError as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_VM_FAILED
    except KeyboardInterrupt:
        print("eps-vm: interrupted: the VM was stopped", file=sys.stderr)
        return 128 + signal.SIGINT
    except _Stopped as stop:
        print(f"eps-vm: stopped by {signal.Signals(stop.signum).name}: the VM was stopped",
              file=sys.stderr)
        return 128 + stop.signum
    print(output)
    print(f"eps-vm: in-VM pytest exit status {status}, VM run {time.monotonic() - started:.0f} s",
          file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
