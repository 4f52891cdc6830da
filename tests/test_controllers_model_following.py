"""Model-following reference path (controllers.model_following): what folding it into a
controller must keep (the feedback loop's poles) and what it must give on the linear plant
(the torque follows the generator's model exactly, the feedback does nothing)."""

from __future__ import annotations

import numpy as np
import pytest

from bench_sim.params import load_params
from controllers.model_following import fold, reference_generator
from controllers.plants import discrete_loop_plant
from controllers.reduction import discrete_closed_loop_poles
from controllers.simulate import DiscreteController, LinearPlant, simulate
from eps_rt.artifact import load_artifact

DT = 1e-3
SETTINGS = {"model_hz": 20.0, "prewarp_hz": 60.0, "keep_poles_below_hz": 60.0,
            "extra_order": 1}


@pytest.fixture(scope="module")
def folded():
    p = load_params()
    art = load_artifact("hinf_modified")
    base = DiscreteController("hinf_modified", art.dt_s, art.A, art.B, art.C, art.D, {})
    return p, base, fold(base, p, SETTINGS, "test")


def _poles(p, c):
    import control as ct

    return np.sort_complex(discrete_closed_loop_poles(
        *discrete_loop_plant(p, DT), ct.ss(c.A, c.B, c.C, c.D, DT)))


def test_folding_adds_only_the_generator_poles_to_the_loop(folded) -> None:
    p, base, mf = folded
    Ag = reference_generator(p, SETTINGS, DT, "test")[0]
    want = np.sort_complex(np.concatenate([_poles(p, base), np.linalg.eigvals(Ag)]))
    got = _poles(p, mf)
    assert got.shape == want.shape
    # every pole of the folded loop is one of the feedback loop's or the generator's
    assert np.max(np.min(np.abs(got[:, None] - want[None, :]), axis=1)) < 1e-6
    assert mf.design["model_following"]["feedback_order"] == base.A.shape[0]
    assert mf.A.shape[0] == base.A.shape[0] + Ag.shape[0]


def test_on_the_linear_plant_the_torque_is_the_models_and_the_feedback_is_idle(folded) -> None:
    p, _, mf = folded
    run = simulate(mf, LinearPlant(p, DT), "sine_3hz", DT)
    # the generator run alone on the same reference: its model torque y_m
    Ag, Bg, Cg, Dg = reference_generator(p, SETTINGS, DT, "test")
    z = np.zeros(Ag.shape[0])
    y_m = np.empty(run["t_s"].size)
    for k, r in enumerate(run["torque_ref_nm"]):
        y_m[k] = (Cg[1] @ z) + Dg[1, 0] * r
        z = Ag @ z + Bg[:, 0] * r
    assert np.max(np.abs(run["torque_nm"] - y_m)) < 1e-9
    # and it tracks: the 1 Nm sine's torque reaches about 1 Nm
    assert 0.9 < np.max(run["torque_nm"][1000:]) < 1.1
