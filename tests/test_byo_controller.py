"""A controller from another tool: the README's python-control example runs in the demo with the
commands a hand computation gives, and what the loader refuses it refuses in one line, through
the real commands (eps-rt run --print-config, eps-rt replay --controller), before a bus opens."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eps_rt.artifact import INPUTS, OUTPUTS, load_artifact, parse_artifact
from eps_rt.cli import main
from eps_rt.errors import ArtifactError
from eps_rt.executor import ControllerExecutor, observer_gain
from eps_rt.logread import read_log

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BIN = Path(sys.executable).parent


def _readme_section() -> str:
    text = README.read_text()
    start = text.index("**Bring your own controller.**")
    return text[start:text.index("**Friction compensation interface**", start)]


def _readme_script() -> str:
    blocks = re.findall(r"```python\n(.*?)```", _readme_section(), flags=re.S)
    assert len(blocks) == 1, "the README's bring-your-own-controller example"
    return blocks[0]


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith(("EPS_RT_", "CAN_"))}


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The README's script run in a fresh folder, then its demo command: the folder."""
    folder = tmp_path_factory.mktemp("byo")
    env = _clean_env()
    subprocess.run([sys.executable, "-c", _readme_script()], cwd=folder, env=env, check=True,
                   timeout=120)
    demo = re.search(r"^eps-rt demo (.*?)\s*$", _readme_section(), flags=re.M)
    assert demo is not None
    out = subprocess.run([str(BIN / "eps-rt"), "demo", *demo[1].split()], cwd=folder, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    (folder / "demo.out").write_text(out.stdout)
    return folder


def test_the_readme_script_writes_the_tustin_pi_it_describes(example: Path) -> None:
    doc = json.loads((example / "my_pi.json").read_text())
    assert (doc["inputs"], doc["outputs"]) == (list(INPUTS), list(OUTPUTS))
    artifact = load_artifact(example / "my_pi.json", expected_dt_s=0.001)
    kp, ki, dt = 0.05, 2.0, 0.001                   # the script's numbers
    g = kp + ki * dt / 2
    # realisation-independent: the Tustin PI's direct feedthrough and first Markov parameter
    assert artifact.A.tolist() == [[1.0]]
    np.testing.assert_allclose(artifact.D, [[-g, g, 0.0]], rtol=1e-15)
    np.testing.assert_allclose(artifact.C @ artifact.B, [[-ki * dt, ki * dt, 0.0]], rtol=1e-15)
    # the README's own description of the file: A = 1, B = dt [-1, 1, 0], C = ki
    np.testing.assert_allclose(artifact.B, [[-dt, dt, 0.0]], rtol=1e-15)
    assert artifact.C.tolist() == [[ki]]


def test_the_demo_commands_are_the_hand_computed_pi(example: Path) -> None:
    cycles = read_log(example / "my_pi_demo" / "demo.mcap",
                      topics=["/eps/cycle"]).tables["/eps/cycle"].columns
    assert set(cycles["state"].astype(str)) == {"ACTIVE"}      # one activation, never stopped
    r, T = cycles["torque_ref_nm"], cycles["torque_nm"]
    assert float(np.max(r)) == 1.0 and len(r) == 1400           # the step ran
    kp, ki, dt = 0.05, 2.0, 0.001
    g = kp + ki * dt / 2
    e = T - r
    x = -g * e[0] / ki                                          # bumpless: u0 = 0
    for k in range(len(e)):
        u = ki * x + g * e[k]
        assert cycles["controller_torque_nm"][k] == pytest.approx(u, abs=1e-12), k
        x += dt * e[k]
    assert cycles["controller_torque_nm"][0] == 0.0
    # no limit bit (4 Nm, 1 Nm per cycle), so the command is that value on the 1 mNm grid
    assert np.max(np.abs(cycles["controller_torque_nm"])) < 4.0
    np.testing.assert_allclose(cycles["motor_torque_cmd_nm"],
                               np.round(cycles["controller_torque_nm"], 3), atol=1e-12)


def test_the_figures_the_readme_quotes_are_the_demos(example: Path) -> None:
    quoted = re.search(r"overshoots ([\d.]+) Nm, rises in ([\d.]+) s\s+and does not settle",
                       _readme_section())
    assert quoted is not None
    table = (example / "demo.out").read_text()
    assert re.search(rf"step_1nm\s+overshoot_nm\s+{re.escape(quoted[1])}\s", table), table
    assert re.search(rf"step_1nm\s+rise_time_s\s+{re.escape(quoted[2])}\s", table), table
    assert re.search(r"step_1nm\s+settling_time_s\s+never\s", table), table


def test_the_readme_dry_run_accepts_the_example_and_replay_runs_it(
        example: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    for key in [k for k in os.environ if k.startswith("EPS_RT_")]:
        monkeypatch.delenv(key)
    monkeypatch.chdir(example)
    assert main(["run", "--controller", "my_pi.json", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["service"]["controller"] == "my_pi.json"
    assert main(["replay", "my_pi_demo/demo.mcap"]) == 0
    assert "reproduced exactly: 1400 cycles of my_pi" in capsys.readouterr().out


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
    # a 1x1 matrix written flat: one number, said in the singular ('(1 numbers)' before)
    ("matlab_flat_1x1", _pi(A=[1.0]),
     "A must be a list of rows (lists of numbers), got a flat list (1 number): one row is"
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


def test_print_config_and_run_refuse_an_integrator_c_does_not_see(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--print-config loaded the artifact but built no executor, so it passed an integrator C
    does not see, which the run then refused when the service started: after creating the
    --log file, and without the file's name. Both now refuse it first, naming the file."""
    path = tmp_path / "hidden.json"
    path.write_text(json.dumps(_pi(**_HIDDEN)))
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: anti-windup: no stabilising observer gain"), err
    # what to do, for a user of the command line (it named only the API's anti_windup=False)
    assert "every integrator must be seen by C; remove the hidden one or make it" in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    log = tmp_path / "hidden.mcap"
    assert main(["run", "--controller", str(path), "-i", "virtual", "-c", "byo-hidden",
                 "--log", str(log), "--duration", "0.1", "--no-rt"]) == 1
    assert capsys.readouterr().err == err
    assert not log.exists()
    # the demo too: it refused it only once the folder and its log existed ('a refused demo
    # leaves none'), without the file's name
    folder = tmp_path / "demo"
    assert main(["demo", "--controller", str(path), "--manoeuvre", "step_1nm",
                 "--out", str(folder)]) == 1
    assert capsys.readouterr().err.splitlines()[-1] == err.strip()
    assert not folder.exists()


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


# --- naming the file ------------------------------------------------------------------------

def test_a_bare_name_of_a_file_here_says_to_give_its_path(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """'--controller my_pi' beside the my_pi.json just written looked among the committed
    artifacts only and said so, with no word of the file here."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "my_pi.json").write_text(json.dumps(_pi()))
    assert main(["run", "--controller", "my_pi", "--print-config"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: no controller artifact 'my_pi' in ")
    assert err[0].endswith("; a file here is named by its path: ./my_pi.json"), err
    assert main(["run", "--controller", "my_pi.json", "--print-config"]) == 0
    capsys.readouterr()
    assert main(["run", "--controller", "nosuch", "--print-config"]) == 1
    assert capsys.readouterr().err.strip().endswith("lqg, pid)")      # no file here: no hint


def test_a_controller_name_with_a_nul_is_a_one_line_refusal(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """service.controller = "a\\u0000b" in a TOML file ended eps-rt run (and --print-config,
    demo, bench) in a ValueError traceback ('embedded null byte') from open()."""
    config = tmp_path / "run.toml"
    config.write_text('[service]\ncontroller = "a\\u0000b"\n')
    assert main(["run", "--config", str(config), "--print-config"]) == 1
    captured = capsys.readouterr()
    assert captured.err == ("error: controller artifact 'a\\x00b': a file name cannot hold a"
                            " NUL character\n")


# --- a friction_compensation written by hand ------------------------------------------------

HAND_FRICTION = {
    "kind": "coulomb_feedforward", "coulomb_torque_nm": 0.02, "stribeck_torque_nm": 0.01,
    "stribeck_velocity_radps": 1.5, "velocity_scale_radps": 0.5,
    "velocity_deadband_radps": 0.3, "measured_velocity_gain": 1.0, "velocity_filter_hz": 0.0,
    "reference_rate_gain_rad_per_nm": 0.0, "reference_rate_filter_hz": 20.0,
    "error_rate_gain_rad_per_nm": 0.0, "error_rate_filter_hz": 20.0, "rotor_torque_nm": 0.0,
    "rotor_velocity_scale_radps": 1.0, "limit_nm": 0.5, "rate_limit_nm_per_s": 1000.0,
    "note": "written by hand",
}


def test_a_hand_written_coulomb_feedforward_is_the_readmes_formula() -> None:
    """With the filters and rate gains off, w_hat = w and f = (T_c + T_s / (1 + (w/w_st)^2))
    sgn_s(dz(w) / w_s), dz the shifted dead band the README writes out."""
    artifact = parse_artifact(json.dumps(_pi(friction_compensation=HAND_FRICTION)).encode(),
                              source="f", expected_dt_s=0.001)
    executor = ControllerExecutor(artifact, torque_limit_nm=4.0, rate_limit_nm_per_s=1000.0)
    executor.reset(0.0, 0.0, 0.0)
    p = HAND_FRICTION

    def smooth_sign(x: float) -> float:
        return x / math.sqrt(1.0 + x * x)

    checked = 0
    for k in range(600):
        w = 3.0 * math.sin(k / 40)
        executor.step(0.0, 0.0, w)
        d = p["velocity_deadband_radps"]
        dz = w - math.copysign(d, w) if abs(w) > d else 0.0
        amplitude = p["coulomb_torque_nm"] + p["stribeck_torque_nm"] / (
            1.0 + (w / p["stribeck_velocity_radps"]) ** 2)
        expected = amplitude * smooth_sign(dz / p["velocity_scale_radps"])
        assert executor.last_friction_nm == pytest.approx(expected, abs=1e-15), k
        checked += expected != 0.0
    assert checked > 400                    # most samples outside the dead band


def test_a_name_with_a_slash_is_refused_before_it_names_a_folder(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """name = 'my/pi' loaded, and 'eps-rt replay LOG --controller F' then ended in a ValueError
    traceback (pathlib's 'Invalid name' for the LOG_vs_my/pi folder)."""
    from eps_rt.synthlog import pi_artifact_bytes, write_lockstep_log

    log = tmp_path / "run.mcap"
    write_lockstep_log(log, pi_artifact_bytes(), lambda t: 1.0, 50)
    other = tmp_path / "slash.json"
    other.write_text(json.dumps(_pi(name="PI/lead")))
    assert main(["replay", str(log), "--controller", str(other)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {other}: name 'PI/lead' holds a '/' (it names files, e.g. replay's"
                   " comparison folder): write it without one"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap", "slash.json"]


def test_inputs_in_another_order_are_refused_saying_what_to_permute(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A controller exported with its own input order (torque first) was refused as 'inputs
    are [...], expected [...]' with no word that B and D are what must change."""
    path = tmp_path / "reordered.json"
    path.write_text(json.dumps(_pi(inputs=["torque_nm", "torque_ref_nm",
                                           "rotor_velocity_radps"])))
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    assert capsys.readouterr().err == (
        f"error: {path}: inputs are ['torque_nm', 'torque_ref_nm', 'rotor_velocity_radps'],"
        " expected ['torque_ref_nm', 'torque_nm', 'rotor_velocity_radps']; the loader does not"
        " reorder: permute the columns of B and D to this order\n")
    # other names are not a permutation: no such advice
    path.write_text(json.dumps(_pi(inputs=["r", "T", "w"])))
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    assert capsys.readouterr().err.endswith("'rotor_velocity_radps']\n")


# --- write_artifact from a script -----------------------------------------------------------

def _write(path: Path, **changes: object) -> Path:
    from eps_rt.artifact import write_artifact

    given: dict = {"name": "my_pi", "dt_s": 0.001, "A": [[1.0]], "B": [[-0.001, 0.001, 0.0]],
                   "C": [[2.0]], "D": [[-0.051, 0.051, 0.0]], "design": {}}
    given.update(changes)
    return write_artifact(path, **given)


def test_write_artifact_refuses_a_complex_realisation_instead_of_dropping_its_imaginary_parts(
        tmp_path: Path) -> None:
    """A modal realisation (complex pair 0.5 +- 0.1j) was written with its imaginary parts
    dropped, with only numpy's ComplexWarning: another controller (0.5, 0.5) in the file."""
    path = tmp_path / "modal.json"
    A = np.diag([0.5 + 0.1j, 0.5 - 0.1j])
    with pytest.raises(ArtifactError, match=r"^artifact 'my_pi': A is complex \(A\[0\]\[0\] = "
                       r"\(0\.5\+0\.1j\)\): the file holds a real realisation"):
        _write(path, A=A, B=np.ones((2, 3)) * 1e-3, C=np.ones((1, 2)))
    assert not path.exists()
    # complex dtype with zero imaginary parts is the real matrix
    _write(path, A=np.array([[0.5 + 0j]]))
    assert load_artifact(path).A.tolist() == [[0.5]]


@pytest.mark.parametrize(("changes", "message"), [
    ({"A": [[0.5, 0.1], [0.2]]},
     "artifact 'my_pi': A is no matrix of numbers (setting an array element with a sequence)"),
    ({"C": [["two"]]}, "artifact 'my_pi': C is no matrix of numbers (could not convert string"
                       " to float"),
    ({"design": {"gamma": 1 + 2j}},
     "artifact 'my_pi': cannot write JSON: design: Object of type complex is not JSON"
     " serializable"),
])
def test_write_artifact_refuses_what_it_cannot_write_in_one_line(
        tmp_path: Path, changes: dict, message: str) -> None:
    """Each was a ValueError or TypeError of numpy or json (write_artifact documents
    ArtifactError)."""
    path = tmp_path / "bad.json"
    with pytest.raises(ArtifactError) as caught:
        _write(path, **changes)
    assert message in str(caught.value) and "\n" not in str(caught.value)
    assert not path.exists()


def test_a_key_given_twice_is_refused_not_the_last_one_taken(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """An edited copy with its old "A": [[0.5]] left above the new "A": [[1.0]] loaded the
    last one without a word (json.loads keeps it; other JSON readers keep the first)."""
    text = json.dumps(_pi(), indent=1).replace('"A": [', '"A": [[0.5]],\n "A": [', 1)
    path = tmp_path / "edited.json"
    path.write_text(text)
    assert text.count('"A"') == 2
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    assert capsys.readouterr().err == (f"error: {path}: key 'A' appears twice in one object"
                                       " (JSON readers differ on which one counts)\n")
    nested = json.dumps(_pi()).replace('"design": {}', '"design": {"kp": 1, "kp": 2}')
    with pytest.raises(ArtifactError, match=r"^f: key 'kp' appears twice in one object"):
        parse_artifact(nested.encode(), source="f")


def test_an_artifact_without_its_format_key_is_told_to_add_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A hand-written file without "format" was 'format is None, expected ...', a value the
    file does not hold."""
    doc = _pi()
    del doc["format"]
    path = tmp_path / "no_format.json"
    path.write_text(json.dumps(doc))
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    assert capsys.readouterr().err == (f"error: {path}: no format key: an artifact says"
                                       ' "format": "eps-rt-controller/1"\n')
