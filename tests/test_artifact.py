"""Controller artifact: validation messages, bit-exact round trip, name lookup."""

from __future__ import annotations

import copy
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from eps_rt.artifact import (
    FORMAT,
    INPUTS,
    OUTPUTS,
    artifact_to_dict,
    dumps_artifact,
    load_artifact,
    parse_artifact,
    resolve_artifact_path,
    write_artifact,
)
from eps_rt.errors import ArtifactError
from eps_rt.resources import artifacts_dir

DT_S = 0.001


def _pi_doc() -> dict:
    """A discrete PI on e = r - T (Kp 2, Ki 50 /s, 1 ms) plus rotor-velocity damping 0.01."""
    return {
        "format": FORMAT,
        "name": "pi",
        "dt": DT_S,
        "inputs": list(INPUTS),
        "outputs": list(OUTPUTS),
        "A": [[1.0]],
        "B": [[0.05, -0.05, 0.0]],
        "C": [[1.0]],
        "D": [[2.0, -2.0, -0.01]],
        "design": {"method": "hand-written PI for tests"},
    }


def _raw(doc: dict) -> bytes:
    return json.dumps(doc).encode()


def test_valid_document_loads_with_shapes_and_hash() -> None:
    raw = _raw(_pi_doc())
    artifact = parse_artifact(raw, expected_dt_s=0.001)
    assert (artifact.name, artifact.dt_s, artifact.order) == ("pi", 0.001, 1)
    assert artifact.A.shape == (1, 1) and artifact.B.shape == (1, 3)
    assert artifact.C.shape == (1, 1) and artifact.D.shape == (1, 3)
    assert artifact.D.dtype == np.float64 and artifact.D[0, 2] == -0.01
    assert artifact.inputs == ("torque_ref_nm", "torque_nm", "rotor_velocity_radps")
    assert artifact.outputs == ("motor_torque_nm",)
    assert artifact.sha256 == hashlib.sha256(raw).hexdigest()
    assert artifact.friction_compensation is None
    with pytest.raises(ValueError, match="read-only"):
        artifact.A[0, 0] = 2.0


