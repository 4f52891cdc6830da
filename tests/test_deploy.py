"""deploy/ as a bench PC's administrator uses it: the example config, the systemd unit and the
CAN set-up script.

The example config is loaded by the real loader; the unit's command line runs against it
(``--print-config``: parsed and resolved, nothing sent); ``systemd-analyze verify`` checks the
unit where systemd is installed. ``can-setup.sh`` runs with the real ``ip`` for its argument
handling and error paths (a network namespace where it would touch an interface); this kernel
has no CAN, and the VM of deploy/vm has vcan only, so the adapter path (``type can bitrate``)
runs against a stand-in ``ip`` that records its arguments and plays a CAN adapter.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from eps_rt.config import BUS_KEYS, KEYS, load_config, read_toml

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
UNIT = DEPLOY / "eps-rt.service"
EXAMPLE = DEPLOY / "eps-rt.example.toml"
CAN_SETUP = DEPLOY / "can-setup.sh"


def _unit_entries(text: str) -> dict[str, list[str]]:
    """``Section.Key -> [values]`` of a systemd unit (continuation lines joined)."""
    entries: dict[str, list[str]] = {}
    section = ""
    for line in text.replace("\\\n", " ").splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        entries.setdefault(f"{section}.{key.strip()}", []).append(value.strip())
    return entries


def test_every_example_config_in_deploy_loads_with_known_keys_only() -> None:
    examples = sorted(DEPLOY.rglob("*.toml"))
    assert EXAMPLE in examples
    for path in examples:
        flat = read_toml(path)            # refuses an unknown key, naming the file
        unknown = [k for k in flat
                   if k not in KEYS and not (k.startswith("bus.") and k[4:] in BUS_KEYS)]
        assert unknown == [], path
        config = load_config(file=path, env={})
        for key, value in flat.items():
            if key.startswith("bus."):
                assert config.bus[key[4:]] == value, (path, key)
            else:
                assert config.sources[key] == f"file {path}", (path, key)


def test_the_example_config_names_every_key_of_the_bus_table() -> None:
    """It 'lists every key' (README, `eps-rt run --help`): before, [bus] had no `fd`, so the
    one key for CAN FD was nowhere in the file a bench engineer edits. A key python-can
    decides by default (`fd`) is a commented line: set, it would override python-can's own
    config file."""
    text = EXAMPLE.read_text()
    bus = text[text.index("\n[bus]\n"):]
    named = set(re.findall(r"^#? ?(\w+) = ", bus, flags=re.MULTILINE))
    assert named >= set(BUS_KEYS), sorted(set(BUS_KEYS) - named)
    set_here = {k[4:] for k in read_toml(EXAMPLE) if k.startswith("bus.")}
    assert set_here == {"interface", "channel", "bitrate"}       # what the unit's ExecStartPre
    assert re.search(r"^# fd = true +# .*--fd", bus, flags=re.MULTILINE), bus


def test_the_units_service_command_runs_with_the_example_config(tmp_path: Path,
                                                                capsys) -> None:
    from eps_rt.cli import main

    unit = _unit_entries(UNIT.read_text())
    (exec_start,) = unit["Service.ExecStart"]
    argv = shlex.split(exec_start)
    assert Path(argv[0]).name == "eps-rt" and argv[1] == "run"
    config_path = argv[argv.index("--config") + 1]
    # the environment names the same file as the flag (else the two would disagree on edit)
    assert f"EPS_RT_CONFIG={config_path}" in unit["Service.Environment"]
    assert Path(argv[argv.index("--log") + 1]).parent == Path(unit["Service.ReadWritePaths"][0])
    args = argv[1:]
    args[args.index("--config") + 1] = str(EXAMPLE)
    args[args.index("--log") + 1] = str(tmp_path / "eps-rt-{time}.mcap")
    assert main([*args, "--print-config"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["rt"]["required"] == ["all"]                 # --rt-required took effect
    assert printed["bus"] == {"interface": "socketcan", "channel": "can0", "bitrate": 500000}


def test_the_unit_brings_up_and_waits_for_the_interface_the_config_names() -> None:
    unit = _unit_entries(UNIT.read_text())
    bus = {k[4:]: v for k, v in read_toml(EXAMPLE).items() if k.startswith("bus.")}
    (pre,) = unit["Service.ExecStartPre"]
    program, *setup_args = shlex.split(pre.lstrip("+"))
    assert pre.startswith("+")                        # as root; the service itself is not
    assert setup_args == [bus["channel"], str(bus["bitrate"])]
    # a USB or PCIe adapter's interface appears when its driver probed it: wait for it
    device = f"sys-subsystem-net-devices-{bus['channel']}.device"
    assert device in " ".join(unit["Unit.Requires"]).split()
    assert device in " ".join(unit["Unit.After"]).split()
    # the install comment puts the script and the config where the unit runs them
    comment = UNIT.read_text()
    assert f"deploy/can-setup.sh {program}" in comment
    argv = shlex.split(unit["Service.ExecStart"][0])
    config_path = argv[argv.index("--config") + 1]
    assert f"deploy/eps-rt.example.toml {config_path}" in comment


def test_the_unit_stops_the_service_the_way_it_stops_cleanly() -> None:
    """SIGTERM to the service alone (it ramps to 0 Nm, sends ControlActive=0, closes the log;
    the log writer ignores SIGTERM and is waited for), not restarted on its own, and the
    privileges its real-time settings need without root."""
    unit = _unit_entries(UNIT.read_text())
    assert unit["Service.KillSignal"] == ["SIGTERM"] and unit["Service.KillMode"] == ["mixed"]
    assert unit["Service.Restart"] == ["no"]
    assert unit["Service.User"] != ["root"]
    ambient = unit["Service.AmbientCapabilities"][0].split()
    assert {"CAP_SYS_NICE", "CAP_IPC_LOCK"} <= set(ambient)      # SCHED_FIFO, mlockall
    assert int(unit["Service.LimitRTPRIO"][0]) >= int(KEYS["rt.priority"][0])
    assert unit["Service.LimitMEMLOCK"] == ["infinity"]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_systemd_accepts_every_line_of_the_unit(tmp_path: Path) -> None:
    eps_rt = shutil.which("eps-rt") or "/bin/true"
    text = (UNIT.read_text().replace("/usr/local/sbin/eps-rt-can-setup", str(CAN_SETUP))
            .replace("/opt/eps-rt/.venv/bin/eps-rt", eps_rt))
    copy = tmp_path / "eps-rt.service"
    copy.write_text(text)
    out = subprocess.run(["systemd-analyze", "verify", "--man=no", str(copy)],
                         capture_output=True, text=True, timeout=60)
    # an unknown or misspelt key is only a warning (exit 0): any output is a defect
    complaints = [line for line in (out.stdout + out.stderr).splitlines()
                  if "sys-subsystem-net-devices" not in line]   # no can0 on this machine
    assert complaints == [] and out.returncode == 0, out.stderr


def _setup(*args: str, env: dict[str, str] | None = None,
           prefix: list[str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*(prefix or []), "sh", str(CAN_SETUP), *args], capture_output=True,
                          text=True, timeout=30, env={**os.environ, **(env or {})})


@pytest.mark.parametrize(("args", "env", "status", "line"), [
    ((), {}, 2, "can-setup.sh: usage: can-setup.sh IFACE [BITRATE [DBITRATE]]"),
    (("--bitrate", "500000"), {}, 2, "can-setup.sh: unknown option --bitrate; usage:"),
    (("can0", "500000", "2000000", "x"), {}, 2, "can-setup.sh: 4 arguments, at most 3;"),
    (("can0", "500k"), {}, 2, "can-setup.sh: BITRATE '500k': a whole number of bit/s"),
    (("can0", "500000", "2M"), {}, 2, "can-setup.sh: DBITRATE '2M': a whole number of bit/s"),
    (("can0", "500000"), {"TXQUEUELEN": "many"}, 2,
     "can-setup.sh: TXQUEUELEN 'many': a whole number of frames"),
    (("can0", "500000"), {"RESTART_MS": "-1"}, 2,
     "can-setup.sh: RESTART_MS '-1': a whole number of ms (0: off)"),
    # before: these passed, and the adapter was taken down before the kernel refused the
    # bit rate (or a queue of 0 frames made every send "Transmit buffer full")
    (("can0", "0"), {}, 2, "can-setup.sh: BITRATE '0': a whole number of bit/s, 1..1000000"),
    (("can0", "5000000"), {}, 2, "can-setup.sh: BITRATE '5000000': a whole number of bit/s, "
                                 "1..1000000 (CAN's nominal bit rate is at most 1 Mbit/s)"),
    (("can0", "500000", "0"), {}, 2, "can-setup.sh: DBITRATE '0': a whole number of bit/s, "
                                     "at least 1"),
    (("can0", "500000"), {"TXQUEUELEN": "0"}, 2,
     "can-setup.sh: TXQUEUELEN '0': a whole number of frames, at least 1"),
    # before: the bit rate was dropped without a word and a vcan made
    (("vcan7", "500000"), {}, 2,
     "can-setup.sh: vcan7 is a virtual CAN interface: it has no bit rate (give none)"),
    # before: ip's own 'Cannot find device "can9"' after an 'ip link set can9 down'
    (("can9", "500000"), {}, 1, "can-setup.sh: no interface can9 (adapter unplugged or its "
                                "driver not loaded? 'ip link show' lists them)"),
])
def test_can_setup_refuses_bad_input_in_one_line(args, env, status, line) -> None:
    run = _setup(*args, env=env)
    assert run.returncode == status
    assert len(run.stderr.splitlines()) == 1 and run.stderr.startswith(line), run.stderr
    assert run.stdout == ""


def test_can_setup_help_names_every_setting() -> None:
    run = _setup("--help")
    assert run.returncode == 0 and run.stderr == ""
    for word in ("vcan0", "can0 500000", "TXQUEUELEN", "RESTART_MS", "Exit status"):
        assert word in run.stdout


@pytest.mark.netns
def test_can_setup_leaves_an_interface_that_is_not_can_alone(netns) -> None:
    """A typo for the bench PC's Ethernet port must not take it down: before, the script ran
    'ip link set IFACE down' on whatever it was given and only then failed on 'type can'
    (here lo of a private namespace stayed DOWN)."""
    run = _setup("lo", "500000", prefix=netns.command([]))
    assert run.returncode == 1
    assert run.stderr.splitlines() == [
        "can-setup.sh: lo is not a CAN interface (link/loopback): left as it is"]
    flags = netns.run(["ip", "-o", "link", "show", "lo"], capture_output=True,
                      text=True).stdout
    assert re.search(r"<[^>]*\bUP\b", flags), flags


FAKE_IP = r"""#!/bin/sh
# plays the kernel's ip for a CAN adapter can0, a failing adapter can1 and vcan interfaces
echo "ip $*" >> "$FAKE_LOG"
case "$*" in
"-details link show dev can0"|"-details link show dev can1")
    printf '3: %s: <NOARP,ECHO> mtu 16 qdisc pfifo_fast state DOWN qlen 10\n' "${5}"
    printf '    link/can  promiscuity 0 minmtu 0 maxmtu 0\n'
    printf '    can state STOPPED restart-ms 0\n' ;;
