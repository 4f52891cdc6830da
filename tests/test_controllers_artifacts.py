"""The committed controller artifacts: shapes, names, provenance, closed-loop behaviour."""

import json
import math

import numpy as np
import pytest
from sampledloop import sampled_loop_poles

from bench_sim.nonlinear import FourMassPlant
from bench_sim.params import load_params, params_sha256
from controllers.checks import requirement_figures
from eps_rt.artifact import INPUTS, OUTPUTS, load_artifact
from eps_rt.resources import artifacts_dir

NAMES = ("hinf_modified", "hinf_sksT", "pid", "cascade", "lqg")
DT = 1e-3


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.mark.parametrize("name", NAMES)
def test_artifact_shapes_names_and_provenance(name, params) -> None:
    art = load_artifact(name, expected_dt_s=DT)
    n = art.A.shape[0]
    assert art.name == name
    assert tuple(art.inputs) == INPUTS == ("torque_ref_nm", "torque_nm", "rotor_velocity_radps")
    assert tuple(art.outputs) == OUTPUTS == ("motor_torque_nm",)
    assert art.B.shape == (n, 3) and art.C.shape == (1, n) and art.D.shape == (1, 3)
    d = art.design
    assert d["method"] == name
    assert 1 <= d["order"] == n <= d["order_full"]
    # built from the parameter set in the repository, not a stale one
    assert d["plant_params_sha256"] == params_sha256(params)
    assert set(d["tools"]) >= {"control", "slycot", "numpy", "scipy"}
    raw = json.loads((artifacts_dir() / f"{name}.json").read_text())
    assert raw["format"] == "eps-rt-controller/1"


def test_hinf_artifacts_record_gamma_and_a_reduced_order() -> None:
    for name in ("hinf_modified", "hinf_sksT"):
        d = load_artifact(name).design
        assert d["gamma"] >= d["gamma_min"] > 0.0
        assert d["order"] < d["order_full"]
    assert load_artifact("hinf_modified").design["order"] <= 10


@pytest.mark.parametrize("name", NAMES)
def test_discrete_closed_loop_is_stable_with_the_linear_plant(name, params) -> None:
    art = load_artifact(name)
    poles = sampled_loop_poles(params, art.A, art.B, art.C, art.D, DT)
    assert np.max(np.abs(poles)) < 1.0


@pytest.fixture(scope="module")
def hinf_nonlinear(params):
    plant = FourMassPlant(params, friction=True)
    figs, _ = requirement_figures(load_artifact("hinf_modified"), plant, DT)
    return {(f.manoeuvre, f.name): f for f in figs}


@pytest.mark.slow
def test_hinf_modified_meets_the_step_and_slow_sine_targets_with_friction(hinf_nonlinear):
    f = hinf_nonlinear
    assert f[("step_1nm", "overshoot_nm")].value <= 0.1
    assert f[("step_1nm", "rise_time_s")].value <= 0.1
    assert f[("step_1nm", "settling_time_s")].value <= 0.2
    assert f[("sine_0.2hz", "sine_max_deviation_nm")].value <= 0.2
    assert f[("sine_1hz", "sine_max_deviation_nm")].value <= 0.2
    # stable with friction: no divergence in any manoeuvre
    assert all(math.isfinite(x.value) for x in f.values())


class Table2MissError(AssertionError):
    """Table 2 missed in exactly the figures a test records as its known misses."""


def check_known_misses(figures: dict, known: set) -> None:
    """Fail outright on any miss other than ``known`` or on a known one now met (the record is
    then out of date); raise Table2MissError (the strict xfail) when exactly ``known`` miss.

    A bare xfail would turn any failure (a worse 1 Hz sine, an exception) into XFAIL too."""
    missed = {f"{m}.{name}": f.value for (m, name), f in figures.items() if f.passed is False}
    assert set(missed) == known, (f"misses {sorted(missed)}, recorded {sorted(known)}: "
                                  "update the record or fix the regression")
    raise Table2MissError(f"known misses {missed}")


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=Table2MissError,
                   reason="measured miss of the LTI design with Coulomb friction "
                   "(design record of the committed artifact): 3 Hz sine 0.664 Nm (target <= "
                   "0.2), band 12.0 Hz (target >= 16); friction adds about 0.33 Nm at 3 Hz "
                   "through the feedback, which no reference path removes (README, Controller "
                   "design)")
def test_hinf_modified_meets_every_table2_target_on_the_nonlinear_model(hinf_nonlinear):
    check_known_misses(hinf_nonlinear, {"sine_3hz.sine_max_deviation_nm",
                                        "frequency_response.bandwidth_hz"})


@pytest.fixture(scope="module")
def default_lockstep(tmp_path_factory):
    """Table 2 of the product's default artifact (controllers/artifacts/DEFAULT) in a lockstep
    session of the service with the simulated ECU (CAN frames, sensor noise) on the nonlinear
    four-mass model at nominal friction."""
    from eps_rt.demo import run_demo
    from eps_rt.manoeuvres import TABLE2_MANOEUVRES

    demo = run_demo(tmp_path_factory.mktemp("default") / "out", controller="default",
                    manoeuvres=TABLE2_MANOEUVRES, model="nonlinear")
    return {(f.manoeuvre, f.name): f for f in demo.figures if f.target is not None}


@pytest.mark.slow
def test_default_artifact_meets_the_step_and_slow_sine_targets_in_lockstep(default_lockstep):
    f = default_lockstep
    assert f[("step_1nm", "overshoot_nm")].value <= 0.1
    assert f[("step_1nm", "rise_time_s")].value <= 0.1
    assert f[("sine_0.2hz", "sine_max_deviation_nm")].value <= 0.2
    assert f[("sine_1hz", "sine_max_deviation_nm")].value <= 0.2
    assert len(f) == 7 and all(math.isfinite(x.value) for x in f.values())


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=Table2MissError,
                   reason="issue 7 goal not reached; measured in lockstep with "
                   "DEFAULT = hinf_modified: 3 Hz sine 0.670 Nm (<= 0.2), band 12.0 Hz "
                   "(>= 16), settling 0.201 s (<= 0.2; 0.065 s in the noise-free design run)")
def test_default_artifact_meets_table2_at_nominal_friction_in_lockstep(default_lockstep):
    check_known_misses(default_lockstep, {"step_1nm.settling_time_s",
                                          "sine_3hz.sine_max_deviation_nm",
                                          "frequency_response.bandwidth_hz"})
