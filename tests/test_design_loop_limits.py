"""A design file's ``[loop]`` limits travel with the artifact into every later simulation.

Before, ``eps-design build`` used ``[loop] torque_limit_nm`` and ``rate_limit_nm_per_s`` in its
own order search only (b9b711f); the artifact did not record them, so ``eps-design compare``,
the friction sweep, the Monte Carlo and the compensated twin simulated every artifact at the
service defaults 4 Nm / 1000 Nm/s: a controller retuned for a 2 Nm motor was compared at 4 Nm.
Now build records them as ``design.loop_limits`` and ``controllers.simulate.executor_for``
takes a limit not given from there.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from bench_sim.nonlinear import FourMassPlant
from bench_sim.params import load_params
from controllers.simulate import (
    RATE_LIMIT_NM_PER_S,
    TORQUE_LIMIT_NM,
    executor_for,
    loop_limits,
    simulate,
)
from eps_rt.artifact import load_artifact
from eps_rt.errors import DesignError

ARTIFACTS = Path(__file__).resolve().parents[1] / "controllers" / "artifacts"


def _with_limits(tmp_path: Path, name: str, **limits: float) -> Path:
    """A copy of the committed artifact ``name`` whose design records ``limits``."""
    doc = json.loads((ARTIFACTS / f"{name}.json").read_text())
    doc["design"]["loop_limits"] = limits
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(doc))
    return path


def test_loop_limits_fall_back_to_the_service_defaults_per_key() -> None:
    assert (TORQUE_LIMIT_NM, RATE_LIMIT_NM_PER_S) == (4.0, 1000.0)
    assert loop_limits(None) == {"torque_limit_nm": 4.0, "rate_limit_nm_per_s": 1000.0}
    assert loop_limits({"method": "pid"}) == loop_limits(None)
    assert loop_limits({"loop_limits": {"torque_limit_nm": 2}}) == {
        "torque_limit_nm": 2.0, "rate_limit_nm_per_s": 1000.0}


def test_an_artifacts_recorded_limits_bound_its_simulated_commands(tmp_path: Path) -> None:
    path = _with_limits(tmp_path, "pid", torque_limit_nm=0.05, rate_limit_nm_per_s=20.0)
    ex = executor_for(path)
    assert (ex.torque_limit_nm, ex.rate_limit_nm_per_s) == (0.05, 20.0)
    # an explicit limit still wins over the record, one key at a time
    ex = executor_for(path, torque_limit_nm=3.0)
    assert (ex.torque_limit_nm, ex.rate_limit_nm_per_s) == (3.0, 20.0)

    p = load_params()
    run = simulate(path, FourMassPlant(p, friction=True), "step_1nm")
    cmd = run["motor_torque_cmd_nm"]
    assert np.max(np.abs(cmd)) <= 0.05 + 1e-12
    # 20 Nm/s at 1 ms: at most 0.02 Nm per sample
    assert np.max(np.abs(np.diff(cmd))) <= 0.02 + 1e-12
    shipped = simulate("pid", FourMassPlant(p, friction=True), "step_1nm")
    assert np.max(np.abs(shipped["motor_torque_cmd_nm"])) > 0.5


def test_the_monte_carlo_runs_each_artifact_at_its_recorded_limits(tmp_path: Path) -> None:
    from controllers.montecarlo import batch_simulate

    p = load_params()
    limited = load_artifact(_with_limits(tmp_path, "pid", torque_limit_nm=0.02))
    _, _, y = batch_simulate(limited, [p], "step_1nm")
    one = simulate(limited, FourMassPlant(p, friction=True), "step_1nm")
    assert np.max(np.abs(y[0] - one["torque_nm"])) < 1e-9
    # 0.02 Nm of motor torque cannot hold 1 Nm at the torsion bar (plant gain ~15)
    assert np.max(y[0]) < 0.5
    _, _, y_shipped = batch_simulate(load_artifact("pid"), [p], "step_1nm")
    assert np.max(y_shipped[0]) > 0.9


def test_build_records_the_design_files_loop_limits() -> None:
    from controllers.build import build_one, load_design

    p = load_params()
    doc = load_design()
    doc["loop"] = dict(doc["loop"], torque_limit_nm=0.02)
    res = build_one("pid", doc, p, FourMassPlant(p, friction=True))
    assert res.controller.design["loop_limits"] == {"torque_limit_nm": 0.02,
                                                    "rate_limit_nm_per_s": 1000.0}
    ex = executor_for(res.controller)
    assert (ex.torque_limit_nm, ex.rate_limit_nm_per_s) == (0.02, 1000.0)
    rise = {f.name: f.value for f in res.figures if f.manoeuvre == "step_1nm"}["rise_time_s"]
    assert rise == math.inf


def test_compare_runs_and_reports_each_artifacts_limits(tmp_path: Path) -> None:
    from controllers.compare import run_comparison, write_report

    p = load_params()
    arts = {"pid": load_artifact("pid"),
            "pid_2nm": load_artifact(_with_limits(tmp_path, "pid", torque_limit_nm=0.02))}
    comp = run_comparison(arts, p, models=("nonlinear",), manoeuvres=("step_1nm",))
    rise = {name: next(f.value for f in comp.figures[(name, "nonlinear")]
                       if f.name == "rise_time_s") for name in arts}
    assert rise["pid"] == pytest.approx(0.106, abs=0.002)
    assert rise["pid_2nm"] == math.inf
    report = write_report(comp, [], tmp_path, {}, "eps_default", "eps-design compare").read_text()
    assert ("pid: motor torque limit 4 Nm, rate limit 1000 Nm/s; pid_2nm: motor torque limit "
            "0.02 Nm, rate limit 1000 Nm/s (as each artifact's design records)") in report

    same = run_comparison({"pid": arts["pid"]}, p, models=("linear",), manoeuvres=("step_1nm",))
    text = write_report(same, [], tmp_path, {}, "eps_default", "x").read_text()
    assert "motor torque limit 4 Nm, rate limit 1000 Nm/s (as each artifact's design records; " \
        "the service defaults if none)" in text


@pytest.mark.slow
def test_the_compensated_twin_keeps_its_bases_limits(tmp_path: Path) -> None:
    from controllers.friction_design import build_compensated

    _with_limits(tmp_path, "hinf_modified", torque_limit_nm=3.0, rate_limit_nm_per_s=800.0)
    path = build_compensated(load_params(), tmp_path)
    twin = load_artifact(path)
    assert twin.design["loop_limits"] == {"torque_limit_nm": 3.0, "rate_limit_nm_per_s": 800.0}
    ex = executor_for(twin)
    assert (ex.torque_limit_nm, ex.rate_limit_nm_per_s) == (3.0, 800.0)


@pytest.mark.parametrize(("limits", "shown"), [
    ({"torque_limit_nm": "abc"}, "design.loop_limits.torque_limit_nm = 'abc'"),
    ({"rate_limit_nm_per_s": None}, "design.loop_limits.rate_limit_nm_per_s = None"),
    ({"torque_limit_nm": True}, "design.loop_limits.torque_limit_nm = True"),
    ({"rate_limit_nm_per_s": 0}, "design.loop_limits.rate_limit_nm_per_s = 0"),
])
def test_a_recorded_limit_that_is_no_positive_number_is_one_line_naming_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], limits: dict, shown: str) -> None:
    # a hand-edited artifact: before, 'abc' and None were a ValueError / TypeError traceback
    # from float(), True ran at 1 Nm, and 0 was refused without saying where it came from;
    # the loader refuses it now, as it refuses every other malformed key of an artifact
    from controllers.cli import main

    path = _with_limits(tmp_path, "pid", **limits)
    code = main(["compare", str(path), "--quick", "--samples", "0",
                 "--out", str(tmp_path / "cmp")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert err[-1] == (f"error: {path}: {shown}: must be a positive, finite number")
    with pytest.raises(DesignError, match=r"^artifact pid: design\.loop_limits\."
                       r"torque_limit_nm = inf: must be a positive, finite number$"):
        loop_limits({"loop_limits": {"torque_limit_nm": math.inf}}, "pid")
    with pytest.raises(DesignError, match=r"^artifact pid: design\.loop_limits must be an "
                       r"object of torque_limit_nm and rate_limit_nm_per_s$"):
        loop_limits({"loop_limits": [2.0]}, "pid")
