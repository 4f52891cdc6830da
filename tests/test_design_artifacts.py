"""Every committed artifact, the friction-compensated one included: shapes, names, recorded
orders, and a stable sampled loop with the linear plant (built here from scratch).

``tests/test_controllers_artifacts.py`` checks the five LTI controllers of issue 3; the
compensated ``hinf_modified_fc`` (12 states: the base's 10 and the reference prefilter's 2)
was in none of those checks, and its recorded order was the base's 10.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg

from bench_sim.linear import four_mass_model
from bench_sim.params import load_params
from eps_rt.artifact import INPUTS, OUTPUTS, load_artifact
from eps_rt.resources import artifacts_dir

DT_S = 1e-3
FILES = sorted(artifacts_dir().glob("*.json"))


def test_the_committed_set_is_the_six_controllers_and_default() -> None:
    assert [f.stem for f in FILES] == ["cascade", "hinf_modified", "hinf_modified_fc",
                                       "hinf_sksT", "lqg", "pid"]
    default = (artifacts_dir() / "DEFAULT").read_text().strip()
    assert default in [f.stem for f in FILES]


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_shapes_names_and_recorded_orders(path) -> None:
    art = load_artifact(path, expected_dt_s=DT_S)
    raw = json.loads(path.read_text())
    n = art.A.shape[0]
    assert art.name == path.stem == raw["name"]
    assert tuple(art.inputs) == INPUTS and tuple(art.outputs) == OUTPUTS
    assert art.B.shape == (n, 3) and art.C.shape == (1, n) and art.D.shape == (1, 3)
    d = art.design
    assert d["order"] == n  # the recorded (reduced) order is the artifact's own
    sel = d.get("order_selection") or d["base_order_selection"]
    # the LTI order chosen lies in the searched range (PID, cascade: their one order)
    assert sel["orders"][0] <= d.get("order_base", n) <= sel["orders"][1]
    if art.friction_compensation is not None:
        assert d["order_base"] + d["reference_prefilter"]["order"] == n
        assert d["order_base"] <= d["order_full"]
    else:
        assert n <= d["order_full"]


def _sampled_loop_poles(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray
                        ) -> np.ndarray:
    """ZOH of the linear four-mass model by the matrix exponential, one sample of
    computation delay, the controller on (torque, rotor velocity)."""
    m = four_mass_model(load_params()).select(["motor_torque_req_nm"],
                                              ["torque_nm", "rotor_velocity_radps"])
    n = m.A.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n:] = m.A * DT_S, m.B * DT_S
    e = scipy.linalg.expm(big)
    Ad, Bd = e[:n, :n], e[:n, n:]
    Bk, Dk = B[:, 1:], D[:, 1:]
    nk = A.shape[0]
    top = np.hstack([Ad, Bd, np.zeros((n, nk))])
    mid = np.hstack([Dk @ m.C, np.zeros((1, 1)), C])
    bot = np.hstack([Bk @ m.C, np.zeros((nk, 1)), A])
    return np.linalg.eigvals(np.vstack([top, mid, bot]))


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_the_sampled_loop_with_the_linear_plant_is_stable(path) -> None:
    art = load_artifact(path)
    rho = float(np.max(np.abs(_sampled_loop_poles(art.A, art.B, art.C, art.D))))
    assert rho < 1.0
    # the radius the build recorded is this loop's (its ZOH plant, its delay model)
    assert art.design["discrete_loop_rho"] == pytest.approx(rho, abs=1e-6)