def _mutated(**changes: object) -> dict:
    doc = copy.deepcopy(_pi_doc())
    for key, value in changes.items():
        if value is KeyError:
            del doc[key]
        else:
            doc[key] = value
    return doc


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        (_mutated(format="eps-rt-controller/2"), "format is 'eps-rt-controller/2', expected"),
        (_mutated(B=KeyError, design=KeyError), "missing key.*B, design"),
        (_mutated(gain=3), "unknown key.*gain"),
        (_mutated(name=""), "name must be a non-empty string"),
        (_mutated(dt=0.0), "dt = 0.0 s must be positive"),
        (_mutated(dt=-0.001), "dt = -0.001 s must be positive"),
        (_mutated(dt="1 ms"), "dt must be a number in s"),
        (_mutated(inputs=["torque_nm", "torque_ref_nm", "rotor_velocity_radps"]),
         "inputs are .*expected"),
        (_mutated(outputs=["motor_current_a"]), "outputs are .*expected"),
        (_mutated(A=[[1.0, 0.0]]), r"A is 1x2, expected 1x1 \(n = 1 states, 3 inputs, 1 output\)$"),
        (_mutated(B=[[0.05, -0.05]]), r"B is 1x2, expected 1x3"),
        (_mutated(C=[[1.0, 0.0]]), r"C is 1x2, expected 1x1"),
        (_mutated(D=[[2.0, -2.0, 0.0], [0.0, 0.0, 0.0]]), r"D is 2x3, expected 1x3"),
        (_mutated(B=[[0.05, -0.05, 0.0], [1.0]]), "B row 1 has 1 entries, row 0 3"),
        (_mutated(D=[[2.0, "-2", 0.0]]), r"D\[0\]\[1\] = '-2' is not a number"),
        (_mutated(D=[[2.0, True, 0.0]]), r"D\[0\]\[1\] = True is not a number"),
        (_mutated(D=[[2.0, math.nan, 0.0]]), r"D\[0\]\[1\] = nan is not finite"),
        (_mutated(C=[[math.inf]]), r"C\[0\]\[0\] = inf is not finite"),
        (_mutated(A=[[1.01]]), r"unstable eigenvalue z = 1.01"),
        (_mutated(A=[[1.0 + 2e-9]]), "unstable eigenvalue"),
        (_mutated(A=[[-1.0]]), "marginal eigenvalue z = -1"),
        (_mutated(A=[[0.0, -1.0], [1.0, 0.0]], B=[[0, 0, 0], [1, 0, 0]], C=[[1.0, 0.0]]),
         "marginal eigenvalue"),  # +-j: an undamped oscillator, not an integrator
        (_mutated(design=["x"]), "design must be an object"),
        (_mutated(friction_compensation="coulomb"), "friction_compensation must be an object"),
        (_mutated(friction_compensation={"kind": "no-such-kind"}),
         "unsupported friction_compensation kind 'no-such-kind'"),
        # a list is no string (and unhashable: a lookup of it among the kinds is a TypeError)
        (_mutated(friction_compensation={"kind": ["coulomb_feedforward"]}),
         "friction_compensation has no string 'kind'$"),
        ([1, 2], "top level must be a JSON object"),
        # the cases below each kill a mutant of the loader that accepted them or raised a
        # traceback (AttributeError, TypeError) instead of the one-line refusal
        (_mutated(name="   "), "name must be a non-empty string"),      # blank, not empty
        (_mutated(name=5), "name must be a non-empty string"),          # .strip() of an int
        (_mutated(dt=True), "dt must be a number in s, got True"),      # bool is an int
        (_mutated(dt=math.nan), "dt = nan s must be positive and finite"),
        (_mutated(dt=math.inf), "dt = inf s must be positive and finite"),
        (_mutated(inputs=dict.fromkeys(INPUTS, 0)), "inputs are .*expected"),  # keys match
        (_mutated(A="1.0"), "A must be a list of rows$"),
        (_mutated(A=[1.0]), r"A must be a list of rows \(lists of numbers\)"),
        (_mutated(D=[[2.0, -2.0]]), r"D is 1x2, expected 1x3"),
        (_mutated(A=[], B=[], C=[[], []], D=[[1.0, -1.0, 0.0]]), r"C is 2x0, expected 1x0"),
        # e^(+-j 1e-4): on the unit circle, 1e-4 from z = 1, so no integrator (1e-6)
        (_mutated(A=[[math.cos(1e-4), -math.sin(1e-4)], [math.sin(1e-4), math.cos(1e-4)]],
                  B=[[0, 0, 0], [1, 0, 0]], C=[[1.0, 0.0]]), "marginal eigenvalue"),
        # |z| = 1 - 5e-7 is on the unit circle to INTEGRATOR_TOLERANCE, far from z = 1
        (_mutated(A=[[-(1.0 - 5e-7)]]), "marginal eigenvalue"),
    ],
)
def test_invalid_documents_are_refused_in_one_line(doc: object, message: str) -> None:
    with pytest.raises(ArtifactError, match=message) as info:
        parse_artifact(_raw(doc), source="ctl.json")
    text = str(info.value)
    assert text.startswith("ctl.json: ") and "\n" not in text


#: A Coulomb feed-forward and a disturbance observer with every key (values of the shipped
#: design's order of magnitude); the tests below change only ``limit_nm``.
COULOMB = {"kind": "coulomb_feedforward", "coulomb_torque_nm": 0.05,
           "stribeck_torque_nm": 0.02, "stribeck_velocity_radps": 2.0,
           "rotor_torque_nm": 0.01, "rotor_velocity_scale_radps": 2.0,
           "velocity_scale_radps": 30.0, "velocity_deadband_radps": 1.0,
           "measured_velocity_gain": 1.0, "error_rate_gain_rad_per_nm": 0.13,
           "error_rate_filter_hz": 50.0, "velocity_filter_hz": 0.0,
           "reference_rate_gain_rad_per_nm": -1.24, "reference_rate_filter_hz": 20.0,
           "limit_nm": 0.2, "rate_limit_nm_per_s": 500.0}