"-details link show dev vcan"*)
    [ -f "$FAKE_STATE/$5" ] || { echo "Device \"$5\" does not exist." >&2; exit 1; }
    printf '4: %s: <NOARP,UP,LOWER_UP> mtu 72 qdisc noqueue state UNKNOWN\n' "$5"
    printf '    link/can  promiscuity 0 minmtu 0 maxmtu 0\n'
    printf '    vcan numtxqueues 1 numrxqueues 1\n' ;;
"link add dev "*" type vcan") touch "$FAKE_STATE/$4" ;;
"link set dev can1 type can"*)
    echo "RTNETLINK answers: Operation not supported" >&2
    echo "(bit timing not supported)" >&2
    exit 2 ;;
esac
"""


@pytest.fixture
def fake_ip(tmp_path: Path) -> tuple[dict[str, str], Path]:
    bin_dir, state = tmp_path / "bin", tmp_path / "state"
    bin_dir.mkdir()
    state.mkdir()
    for name, text in (("ip", FAKE_IP), ("modprobe", '#!/bin/sh\necho "modprobe $*" >> '
                                                     '"$FAKE_LOG"\n')):
        path = bin_dir / name
        path.write_text(text)
        path.chmod(path.stat().st_mode | stat.S_IXUSR)
    log = tmp_path / "calls.log"
    env = {"PATH": f"{bin_dir}:{os.environ['PATH']}", "FAKE_LOG": str(log),
           "FAKE_STATE": str(state)}
    return env, log


@pytest.mark.parametrize(("args", "env", "configure"), [
    (("can0", "500000"), {}, "type can bitrate 500000 restart-ms 0"),
    (("can0", "500000", "2000000"), {"RESTART_MS": "100", "TXQUEUELEN": "1000"},
     "type can bitrate 500000 dbitrate 2000000 fd on restart-ms 100"),
])
def test_can_setup_gives_an_adapter_bit_rate_restart_and_queue(fake_ip, args, env,
                                                               configure) -> None:
    fake_env, log = fake_ip
    run = _setup(*args, env={**fake_env, **env})
    assert run.returncode == 0, run.stderr
    queue = env.get("TXQUEUELEN", "100")
    assert log.read_text().splitlines() == [
        "ip -details link show dev can0",
        "ip link set dev can0 down",               # bit timing can only change while down
        f"ip link set dev can0 {configure}",
        f"ip link set dev can0 txqueuelen {queue}",
        "ip link set dev can0 up",
        "ip -details link show dev can0",          # what the kernel now says, for the journal
    ]


@pytest.mark.parametrize(("args", "env"), [
    (("can0", "0"), {}), (("can0", "5000000"), {}), (("can0", "500000", "0"), {}),
    (("can0", "500000"), {"TXQUEUELEN": "0"}),
])
def test_a_bad_setting_leaves_the_adapter_untouched(fake_ip, args, env) -> None:
    """Refused before the first 'ip': before, the adapter was taken down (and left down by
    the kernel's refusal of bit rate 0), or brought up with a queue of no frames."""
    fake_env, log = fake_ip
    run = _setup(*args, env={**fake_env, **env})
    assert run.returncode == 2 and len(run.stderr.splitlines()) == 1, run.stderr
    assert not log.exists()                       # no ip command at all


def test_can_setup_makes_a_vcan_without_bit_rate_or_queue(fake_ip) -> None:
    fake_env, log = fake_ip
    for _ in range(2):                     # created once; brought up again the second time
        assert _setup("vcan7", env=fake_env).returncode == 0
    assert log.read_text().splitlines() == [
        "ip -details link show dev vcan7", "modprobe vcan", "ip link add dev vcan7 type vcan",
        "ip link set dev vcan7 up", "ip -details link show dev vcan7",
        "ip -details link show dev vcan7", "ip link set dev vcan7 up",
        "ip -details link show dev vcan7"]


def test_a_step_the_kernel_refuses_is_one_line_naming_it(fake_ip) -> None:
    fake_env, _ = fake_ip
    run = _setup("can1", "500000", env=fake_env)
    assert run.returncode == 1
    assert run.stderr.splitlines() == [
        "can-setup.sh: ip link set dev can1 type can bitrate 500000 restart-ms 0: RTNETLINK "
        "answers: Operation not supported (bit timing not supported)"]


def test_the_tuning_notes_state_the_services_real_time_defaults() -> None:
    """deploy/REALTIME.md's table of what the service sets up, against the config defaults
    and eps_rt.rt's default spin."""
    from eps_rt.rt import DEFAULT_SPIN_MAX_US, DEFAULT_SPIN_SHARE

    rows = {}
    for line in (DEPLOY / "REALTIME.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| `") and len(cells) >= 2:
            rows[cells[0]] = cells[1]
    assert rows["`sched_fifo`, `priority`"] == ("on" if KEYS["rt.sched_fifo"][0] else "off") \
        + f", {KEYS['rt.priority'][0]}"
    assert rows["`timer_slack_ns`"] == str(KEYS["rt.timer_slack_ns"][0])
    assert rows["`mlockall`"] == rows["`gc_freeze`"] == "on"
    assert KEYS["rt.mlockall"][0] is True and KEYS["rt.gc_freeze"][0] is True
    assert KEYS["rt.cpu"][0] == -1 and rows["`cpu`"] == "last CPU"
    assert rows["`spin_us`"] == (f"{KEYS['rt.spin_us'][0]}: {100 * DEFAULT_SPIN_SHARE:g} % of "
                                 f"the period, at most {DEFAULT_SPIN_MAX_US} µs")


def test_can_setup_speaks_under_the_name_the_unit_installs_it_as(tmp_path: Path) -> None:
    """The unit runs it as /usr/local/sbin/eps-rt-can-setup: the journal line names that."""
    installed = tmp_path / "eps-rt-can-setup"
    installed.write_text(CAN_SETUP.read_text())
    run = subprocess.run(["sh", str(installed), "can9", "500000"], capture_output=True,
                         text=True, timeout=30)
    assert run.returncode == 1
    assert run.stderr.startswith("eps-rt-can-setup: no interface can9 ")


def test_the_vm_runner_that_cannot_start_exits_75_not_a_pytest_status(tmp_path: Path) -> None:
    """No qemu on the PATH: one error line and 75 (EX_TEMPFAIL), which test_vm.py skips on
    outside CI. It was 3, pytest's own internal-error status, so an internal error of the
    pytest inside the VM was skipped as a VM that could not run. qemu is looked for first, so
    the line is the same on a host without a Debian kernel (it said 'no /boot/vmlinuz-*')."""
    runner = Path(__file__).resolve().parent.parent / "deploy" / "vm" / "run_socketcan_tests.py"
    done = subprocess.run([sys.executable, str(runner)], capture_output=True, text=True,
                          env={**os.environ, "PATH": str(tmp_path)}, timeout=60)
    assert done.returncode == 75, done.stderr
    assert done.stderr.strip() == ("error: qemu-system-x86_64 not found: apt-get install "
                                   "qemu-system-x86")


def test_the_tuning_notes_quote_the_lines_that_name_a_refused_setting() -> None:
    """REALTIME.md tells a bench engineer without root where the bench says which real-time
    setting was refused. It named an 'rt refused:' line that nothing prints; the service's
    line is eps_rt.cli.run.rt_line's and the C loop's note is benchhost.c_loop's."""
    from eps_rt.cli.run import rt_line

    text = " ".join((DEPLOY / "REALTIME.md").read_text().split())
    line = rt_line({"rt_applied": ["affinity", "timer_slack", "gc"], "rt_cpu": 1,
                    "rt_refused": ["sched_fifo"], "spin_us": 450})
    assert line == ("real-time: affinity (CPU 1), timer_slack, gc; spin 450 us; "
                    "sched_fifo refused")
    assert "`rt refused:`" not in text
    assert "`; sched_fifo refused` at the end of each service phase's `real-time:` line" in text
    assert "`c_rt: refused: sched_fifo`" in text


VM_RUNNER = DEPLOY / "vm" / "run_socketcan_tests.py"


@pytest.mark.parametrize(("args", "line"), [
    # before: the VM booted and the runner said 'VM did not finish within 0 s', exit 75,
    # which test_vm.py skips as a VM that could not run
    (["--timeout", "0"], "--timeout 0: must be more than 0 s"),
    (["--timeout", "nan"], "--timeout nan: must be more than 0 s"),
    # before: qemu started, then open() raised: a traceback, and the VM ran on, orphaned
    (["--console-log", "/nonexistent/console.log"],
     "--console-log /nonexistent/console.log: No such file or directory"),
])
def test_the_vm_runner_refuses_a_bad_argument_before_it_starts_anything(
        tmp_path: Path, args: list[str], line: str) -> None:
    cache = tmp_path / "cache"
    done = subprocess.run([sys.executable, str(VM_RUNNER), *args, "--shell", "true"],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PATH": str(tmp_path),
                               "EPS_RT_VM_CACHE": str(cache)})
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines()[-1] == f"run_socketcan_tests.py: error: {line}"
    assert not cache.exists()                     # no job file, no initrd: nothing started


