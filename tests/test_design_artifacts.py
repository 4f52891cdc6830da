"""Every committed artifact, the friction-compensated one included: shapes, names, recorded
orders, and a stable sampled loop with the linear plant (built here from scratch).

``tests/test_controllers_artifacts.py`` checks the five LTI controllers of issue 3; the
compensated ``hinf_modified_fc`` (12 states: the base's 10 and the reference prefilter's 2)
was in none of those checks, and its recorded order was the base's 10.
"""

from __future__ import annotations

import json

import pytest
from sampledloop import sampled_loop_rho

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


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_the_sampled_loop_with_the_linear_plant_is_stable(path) -> None:
    art = load_artifact(path)
    rho = sampled_loop_rho(load_params(), art.A, art.B, art.C, art.D, DT_S)
    assert rho < 1.0
    # the radius the build recorded is this loop's (its ZOH plant, its delay model)
    assert art.design["discrete_loop_rho"] == pytest.approx(rho, abs=1e-6)
