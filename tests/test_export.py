"""eps_rt.export: the CSV of every topic, value by value, and the output folders' refusals."""

from __future__ import annotations

import csv
import math
import os
import subprocess
from pathlib import Path

import pytest

from eps_rt import mcaplog
from eps_rt.errors import ConfigError
from eps_rt.export import check_output_folder, export_csv, output_folder
from eps_rt.logread import read_log
from eps_rt.mcaplog import LogWriter


def _rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as handle:
        return list(csv.reader(handle))


def test_every_topic_is_one_csv_with_its_exact_values(tmp_path: Path) -> None:
    """Three topics of a real MCAP log, read back with read_log: one file each, named after
    the topic with / as _, the log time first, then the fields in their order, and every
    double exactly (repr, not a rounded print)."""
    path = tmp_path / "log.mcap"
    cycles = [{"cycle": k, "t": k * 1e-3, "torque_nm": (k + 1) / 3, "state": "ACTIVE"}
              for k in range(3)]
    cycles[1]["torque_nm"] = math.nan                 # written as null, read back as NaN
    with LogWriter(path, mcaplog.topics_of(mcaplog.SERVICE_TOPICS)) as log:
        log.write(mcaplog.TOPIC_CAN_RX, 5, mcaplog.frame_record(0.1, 0x101, b"\x01\xab"))
        for k, record in enumerate(cycles):
            log.write(mcaplog.TOPIC_CYCLE, 1_000_000 * (k + 1), record)
        log.write(mcaplog.TOPIC_EVENT, 7_000_000, {"t": 0.007, "kind": "state",
                                                   "detail": "INIT -> ACTIVE"})
    written = export_csv(read_log(path, require_eps_rt=False), tmp_path / "csv")
    assert sorted(p.name for p in written) == ["can_rx.csv", "eps_cycle.csv", "eps_event.csv"]
    assert all(p.parent == tmp_path / "csv" for p in written)
    files = {p.name: _rows(p) for p in written}
    assert files["eps_cycle.csv"][0] == ["log_time_ns", "cycle", "t", "torque_nm", "state"]
    body = files["eps_cycle.csv"][1:]
    assert [r[0] for r in body] == ["1000000", "2000000", "3000000"]
    assert [r[1] for r in body] == ["0", "1", "2"] and [r[4] for r in body] == ["ACTIVE"] * 3
    assert [float(r[2]) for r in body] == [0.0, 1e-3, 2e-3]
    assert float(body[0][3]) == 1 / 3 and body[1][3] == "nan" and float(body[2][3]) == 1.0
    assert files["can_rx.csv"] == [
        ["log_time_ns", "timestamp", "id", "extended", "fd", "brs", "error_frame",
         "remote_frame", "dlc", "data"],
        ["5", "0.1", "257", "False", "False", "False", "False", "False", "2", "01ab"]]
    assert files["eps_event.csv"] == [["log_time_ns", "t", "kind", "detail"],
                                      ["7000000", "0.007", "state", "INIT -> ACTIVE"]]


def test_an_output_folder_is_made_with_its_parents(tmp_path: Path) -> None:
    folder = output_folder(tmp_path / "a" / "b" / "report", "report folder")
    assert folder == tmp_path / "a" / "b" / "report" and folder.is_dir()
    assert output_folder(folder, "report folder") == folder        # an existing one is fine


@pytest.mark.parametrize("kind", ["file", "fifo", "under a file", "dangling symlink",
                                  "under a dangling symlink"])
def test_the_check_refuses_what_the_creation_would_with_the_same_line(tmp_path: Path,
                                                                      kind: str) -> None:
    """check_output_folder (before the work) and output_folder (after it) say the same one
    line, the OS's reason without Python's '[Errno 17] ...' wrapping; a FIFO or other
    non-folder in the way is 'File exists' as mkdir says, not 'Not a directory'. A symlink
    to nothing is in the way too (mkdir will not make its target): the check passed it, and
    'eps-rt report --out' read the whole log before refusing the folder."""
    taken = tmp_path / "taken"
    if kind == "fifo":
        os.mkfifo(taken)
    elif "dangling" in kind:
        taken.symlink_to(tmp_path / "nowhere")
    else:
        taken.write_text("a file")
    folder = taken / "csv" if kind.startswith("under") else taken
    reason = "Not a directory" if kind == "under a file" else "File exists"
    expected = f"cannot create CSV folder {folder}: {reason}"
    with pytest.raises(ConfigError) as checked:
        check_output_folder(folder, "CSV folder")
    with pytest.raises(ConfigError) as created:
        output_folder(folder, "CSV folder")
    assert str(checked.value) == str(created.value) == expected
    assert not (tmp_path / "nowhere").exists()


def test_the_check_refuses_a_folder_it_cannot_write(tmp_path: Path) -> None:
    """A read-only file system (root's W_OK fails there as anyone's): refused before the work,
    nothing created; a folder that is only readable is not a place for results."""
    mount_point = tmp_path / "ro"
    mount_point.mkdir()
    mount = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs",
                            str(mount_point)], capture_output=True, text=True)
    if mount.returncode != 0:        # not root, or root without CAP_SYS_ADMIN (a container)
        pytest.skip(f"cannot mount a tmpfs here: {mount.stderr.strip() or mount.returncode}")
    try:
        folder = mount_point / "report"
        with pytest.raises(ConfigError) as checked:
            check_output_folder(folder, "report folder")
        assert str(checked.value) == f"cannot create report folder {folder}: Permission denied"
        assert not folder.exists()
        check_output_folder(tmp_path / "fine" / "report", "report folder")   # writable: passes
        assert not (tmp_path / "fine").exists()
    finally:
        subprocess.run(["umount", str(mount_point)], capture_output=True)


def test_a_symlink_to_a_folder_is_a_folder(tmp_path: Path) -> None:
    """A results folder reached through a link (a bench PC's /data on another disk): the
    check passes it, and a folder under it, as the creation does."""
    target = tmp_path / "disk"
    target.mkdir()
    link = tmp_path / "data"
    link.symlink_to(target)
    for folder in (link, link / "reports" / "run1"):
        check_output_folder(folder, "report folder")
        assert output_folder(folder, "report folder").is_dir()
    assert (target / "reports" / "run1").is_dir()
