"""A controller from another tool: what the loader refuses it refuses in one line, through the
real command (eps-rt run --print-config), before a bus opens; what it takes, the run builds."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from eps_rt.artifact import INPUTS, OUTPUTS, parse_artifact
from eps_rt.cli import main
from eps_rt.errors import ArtifactError
from eps_rt.executor import ControllerExecutor, observer_gain

# --- refusals, through the real command line ------------------------------------------------

def _pi(**changes: object) -> dict:
    doc = {"format": "eps-rt-controller/1", "name": "my_pi", "dt": 0.001,
           "inputs": list(INPUTS), "outputs": list(OUTPUTS),
           "A": [[1.0]], "B": [[-0.001, 0.001, 0.0]], "C": [[2.0]],
           "D": [[-0.051, 0.051, 0.0]], "design": {}}
    doc.update(changes)
    return doc


_ROTATION = np.array([[1.0, 0.3], [0.2, 1.1]])


def _rotated(A: list, B: list, C: list) -> dict:
    """The same controller in other state coordinates, x' = T x."""
    T = _ROTATION
    Ti = np.linalg.inv(T)
    return {"A": (T @ np.array(A) @ Ti).tolist(), "B": (T @ np.array(B)).tolist(),
            "C": (np.array(C) @ Ti).tolist()}


_DOUBLE = {"A": [[1.0, 1.0], [0.0, 1.0]], "B": [[0.0, 0.001, 0.0], [-0.001, 0.001, 0.0]],
           "C": [[1.0, 0.0]]}
_HIDDEN = {"A": [[1.0, 0.0], [0.0, 0.5]], "B": [[-0.001, 0.001, 0.0], [0.0, 1.0, 0.0]],
           "C": [[0.0, 1.0]]}

# two integrators (A = I): one output sees one combination of them, whatever C is (here
# 2 x1 + x2); x1 - 2 x2 drifts unseen
_HIDDEN_OF_TWO = {"A": [[1.0, 0.0], [0.0, 1.0]], "B": [[-0.001, 0.001, 0.0], [0.0, 0.001, 0.0]],
                  "C": [[2.0, 1.0]], "D": [[0.0, 0.0, 0.0]]}

REFUSED = [
    # a double integrator (ZOH image of 1/s^2 at dt = 1): the module said refused, it loaded
    ("double_integrator", _pi(**_DOUBLE),
     "A has a double integrator at z = 1 (2 eigenvalues there, 1 independent: a Jordan block,"
     " whose state ramps even with zero input); integrators must be simple"),
    # the same in other coordinates: 'unstable eigenvalue z = 1 (|z| = 1.00000001 > 1)'
    ("double_integrator_rotated", _pi(**_rotated(**_DOUBLE)),
     "A has a double integrator at z = 1 (2 eigenvalues there, 1 independent"),
    # 'z = 1 (|z| = 1.0000005 > 1)': z shown to 6 digits said 1 and called it unstable
    ("slightly_unstable", _pi(A=[[1.0000005]]),
     "A has an unstable eigenvalue z = 1.0000005 (|z| = 1.0000005 > 1)"),
    # loaded; the run printed numpy's RuntimeWarnings and 'a mode on the unit circle is not
    # visible', which it is
    ("c_beyond_squares", _pi(C=[[1e300]]),
     "C is too large: the sum of its squares overflows a float64 (largest |entry| 1e+300), and"
     " the executor's anti-windup divides by it"),
    # MATLAB's jsonencode: a 1x1 matrix as a number, a row flat, NaN/Inf as null
    ("matlab_scalar", _pi(A=1.0),
     "A must be a list of rows, got the number 1.0: a 1x1 matrix is [[1.0]]"),
    ("matlab_flat_row", _pi(D=[-0.051, 0.051, 0.0]),
     "D must be a list of rows (lists of numbers), got a flat list (3 numbers): one row is"
     " written [[...]]"),
    ("matlab_null", _pi(C=[[None]]),
     "C[0][0] = null is not a number (MATLAB's jsonencode writes NaN and Inf as null)"),
    ("extra_key", _pi(comment="exported from MATLAB R2024b"),
     "unknown key(s) 'comment' (an artifact has format, name, dt, inputs, outputs, A, B, C, D,"
     " design and optionally friction_compensation; notes and provenance go into design)"),
]


@pytest.mark.parametrize(("case", "doc", "message"), REFUSED, ids=[c[0] for c in REFUSED])
def test_print_config_refuses_what_the_run_would(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str, doc: dict,
        message: str) -> None:
    path = tmp_path / f"{case}.json"
    path.write_text(json.dumps(doc))
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {path}: {message}"), err
    assert captured.out == "" and "Traceback" not in captured.err


