"""``eps-rt run --print-config`` refuses what the run would refuse, so it works as a dry run.

Before, it printed the config and exited 0 for ``--controller nosuch`` and ``--reference
sine:0``, which the run itself refuses with exit 1 (helper-47's audit): a deployment script
checking a bench PC's config with it was told all is well.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from eps_rt.cli import main


@pytest.mark.parametrize(("flags", "line"), [
    (["--controller", "nosuch"],
     "error: no controller artifact 'nosuch' in {artifacts} (available: default (= "
     "hinf_modified), cascade, hinf_modified, hinf_modified_fc, hinf_sksT, lqg, pid)"),
    # the name of the file that says which is the default is no controller name: the list
    # offers 'default', which it never did
    (["--controller", "DEFAULT"],
     "error: no controller artifact 'DEFAULT' in {artifacts} (available: default (= "
     "hinf_modified), cascade, hinf_modified, hinf_modified_fc, hinf_sksT, lqg, pid)"),
    (["--reference", "sine:0"],
     "error: reference 'sine:0': frequency 0 Hz outside (0, 500) Hz (Nyquist of the loop)"),
    (["--rate", "500", "--controller", "pid"],
     "error: {artifacts}/pid.json: dt = 0.001 s does not match the loop period 0.002 s "
     "({hz} Hz)"),
])
def test_print_config_refuses_what_the_run_refuses(capsys, flags: list[str], line: str) -> None:
    artifacts = Path(__file__).resolve().parents[1] / "controllers" / "artifacts"
    expected = line.format(artifacts=artifacts, hz="500")
    assert main(["run", *flags, "--print-config"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.strip() == expected


def test_print_config_of_a_good_config_prints_it(capsys) -> None:
    assert main(["run", "--controller", "pid", "--reference", "sine:2", "--print-config"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["service"]["controller"] == "pid"
    assert shown["service"]["reference"] == "sine:2"