_RUNNER_WITH_A_STAND_IN = """
import sys
sys.path.insert(0, {vm_dir!r})
import run_socketcan_tests as runner
# the VM's launch and console loop as run_vm runs them, on a harmless command in qemu's
# place (booting the emulated guest takes minutes); the runner's main as it is
stand_in = ["sh", "-c", "echo $$ > {pid_file}; exec sleep 600"]
runner.run_vm = lambda *args, **kwargs: (runner.run_console(stand_in, 600.0), (0, ""))[1]
sys.exit(runner.main(["--shell", "true"]))
"""


def _gone(pid: int) -> bool:
    """The process has ended (no /proc entry, or a zombie its new parent has not reaped)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return True


@pytest.mark.parametrize(("name", "status", "line"), [
    ("SIGTERM", 143, "eps-vm: stopped by SIGTERM: the VM was stopped"),
    ("SIGINT", 130, "eps-vm: interrupted: the VM was stopped"),
    # tests/test_vm.py's subprocess.run timeout: no handler, no finally runs in the runner
    ("SIGKILL", -9, None),
])
def test_qemu_does_not_outlive_a_stopped_vm_runner(tmp_path: Path, name: str, status: int,
                                                   line: str | None) -> None:
    """Before, a runner ended by SIGTERM (Python's default action) or SIGKILL left qemu
    running on its own, 2 TCG CPUs busy until the guest's watchdog. Now SIGTERM is handled as
    Ctrl-C (qemu killed in the finally, one line, 128 + the signal), and qemu is started
    with PR_SET_PDEATHSIG, so the kernel kills it when the runner dies, whatever killed it."""
    import signal
    import time

    pid_file = tmp_path / "qemu.pid"
    script = _RUNNER_WITH_A_STAND_IN.format(vm_dir=str(VM_RUNNER.parent), pid_file=pid_file)
    runner = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    qemu = None
    try:
        give_up = time.monotonic() + 60
        while not (pid_file.exists() and pid_file.read_text().strip()):
            assert runner.poll() is None and time.monotonic() < give_up, runner.communicate()
            time.sleep(0.05)
        qemu = int(pid_file.read_text())
        assert not _gone(qemu)
        runner.send_signal(getattr(signal, name))
        out, err = runner.communicate(timeout=60)
        assert runner.returncode == status, err
        assert out == ""                        # no pytest output: the run did not end
        if line is not None:
            assert err.strip().splitlines() == [line]
        give_up = time.monotonic() + 60         # the kernel's SIGKILL of the orphan
        while not _gone(qemu) and time.monotonic() < give_up:
            time.sleep(0.05)
        assert _gone(qemu), f"the stand-in for qemu (pid {qemu}) outlived the runner"
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.communicate()
        if qemu is not None and not _gone(qemu):
            os.kill(qemu, signal.SIGKILL)


@pytest.fixture
def vm_cache(monkeypatch: pytest.MonkeyPatch):
    """An empty VM cache of its own ($EPS_RT_VM_CACHE), removed after the test: in /var/tmp,
    as the runner refuses one under /tmp (the guest cannot see it)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="eps-rt-vm-cache-", dir="/var/tmp") as folder:
        monkeypatch.setenv("EPS_RT_VM_CACHE", folder)
        yield Path(folder)