OBSERVER = {"kind": "disturbance_observer", "inertia_kgm2": 2.4e-4, "torque_gain": 0.051,
            "stiffness_nm_per_rad": 0.013, "damping_nms_per_rad": 9.5e-4,
            "angle_leak_hz": 0.2, "filter_hz": 30.0, "delay_samples": 2, "limit_nm": 0.2,
            "rate_limit_nm_per_s": 500.0}


@pytest.mark.parametrize("spec", [COULOMB, OBSERVER], ids=["coulomb", "observer"])
@pytest.mark.parametrize("limit_nm", [1e6, 10.001])
def test_compensator_limit_beyond_the_motor_torque_request_is_refused(spec: dict,
                                                                      limit_nm: float) -> None:
    doc = _mutated(friction_compensation={**spec, "limit_nm": limit_nm})
    with pytest.raises(ArtifactError) as info:
        parse_artifact(_raw(doc), source="ctl.json")
    assert str(info.value) == (f"ctl.json: friction_compensation ({spec['kind']}): 'limit_nm' "
                               f"= {limit_nm:g} Nm beyond the +-10 Nm of MotorTorqueRequest "
                               f"(dbc/eps.dbc)")


@pytest.mark.parametrize("spec", [COULOMB, OBSERVER], ids=["coulomb", "observer"])
def test_compensator_limit_at_the_motor_torque_request_range_loads(spec: dict) -> None:
    doc = _mutated(friction_compensation={**spec, "limit_nm": 10.0})
    artifact = parse_artifact(_raw(doc))
    assert artifact.friction_compensation["limit_nm"] == 10.0


def test_compensator_bound_is_the_range_of_the_shipped_dbc() -> None:
    from eps_rt.dbc import load_dbc
    from eps_rt.friction import MOTOR_TORQUE_REQUEST_MAX_NM

    signal = load_dbc().get_message_by_name("EPS_MotorTorqueCmd").get_signal_by_name(
        "MotorTorqueRequest")
    assert (signal.minimum, signal.maximum) == (-MOTOR_TORQUE_REQUEST_MAX_NM,
                                                MOTOR_TORQUE_REQUEST_MAX_NM)


@pytest.mark.parametrize("a", [1.0, 1.0 + 5e-10, 1.0 - 5e-7, 0.999, -0.99, 0.0])
def test_integrators_and_stable_poles_are_accepted(a: float) -> None:
    assert parse_artifact(_raw(_mutated(A=[[a]]))).A[0, 0] == a


def test_bytes_that_are_no_json_text_are_one_line_errors() -> None:
    """Deeply nested JSON raises RecursionError and bad UTF-8 UnicodeDecodeError from
    json.loads, neither a JSONDecodeError: each is its own refusal, not a traceback."""
    for raw, message in ((b"[" * 100_000, "ctl.json: not an artifact (JSON nested too deeply)"),
                         (b'{"name": "\xe9"}', "ctl.json: not UTF-8 text (invalid continuation "
                                               "byte)")):
        with pytest.raises(ArtifactError) as info:
            parse_artifact(raw, source="ctl.json")
        assert str(info.value) == message


def test_a_folder_given_as_the_artifact_is_refused_naming_it(tmp_path: Path) -> None:
    folder = tmp_path / "ctl.json"
    folder.mkdir()
    with pytest.raises(ArtifactError) as info:
        load_artifact(folder)
    assert str(info.value) == (f"cannot read controller artifact {folder}: [Errno 21] Is a "
                               f"directory: '{folder}'")


