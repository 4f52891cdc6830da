"""H-infinity synthesis failures: a solver failure that no gamma changes is named as such.

Before, every failure of SB10FD at every gamma up to ``gamma_max`` was reported as
"infeasible weights ... (check w_s/w_t/w_ks)", also when the solver refused the generalized
plant itself (a rank condition: a measurement without its own noise weight), which no weight
on S, T or KS can fix.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import control as ct
import pytest

from bench_sim.params import load_params
from controllers import plants
from controllers.build import DEFAULT_DESIGN, load_design
from controllers.hinf import synthesize
from eps_rt.errors import DesignError


def _sks_plant(ks_gain: float = 0.1) -> ct.StateSpace:
    """S/KS on G = 1/(s + 1): z1 = W_S (r - G u), z2 = ks_gain u, y = r - G u."""
    s = ct.tf("s")
    g = ct.ss(1 / (s + 1), inputs="u", outputs="y")
    ws = ct.ss((s / 2 + 10) / (s + 0.01), inputs="e", outputs="z1")
    err = ct.summing_junction(["r", "-y"], "e")
    wk = ct.ss([], [], [], [[ks_gain]], inputs="u", outputs="z2")
    return ct.interconnect([g, ws, err, wk], inplist=["r", "u"], outlist=["z1", "z2", "e"])


def _design_with_torque_noise(tmp_path: Path, gain: str) -> Path:
    """The shipped design file with ``w_n1``'s gain replaced (a temporary copy)."""
    text = DEFAULT_DESIGN.read_text()
    old = 'w_n1 = { kind = "constant", gain = 0.033 }'
    assert text.count(old) == 1
    design = tmp_path / "design.toml"
    design.write_text(text.replace(old, f'w_n1 = {{ kind = "constant", gain = {gain} }}'))
    return design


def test_a_measurement_without_noise_is_a_synthesis_failure_not_infeasible_weights(
        tmp_path: Path) -> None:
    # a torque-sensor noise weight of 1e-12 Nm: D21 loses full row rank (DESIGN.md facts:
    # every measurement needs its own noise channel); SB10FD refuses it at every gamma
    doc = load_design(_design_with_torque_noise(tmp_path, "1.0e-12"))
    P = plants.modified_plant(load_params(), doc["hinf_modified"], "test")
    with pytest.raises(DesignError) as info:
        synthesize(P, 3, 1, gamma_max=100.0, name="hinf_modified")
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith("hinf_modified: H-infinity synthesis failed at every gamma up to "
                           "100 (SB10FD: The matrix D21 had no full row rank")
    assert "infeasible" not in text


def test_a_gamma_range_below_the_optimum_is_still_infeasible_weights() -> None:
    # the weighted problem is solvable from gamma_min ~ 1.07: gamma_max 0.5 asks too much
    with pytest.raises(DesignError, match=r"^sks: infeasible weights: .* up to 0\.5 \(check "
                                          r"w_s/w_t/w_ks; last: "):
        synthesize(_sks_plant(0.1), 1, 1, gamma_max=0.5, name="sks")


def test_build_names_the_missing_noise_weight_and_writes_nothing(tmp_path: Path) -> None:
    design = _design_with_torque_noise(tmp_path, "1.0e-12")
    assert tomllib.loads(design.read_text())["hinf_modified"]["w_n1"]["gain"] == 1e-12
    out_dir = tmp_path / "art"
    out = subprocess.run([sys.executable, "-m", "controllers.cli", "build", "hinf_modified",
                          "--design", str(design), "--out", str(out_dir)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    line = next(x for x in out.stderr.splitlines() if x.startswith("error: "))
    assert line.startswith("error: hinf_modified: H-infinity synthesis failed at every gamma")
    assert "D21" in line and "w_n1/w_n2" in line
    assert "Traceback" not in out.stderr
    assert not list(out_dir.glob("*.json")) and not (out_dir / "DEFAULT").exists()


@pytest.mark.parametrize(("old", "new", "start"), [
    # gamma_min is about 1.4: a gamma_max below it is infeasible weights
    ("gamma_max = 100.0", "gamma_max = 1.1",
     "hinf_modified: infeasible weights: no stabilising H-infinity controller for gamma up "
     "to 1.1 (check w_s/w_t/w_ks, the disturbance weights w_d and the noise weights "
     "w_n1/w_n2; last: "),
    # a W_T bound of 1000 from 0.01 Hz: solvable at 0.95, SB10FD refuses 1.2 x that
    ('w_t = { kind = "highpass", m = 1.4, a = 0.12, f_hz = 28.0 }',
     'w_t = { kind = "highpass", m = 1000.0, a = 0.12, f_hz = 0.01 }',
     "hinf_modified: SB10FD failed at gamma="),
])
def test_a_synthesis_failure_names_the_design_file_and_table(tmp_path: Path, old: str,
                                                             new: str, start: str) -> None:
    """The synthesis' own line named neither file nor table (every other design-file error
    does), nor that 'gamma up to 1.1' is the table's gamma_max."""
    from controllers.build import build_one

    text = DEFAULT_DESIGN.read_text()
    assert text.count(old) == 1
    design = tmp_path / "mine.toml"
    design.write_text(text.replace(old, new))
    with pytest.raises(DesignError) as info:
        build_one("hinf_modified", load_design(design), load_params(), nonlinear_plant=None)
    line = str(info.value)
    assert "\n" not in line and line.startswith(start), line
    where = f"; in {design} [hinf_modified]"
    assert line.endswith(where + ", gamma_max = 1.1" if "up to 1.1" in line else where), line