def test_a_later_vm_run_removes_the_job_file_a_killed_runner_left(
        vm_cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A SIGKILLed runner (tests/test_vm.py's subprocess.run timeout: no finally runs) left
    its job script in the VM cache for good. Job files are now named after their runner (pid
    and start time) and the next write_job removes those of runners no longer alive; a live
    runner's file, and files not named so, stay."""
    import signal

    monkeypatch.syspath_prepend(str(VM_RUNNER.parent))
    import run_socketcan_tests as runner

    cache = vm_cache                # the runner's cache_dir()
    killed = subprocess.run(
        [sys.executable, "-c", f"import os, signal, sys; sys.path.insert(0, "
         f"{str(VM_RUNNER.parent)!r}); import run_socketcan_tests as r; "
         f"print(r.write_job(['-k', 'x'], r.REPO), flush=True); "
         f"os.kill(os.getpid(), signal.SIGKILL)"],
        capture_output=True, text=True, timeout=60)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    left = Path(killed.stdout.strip())
    assert left.parent == cache and left.is_file()
    pid = os.getpid()
    start = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    live = cache / f"job-{pid}-{start}-abc123.sh"           # a runner still running: this one
    reused = cache / f"job-{pid}-{int(start) + 1}-abc123.sh"  # its pid, another process's start
    other = cache / "job-notes.sh"                          # not a runner's name: not touched
    for path in (live, reused, other):
        path.write_text("#!/bin/sh\n")
    job = runner.write_job(["-k", "x"], runner.REPO)      # the next run's
    assert not left.exists(), f"{left.name}, of a runner SIGKILLed, is still there"
    assert not reused.exists()
    assert sorted(p.name for p in cache.iterdir()) == sorted([job.name, live.name, other.name])
    assert job.name.startswith(f"job-{pid}-{start}-")
    assert job.read_text().startswith("#!/bin/sh\n")
    assert runner.remove_stale_jobs(cache) == []                # all of them live now
