"""An output file whose path runs through a file, not a folder, is refused as such.

Before, ``eps-rt bench --plot /etc/passwd/x.png`` said "folder /etc/passwd does not exist":
it exists, it is a file, and a user looking for a missing folder finds one.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from eps_rt.cli import check_output_file
from eps_rt.cli import main as eps_rt_main
from eps_rt.errors import ConfigError


def test_a_file_in_the_path_is_named_as_a_file(tmp_path: Path) -> None:
    plain = tmp_path / "notes.txt"
    plain.write_text("x")
    for target in (plain / "x.png", plain / "a" / "b" / "x.png"):
        with pytest.raises(ConfigError) as error:
            check_output_file(str(target), "--plot")
        assert str(error.value) == f"--plot {target}: {plain} is a file, not a folder"
    assert plain.read_text() == "x"
    missing = tmp_path / "no_such_folder" / "x.png"
    with pytest.raises(ConfigError) as error:
        check_output_file(str(missing), "--plot")
    assert str(error.value) == f"--plot {missing}: folder {missing.parent} does not exist"


def test_bench_refuses_such_a_plot_in_one_line_before_it_runs(tmp_path: Path, capsys) -> None:
    plain = tmp_path / "notes.txt"
    plain.write_text("x")
    assert eps_rt_main(["bench", "--duration", "1", "--plot", str(plain / "b.png")]) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert err == [f"error: --plot {plain / 'b.png'}: {plain} is a file, not a folder"]