def test_a_json_number_beyond_float64_is_said_as_written(tmp_path: Path) -> None:
    """1e400 in a file: Python's JSON reader makes it inf, and the refusal said
    'C[0][0] = inf is not finite' of a file that has no inf in it."""
    text = json.dumps(_pi()).replace('"C": [[2.0]]', '"C": [[1e400]]')
    with pytest.raises(ArtifactError, match=r"C\[0\]\[0\] = 1e400, beyond the float64 range$"):
        parse_artifact(text.encode(), source="f")
    text = json.dumps(_pi()).replace('"dt": 0.001', '"dt": -1e999')
    with pytest.raises(ArtifactError, match=r"^f: dt = -1e999, beyond the float64 range$"):
        parse_artifact(text.encode(), source="f")
    # NaN and Infinity tokens are what they say
    text = json.dumps(_pi()).replace('"C": [[2.0]]', '"C": [[Infinity]]')
    with pytest.raises(ArtifactError, match=r"C\[0\]\[0\] = inf is not finite$"):
        parse_artifact(text.encode(), source="f")


@pytest.mark.parametrize("hidden", [_HIDDEN, _HIDDEN_OF_TWO], ids=["one", "of_two"])
def test_an_integrator_c_does_not_see_loads_and_only_anti_windup_refuses_it(
        hidden: dict) -> None:
    """The executor's documented API runs such an artifact with anti_windup=False, so the
    loader takes it; the service (anti-windup always on) cannot."""
    artifact = parse_artifact(json.dumps(_pi(**hidden)).encode(), source="f")
    with pytest.raises(ArtifactError, match="anti-windup: no stabilising observer gain"):
        ControllerExecutor(artifact, torque_limit_nm=4.0, rate_limit_nm_per_s=1000.0)
    ControllerExecutor(artifact, torque_limit_nm=4.0, rate_limit_nm_per_s=1000.0,
                       anti_windup=False)


@pytest.mark.xfail(strict=True, reason="defect for the lead (eps_rt/cli/run.py): "
                   "--print-config loads the artifact but builds no executor, so it passes an "
                   "integrator C does not see, which the run then refuses ('anti-windup: ... "
                   "use anti_windup=False', an API argument, without the file's name)")
def test_print_config_refuses_an_integrator_c_does_not_see(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "hidden.json"
    path.write_text(json.dumps(_pi(**_HIDDEN)))
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    assert capsys.readouterr().err.startswith(f"error: {path}: ")


# --- what the loader takes, the executor builds ---------------------------------------------

ACCEPTED = [
    ("pi", _pi()),
    ("pi_rotated_integrator_and_lag", _pi(**_rotated([[1.0, 0.0], [0.0, 0.5]],
                                                       [[-0.001, 0.001, 0.0], [0.0, 1.0, 0.0]],
                                                       [[2.0, 1.0]]))),
    # a hidden mode inside the unit circle is harmless (it decays): taken
    ("hidden_stable_mode", _pi(A=[[1.0, 0.0], [0.0, 0.5]],
                               B=[[-0.001, 0.001, 0.0], [0.0, 1.0, 0.0]], C=[[2.0, 0.0]])),
    ("static_gain", _pi(A=[], B=[], C=[[]], D=[[-0.2, 0.2, 0.0]])),
    ("huge_finite_gain", _pi(C=[[1e12]], D=[[-1e12, 1e12, 0.0]])),
    ("friction_null", _pi(friction_compensation=None)),
    ("c_zero_with_integrator", _pi(C=[[0.0]], D=[[-0.2, 0.2, 0.0]])),
]


@pytest.mark.parametrize(("case", "doc"), ACCEPTED, ids=[c[0] for c in ACCEPTED])
def test_what_the_loader_takes_the_run_builds_and_bounds(case: str, doc: dict) -> None:
    artifact = parse_artifact(json.dumps(doc).encode(), source=case, expected_dt_s=0.001)
    executor = ControllerExecutor(artifact, torque_limit_nm=4.0, rate_limit_nm_per_s=1000.0)
    executor.reset(0.0, 0.0, 0.0)
    previous = 0.0
    for k in range(200):
        u = executor.step(1.0, 0.5 * math.sin(k / 10), 3.0)
        assert abs(u) <= 4.0 and abs(u - previous) <= 1.0 + 1e-12
        previous = u


def test_a_c_the_loader_refuses_for_its_size_is_one_the_executor_cannot_build() -> None:
    """C = 1e300: C C^T overflows; the executor's observer gain was RuntimeWarnings and a
    refusal blaming an invisible mode, which the loader's line now replaces."""
    with np.errstate(all="ignore"), pytest.raises(ArtifactError, match="anti-windup"):
        observer_gain(np.array([[1.0]]), np.array([[1e300]]))
    observer_gain(np.array([[1.0]]), np.array([[1e150]]))     # 1e300 squared: loads, builds
    parse_artifact(json.dumps(_pi(C=[[1e150]])).encode(), source="f")
