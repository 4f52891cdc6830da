"""Replay reproduces the friction-compensated controller exactly (issue 7).

A lockstep session of the service with ``hinf_modified_fc`` (simulated ECU, nonlinear plant
with friction, CAN on python-can's virtual bus) is logged by ``eps-rt demo`` and re-executed
by ``eps-rt replay``: the commands must come back bit for bit, and a compensator changed in
its last digits must be found, so the compensation's state is part of what replay reproduces.
``tests/test_friction.py`` checks two compensator objects against each other; this is the
whole chain through the log.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eps_rt.artifact import dumps_artifact, load_artifact, parse_artifact
from eps_rt.logread import read_log
from eps_rt.replay import reexecute


@pytest.fixture(scope="module")
def fc_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "fc"
    run = subprocess.run([sys.executable, "-m", "eps_rt.cli", "demo", "--controller",
                          "hinf_modified_fc", "--manoeuvre", "sine_3hz", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode in (0, 3), run.stderr  # 3: the 3 Hz target is missed (measured)
    return out / "demo.mcap"


@pytest.mark.slow
def test_replay_reproduces_the_compensated_controller_bit_for_bit(fc_log: Path) -> None:
    run = subprocess.run([sys.executable, "-m", "eps_rt.cli", "replay", str(fc_log)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "of hinf_modified_fc, commands bit for bit" in run.stdout + run.stderr
    result = reexecute(read_log(fc_log))
    assert result.controller == "hinf_modified_fc" and result.cycles > 2000
    assert result.command_mismatch is None and result.controller_mismatch is None
    assert np.array_equal(result.command_nm, result.logged_command_nm)


@pytest.mark.slow
def test_a_compensator_changed_in_its_last_digits_is_found(fc_log: Path) -> None:
    doc = load_artifact("hinf_modified_fc").to_dict()
    doc["friction_compensation"]["coulomb_torque_nm"] *= 1.0 + 1e-9
    changed = parse_artifact(dumps_artifact(doc), source="fc with 1e-9 more Coulomb torque")
    result = reexecute(read_log(fc_log), changed)
    # the LTI part is the same: only the compensator's output differs, and it is found, in
    # the controller's output before the limits, by at most 1e-9 Nm (1e-9 of T_c < 0.2 Nm)
    mismatch = result.controller_mismatch
    assert mismatch is not None and mismatch.field == "controller_torque_nm"
    assert 0.0 < abs(mismatch.replayed - mismatch.logged) <= 1e-9
    assert result.state_mismatch is None and result.gap_at_cycle is None