def test_not_json_and_loop_period_mismatch() -> None:
    with pytest.raises(ArtifactError) as info:
        parse_artifact(b"{", source="x.json")
    assert str(info.value) == ("x.json: not JSON (Expecting property name enclosed in double "
                               "quotes at line 1 column 2)")
    with pytest.raises(ArtifactError, match=r"dt = 0.001 s does not match .* 0.0005 s \(2000 Hz\)"):
        parse_artifact(_raw(_pi_doc()), expected_dt_s=0.0005)


def test_loop_period_must_match_to_a_billionth() -> None:
    """DT_RELATIVE_TOLERANCE = 1e-9: a 1 ms design in a loop of 1.0000001 ms (1e-7 off, whose
    discretisation is not the design's) are refused; a period off by float rounding only
    (1e-12) is the same period."""
    with pytest.raises(ArtifactError, match=r"dt = 0.001 s does not match the loop period "
                                            r"0.0010000001 s \(1000 Hz\)$"):
        parse_artifact(_raw(_pi_doc()), expected_dt_s=0.001 * (1 + 1e-7))
    assert parse_artifact(_raw(_pi_doc()), expected_dt_s=0.001 * (1 + 1e-12)).dt_s == DT_S


def test_write_then_load_is_bit_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    n = 9
    A = rng.normal(size=(n, n))
    A *= 0.97 / max(abs(np.linalg.eigvals(A)))
    B = rng.normal(size=(n, 3)) * np.array([1.0 / 3.0, 1e-300, 5e-324])  # subnormals too
    C = rng.normal(size=(1, n)) * 1e12
    D = np.array([[-0.0, np.pi, -1.0 / 7.0]])
    path = write_artifact(tmp_path / "sub" / "hinf.json", name="hinf", dt_s=DT_S, A=A, B=B,
                          C=C, D=D, design={"gamma": np.float64(1.15), "order": np.int64(9),
                                            "hsv": np.array([3.0, 0.5])})
    artifact = load_artifact(path)
    for written, loaded in ((A, artifact.A), (B, artifact.B), (C, artifact.C), (D, artifact.D)):
        assert np.array_equal(written.view(np.uint64), loaded.view(np.uint64))  # bit for bit
    assert artifact.design == {"gamma": 1.15, "order": 9, "hsv": [3.0, 0.5]}
    assert artifact.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert artifact.raw == path.read_bytes()
    # written again from the loaded artifact: the same bytes
    assert dumps_artifact(artifact.to_dict()) == path.read_bytes()
    assert not list(path.parent.glob(".*.tmp"))


def test_write_refuses_invalid_and_writes_nothing(tmp_path: Path) -> None:
    target = tmp_path / "bad.json"
    with pytest.raises(ArtifactError, match=r"bad.json: A\[0\]\[0\] = nan is not finite"):
        write_artifact(target, name="bad", dt_s=DT_S, A=[[math.nan]], B=[[0, 0, 0]], C=[[1]],
                       D=[[0, 0, 0]], design={})
    with pytest.raises(ArtifactError, match="unstable eigenvalue"):
        write_artifact(target, name="bad", dt_s=DT_S, A=[[1.5]], B=[[0, 0, 0]], C=[[1]],
                       D=[[0, 0, 0]], design={})
    assert not target.exists()


def test_static_gain_of_order_zero(tmp_path: Path) -> None:
    path = write_artifact(tmp_path / "p.json", name="p", dt_s=DT_S, A=np.zeros((0, 0)),
                          B=np.zeros((0, 3)), C=np.zeros((1, 0)), D=[[1.5, -1.5, 0.0]],
                          design={"method": "P"})
    artifact = load_artifact(path)
    assert artifact.order == 0 and artifact.C.shape == (1, 0) and artifact.B.shape == (0, 3)


def test_bare_names_are_looked_up_in_the_artifacts_dir(tmp_path: Path) -> None:
    assert resolve_artifact_path("modified_hinf") == artifacts_dir() / "modified_hinf.json"
    assert resolve_artifact_path("x.json") == Path("x.json")
    assert resolve_artifact_path("dir/x") == Path("dir/x")
    with pytest.raises(ArtifactError, match=r"no controller artifact 'no_such_ctl' in .*available"):
        load_artifact("no_such_ctl")
    with pytest.raises(ArtifactError) as info:
        load_artifact(tmp_path / "none.json")
    assert str(info.value) == f"controller artifact {tmp_path / 'none.json'} does not exist"


def test_artifact_to_dict_is_the_documented_format() -> None:
    doc = artifact_to_dict(name="pi", dt_s=DT_S, A=[[1.0]], B=[[0.05, -0.05, 0.0]], C=[[1.0]],
                           D=[[2.0, -2.0, -0.01]], design={"method": "hand-written PI for tests"})
    assert doc == _pi_doc()


@pytest.mark.parametrize("path", sorted(artifacts_dir().glob("*.json")), ids=lambda p: p.stem)
def test_every_committed_artifact_loads(path: Path) -> None:
    """Found by its bare name, named as its file, on the design's 1 kHz loop, its matrices
    consistent with its order and its poles inside the unit circle by numpy's own eigenvalues
    (before: only order >= 0 and dt > 0, true of any artifact the loader accepts)."""
    import tomllib

    from controllers.build import DEFAULT_DESIGN

    artifact = load_artifact(path.stem)
    assert artifact.name == path.stem
    assert artifact.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    with open(DEFAULT_DESIGN, "rb") as fh:
        assert artifact.dt_s == tomllib.load(fh)["loop"]["dt_s"] == 0.001
    n = artifact.order
    assert n >= 1 and artifact.A.shape == (n, n) and artifact.B.shape == (n, 3)
    assert artifact.C.shape == (1, n) and artifact.D.shape == (1, 3)
    assert np.max(np.abs(np.linalg.eigvals(artifact.A))) <= 1.0 + 1e-9
    assert np.all(np.isfinite(artifact.A)) and np.all(np.isfinite(artifact.D))


def test_default_names_the_artifact_in_the_default_file() -> None:
    from eps_rt.resources import artifacts_dir

    named = (artifacts_dir() / "DEFAULT").read_text(encoding="utf-8").strip()
    default = load_artifact("default")
    assert default.name == named
    assert default.sha256 == load_artifact(named).sha256


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_a_fifo_or_device_is_refused_not_opened(tmp_path: Path, kind: str) -> None:
    """'eps-rt run --controller c.json' (demo, replay --controller likewise) with c.json a FIFO
    hung in open() until killed, as the run config and the reference CSV did (a39e45a,
    f28ea06); /dev/null was read as an empty file ('not valid JSON')."""
    import os

    if kind == "fifo":
        path = tmp_path / "c.json"
        os.mkfifo(path)
    else:
        path = Path("/dev/null")
    with pytest.raises(ArtifactError) as info:
        load_artifact(path)
    assert str(info.value) == (f"controller artifact {path}: a device, FIFO or socket, not a "
                               f"regular file")


@pytest.mark.parametrize(("edit", "message"), [
    (lambda text: text.replace('[[1.0]]', '[[1' + '0' * 400 + ']]', 1),
     "A[0][0] = an integer of 401 digits, beyond the float64 range"),
    (lambda text: text.replace('[[1.0]]', '[[-1' + '0' * 400 + ']]', 1),
     "A[0][0] = an integer of 401 digits, beyond the float64 range"),
    (lambda text: text.replace('"dt": 0.001', '"dt": 1' + '0' * 400),
     "dt = an integer of 401 digits, beyond the float64 range"),
    (lambda text: text.replace('"dt": 0.001', '"dt": 1' + '0' * 5000),
     "not an artifact (Exceeds the limit (4300 digits) for integer string conversion: value "
     "has 5001 digits)"),
])
def test_an_integer_beyond_the_float_range_is_refused_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: object, message: str) -> None:
    """JSON integers are Python ints of any size: 1e400 written as digits was an OverflowError
    of math.isfinite/float (a traceback of 'eps-rt run --controller'), beyond 4300 digits a
    ValueError of json.loads itself; each is one line, exit 1, nothing sent."""
    from eps_rt.cli import main

    path = tmp_path / "big.json"
    path.write_text(edit(json.dumps(_pi_doc())))
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"error: {path}: {message}\n"


def test_a_dt_off_in_the_seventh_digit_shows_both_periods_apart(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """dt = 0.0010000001 at 1 kHz was refused as 'dt = 0.001 s does not match the loop period
    0.001 s': both at six digits (:g), a refusal that contradicts itself. Where the short
    forms agree the numbers are shown in full."""
    from eps_rt.cli import main

    path = tmp_path / "ctl.json"
    path.write_text(json.dumps(_mutated(dt=0.0010000001)))
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    assert capsys.readouterr().err == (f"error: {path}: dt = 0.0010000001 s does not match the "
                                       f"loop period 0.001 s (1000 Hz)\n")
    path.write_text(json.dumps(_mutated(dt=0.002)))        # apart at :g: as before
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    assert capsys.readouterr().err == (f"error: {path}: dt = 0.002 s does not match the loop "
                                       f"period 0.001 s (1000 Hz)\n")


def test_the_compensator_is_checked_at_the_artifacts_own_dt() -> None:
    """A 2 ms artifact's Nyquist frequency is 250 Hz: a 300 Hz filter of its compensator is
    refused, though it would pass at 1 ms."""
    doc = _mutated(dt=0.002, friction_compensation={**COULOMB, "error_rate_filter_hz": 300.0})
    with pytest.raises(ArtifactError) as info:
        parse_artifact(_raw(doc), source="ctl.json")
    assert str(info.value) == ("ctl.json: friction_compensation (coulomb_feedforward): "
                               "'error_rate_filter_hz' = 300 Hz must be below Nyquist, 250 Hz")


def test_write_then_load_keeps_the_friction_compensation(tmp_path: Path) -> None:
    doc = _pi_doc()
    path = write_artifact(tmp_path / "fc.json", name="fc", dt_s=DT_S, A=doc["A"], B=doc["B"],
                          C=doc["C"], D=doc["D"], design=doc["design"],
                          friction_compensation=COULOMB)
    assert load_artifact(path).friction_compensation == COULOMB


@pytest.mark.parametrize("value", [math.inf, 0.0, 0])
def test_a_designed_limit_of_zero_or_infinity_refuses_the_artifact(value: float) -> None:
    """design.loop_limits is taken as the service's limit: 0 Nm commands nothing, inf no
    bound at all (a mutant checking only > 0 took inf, one checking >= 0 took 0)."""
    doc = _mutated(design={"method": "PI", "loop_limits": {"torque_limit_nm": value}})
    with pytest.raises(ArtifactError) as info:
        parse_artifact(_raw(doc), source="ctl.json")
    assert str(info.value) == (f"ctl.json: design.loop_limits.torque_limit_nm = {value!r}: "
                               f"must be a positive, finite number")


def test_designed_limits_are_floats_like_the_config_keys() -> None:
    from eps_rt.artifact import designed_limits

    limits = designed_limits({"loop_limits": {"torque_limit_nm": 3, "rate_limit_nm_per_s": 800}})
    assert limits == {"torque_limit_nm": 3.0, "rate_limit_nm_per_s": 800.0}
    assert all(type(value) is float for value in limits.values())


@pytest.mark.parametrize("name", ["pi\nX", "pi\x1b[2J", "pi\tpi"])
def test_a_name_with_a_control_character_is_refused(name: str) -> None:
    # the name goes into the start-up line and /eps/event texts: a newline split them
    with pytest.raises(ArtifactError) as caught:
        parse_artifact(_raw(_mutated(name=name)), source="F")
    assert str(caught.value) == f"F: name {name!r} holds a control character"


def test_an_artifact_in_utf16_is_refused_as_not_utf8() -> None:
    # json.loads takes UTF-16 and UTF-32 bytes as well; an artifact is UTF-8 JSON
    raw = json.dumps(_pi_doc()).encode("utf-16")
    with pytest.raises(ArtifactError, match=r"^F: not UTF-8 text \("):
        parse_artifact(raw, source="F")
    assert parse_artifact(_raw(_pi_doc()), source="F").name == "pi"


def test_an_artifact_in_utf8_with_a_byte_order_mark_still_loads() -> None:
    # json.loads took UTF-8 bytes with a BOM (an editor's 'UTF-8 with BOM'), as RFC 8259
    # allows; decoding as plain UTF-8 (fe906dc) made that file, and the controller.json a
    # log attaches byte for byte from it, 'not JSON (Unexpected UTF-8 BOM ...)': a run's log
    # that replayed before no longer did
    raw = _raw(_pi_doc())
    with_bom = parse_artifact(b"\xef\xbb\xbf" + raw, source="F")
    plain = parse_artifact(raw, source="F")
    assert with_bom.name == plain.name == "pi"
    assert np.array_equal(with_bom.A, plain.A) and np.array_equal(with_bom.D, plain.D)
    assert with_bom.dt_s == plain.dt_s


def test_a_friction_parameter_too_large_for_a_float_is_one_line_not_a_traceback(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # e04a89a refused such integers in A, B, C, D and dt; one in friction_compensation made
    # math.isfinite raise OverflowError: eps-rt run --controller F ended in a traceback
    from eps_rt.cli import main

    doc = json.loads(resolve_artifact_path("hinf_modified_fc").read_text())
    doc["friction_compensation"]["coulomb_torque_nm"] = 10 ** 400
    path = tmp_path / "fc.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ArtifactError) as caught:
        load_artifact(path)
    assert str(caught.value).endswith(
        "friction_compensation (coulomb_feedforward): 'coulomb_torque_nm' = an integer of "
        "401 digits, beyond the float64 range")
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1 and "401 digits" in err


_LONG = 10 ** 100           # 101 digits: within the float range, so no beyond_float refusal


def _with_friction(key: str, value: object) -> dict:
    doc = json.loads(resolve_artifact_path("hinf_modified_fc").read_text())
    doc["friction_compensation"][key] = value
    return doc


@pytest.mark.parametrize(("doc", "message"), [
    (_mutated(design={"method": "PI", "loop_limits": {"torque_limit_nm": -_LONG}}),
     "design.loop_limits.torque_limit_nm = a negative integer of 101 digits: must be a "
     "positive, finite number"),
    (_mutated(inputs=[10 ** 400, "torque_nm", "rotor_velocity_radps"]),
     "inputs are [an integer of 401 digits, 'torque_nm', 'rotor_velocity_radps'], expected "
     "['torque_ref_nm', 'torque_nm', 'rotor_velocity_radps']"),
    (_mutated(format=10 ** 400),
     "format is an integer of 401 digits, expected 'eps-rt-controller/1'"),
    (_mutated(dt="1" + "0" * 400), "dt must be a number in s, got a text of 401 digits"),
    (_mutated(A=[["1" + "0" * 400]]), "A[0][0] = a text of 401 digits is not a number"),
    (_with_friction("coulomb_torque_nm", -_LONG),
     "friction_compensation (coulomb_feedforward): 'coulomb_torque_nm' must be >= 0, got a "
     "negative integer of 101 digits"),
    (_with_friction("kind", "1" + "0" * 400),
     "unsupported friction_compensation kind a text of 401 digits (supported: "
     "coulomb_feedforward, disturbance_observer)"),
])
def test_a_long_integer_in_a_refusal_is_shown_by_its_length(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], doc: dict, message: str) -> None:
    """An artifact's refusal that echoed a long number printed all its digits (a 101-digit
    negative torque limit, a 401-digit input name): a line hundreds of columns wide that hid
    the key and the reason. The number is now said by its length, through 'eps-rt run'."""
    from eps_rt.cli import main

    path = tmp_path / "long.json"
    path.write_text(json.dumps(doc))
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"error: {path}: {message}\n"
