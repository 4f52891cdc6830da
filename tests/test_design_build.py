"""controllers.build's check that a discrete controller is itself stable, by hand-placed
poles: inside the unit circle, or an exact integrator at z = 1, and nothing else."""

from __future__ import annotations

import cmath

import numpy as np
import pytest

from controllers.build import _controller_stable
from controllers.simulate import DiscreteController


def _with_poles(*poles: complex) -> DiscreteController:
    blocks = []
    for z in poles:
        if abs(z.imag) > 0:
            r, phi = abs(z), cmath.phase(z)
            blocks.append(r * np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]]))
        else:
            blocks.append(np.array([[z.real]]))
    n = sum(b.shape[0] for b in blocks)
    A = np.zeros((n, n))
    i = 0
    for b in blocks:
        A[i:i + b.shape[0], i:i + b.shape[0]] = b
        i += b.shape[0]
    return DiscreteController("k", 1e-3, A, np.ones((n, 3)), np.ones((1, n)), np.zeros((1, 3)))


@pytest.mark.parametrize(("poles", "stable"), [
    ((0.5, 0.99), True),
    ((1.0, 0.9), True),                          # the integrator of a PI: allowed
    ((1.0 + 5e-10, 0.9), True),                  # an integrator within rounding
    ((1.0 + 5e-7, 0.9), False),                  # near 1 but outside: grows
    ((1.001, 0.9), False),                       # 0.1 % outside: grows
    ((1.05,), False),
    ((-1.0,), False),                            # on the circle at z = -1: oscillates
    ((0.99999999,), True),                       # just inside
    ((cmath.exp(0.25j * cmath.pi),), False),     # on the circle, not at 1
    ((0.999 * cmath.exp(0.25j * cmath.pi),), True),
])
def test_only_poles_inside_the_circle_or_an_integrator_at_1_pass(poles, stable) -> None:
    assert _controller_stable(_with_poles(*poles)) is stable


def test_a_controller_without_states_is_stable() -> None:
    c = DiscreteController("k", 1e-3, np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((1, 0)),
                           np.zeros((1, 3)))
    assert _controller_stable(c) is True


def test_a_full_order_loop_that_is_unstable_stops_the_build_with_its_radius() -> None:
    """The shipped PID with kp = 1 (five times its 0.2): the sampled loop's largest pole is
    just outside the unit circle (1.016); the build stops there, naming the loop and its
    radius, before any order search (which would only say that no order passes)."""
    from bench_sim.params import load_params
    from controllers.build import build_one, load_design
    from eps_rt.errors import DesignError

    doc = load_design()
    doc["pid"] = dict(doc["pid"], kp=1.0)
    p = load_params()
    with pytest.raises(DesignError) as info:
        build_one("pid", doc, p, nonlinear_plant=None)
    text = str(info.value)
    assert text.startswith("pid: the full-order discrete controller does not stabilise the "
                           "sampled loop (loop |z|max = ")
    rho = float(text.split("|z|max = ")[1].split(")")[0])
    assert 1.0 < rho < 1.05


def test_a_controller_whose_loop_is_unstable_only_when_a_mass_sticks_is_refused() -> None:
    """The shipped PID with kp = 0.5: the nominal sampled loop is stable (|z| 0.996) but the
    one with the rack stuck is not (1.003): every friction linearisation must be stable
    (robust_stability, the default), so the build refuses the only order there is and names
    the stuck case; no nonlinear run is needed to see it."""
    from bench_sim.params import load_params
    from controllers.build import build_one, load_design
    from eps_rt.errors import DesignError

    doc = load_design()
    doc["pid"] = dict(doc["pid"], kp=0.5)
    with pytest.raises(DesignError) as info:
        build_one("pid", doc, load_params(), nonlinear_plant=None)
    text = str(info.value)
    assert text.startswith("pid: no order in 2..2 passes the checks (last: order 2: sampled "
                           "loop unstable (nominal |z| 0.99"), text
    worst = float(text.split("stuck: rac |z| ")[1].split(")")[0])
    assert worst > 1.0
    # and which design file and table: the line named neither
    from controllers.build import DEFAULT_DESIGN
    assert text.endswith(f")); in {DEFAULT_DESIGN} [pid]"), text


def test_the_artifact_records_the_design_file_and_the_shared_settings_it_was_built_from(
        tmp_path) -> None:
    """An engineer's copy of the design file: the artifact names that file and the SHA-256
    of its bytes (what `sha256sum` prints), and records [reduction] and the effective
    robust-stability flag, which are not in the controller's own table: without them the
    artifact did not say how to build it again."""
    import hashlib
    import json

    from controllers.build import DEFAULT_DESIGN, build

    design = tmp_path / "mine.toml"
    design.write_bytes(DEFAULT_DESIGN.read_bytes() + b"# my copy\n")
    results, errors = build(["pid"], design, tmp_path / "art")
    assert errors == [] and len(results) == 1
    d = json.loads((tmp_path / "art" / "pid.json").read_text())["design"]
    assert d["design_file"] == {"path": str(design.resolve()),
                                "sha256": hashlib.sha256(design.read_bytes()).hexdigest()}
    assert d["reduction"] == {"velocity_scale_radps": 15.0, "slow_hz": 0.5, "prewarp_hz": 0.0}
    assert d["robust_stability"] is True   # [acceptance]'s, pid's table has none
    assert d["settings"]["kp"] == 0.2


def test_the_build_summary_prints_every_table2_figure_not_only_the_misses(capsys,
                                                                         tmp_path) -> None:
    """The summary row gave '5/7 met' and the misses' values: the met figures (the step,
    the slow sines), which a retune moves too, were only in the artifact's JSON."""
    import json

    from controllers.cli import main

    assert main(["build", "pid", "--out", str(tmp_path)]) == 0
    row = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("pid "))
    req = json.loads((tmp_path / "pid.json").read_text())["design"]["requirements"]
    labels = {"step_1nm.overshoot_nm": "Omax", "step_1nm.rise_time_s": "tris",
              "step_1nm.settling_time_s": "tset",
              "sine_0.2hz.sine_max_deviation_nm": "sine 0.2 Hz",
              "sine_1hz.sine_max_deviation_nm": "sine 1 Hz",
              "sine_3hz.sine_max_deviation_nm": "sine 3 Hz",
              "frequency_response.bandwidth_hz": "band"}
    met, _, missed = row.partition("; MISS ")
    for key, label in labels.items():
        value = req[key]["value"]
        text = f"{label} {value:.1f}" if key.endswith("_hz") else f"{label} {value:.3f}"
        if req[key]["passed"]:
            assert text in met, (text, row)
        else:
            assert f"{text} ({req[key]['target']})" in missed, (text, row)
    assert f"{sum(v['passed'] is True for v in req.values())}/7 met: Omax " in met


def test_build_help_says_that_without_out_the_committed_artifacts_are_overwritten(
        capsys) -> None:
    """The help said only 'write controllers/artifacts/NAME.json': an engineer with a copy
    of the design file (--design COPY) was not told that the committed artifacts and DEFAULT
    are overwritten unless --out is given, nor what the exit status means."""
    import pytest

    from controllers.cli import main

    with pytest.raises(SystemExit) as info:
        main(["build", "--help"])
    assert info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "Without --out, DIR is controllers/artifacts: the committed artifacts are " \
           "overwritten, also with --design; try a retune with --design COPY --out DIR." in text
    assert "Exit status 0 when every named controller was written (also with a MISS), 1 " \
           "when one was not" in text


def test_a_refused_build_says_it_wrote_nothing_and_names_no_folder_it_did_not_make(
        capsys, tmp_path) -> None:
    """A negative W_S corner: the build refused it (exit 1, one error line) but closed with
    'wrote 0 artifact(s) to DIR', a folder it had not created."""
    from controllers.build import DEFAULT_DESIGN
    from controllers.cli import main

    old = 'w_s = { kind = "lowpass", m = 2.2, a = 1.0e-3, f_hz = 12.5 }'
    text = DEFAULT_DESIGN.read_text()
    assert text.count(old) == 1
    design = tmp_path / "mine.toml"
    design.write_text(text.replace(old, old.replace("12.5", "-12.5")))
    out = tmp_path / "art"
    assert main(["build", "hinf_modified", "--design", str(design), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"error: {design} [hinf_modified].w_s: 'f_hz' must be > 0, got -12.5")
    assert err[-2].startswith("wrote nothing in ") and err[-2].endswith(f" s ({out} not created)")
    # the error once, not also as a progress line
    assert sum("'f_hz' must be > 0" in line for line in err) == 1, err
    assert err[-3].endswith("] hinf_modified: not written (the error is at the end)"), err
    assert not out.exists()
    out.mkdir()
    assert main(["build", "hinf_modified", "--design", str(design), "--out", str(out)]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-2].endswith(f"({out} left as it was)")
    assert list(out.iterdir()) == []


def _friction_copy(tmp_path, old: str, new: str):
    from controllers.friction_settings import DEFAULT_SETTINGS_PATH

    text = DEFAULT_SETTINGS_PATH.read_text()
    assert text.count(old) == 1
    path = tmp_path / "my_friction.toml"
    path.write_text(text.replace(old, new))
    return path


def test_build_reads_a_copy_of_the_friction_settings_before_any_synthesis(capsys,
                                                                         tmp_path) -> None:
    """The twin hinf_modified_fc was always built from controllers/data/friction.toml: no
    option took a copy (eps-design build --friction: 'unrecognized arguments', exit 2). A
    misspelt key in the copy is refused before hinf_modified is designed or written."""
    from controllers.cli import main

    friction = _friction_copy(tmp_path, "coulomb_fraction = 0.53", "coulomb_fractio = 0.53")
    out = tmp_path / "art"
    assert main(["build", "hinf_modified", "--friction", str(friction), "--out",
                 str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"error: friction settings '{friction}' [coulomb_feedforward]: "
                              f"unknown key 'coulomb_fractio'"), err[-1]
    assert not any("continuous controller" in line for line in err)   # nothing designed
    assert not out.exists()
    # the settings belong to hinf_modified's twin: with pid alone they would do nothing
    assert main(["build", "pid", "--friction", str(friction), "--out", str(out)]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"error: friction settings '{friction}' are used only when hinf_modified is built "
        f"(for its twin hinf_modified_fc)")


@pytest.mark.slow
def test_the_twin_is_built_with_the_friction_settings_given(tmp_path) -> None:
    import json

    from controllers.build import build

    friction = _friction_copy(tmp_path, "coulomb_fraction = 0.53", "coulomb_fraction = 0.4")
    results, errors = build(["hinf_modified"], None, tmp_path / "art",
                            friction_path=friction)
    assert errors == [] and len(results) == 1
    twin = json.loads((tmp_path / "art" / "hinf_modified_fc.json").read_text())
    assert twin["friction_compensation"]["design"]["settings"]["coulomb_fraction"] == 0.4
    # and says which file they came from, as the base names its design file
    import hashlib

    assert twin["design"]["friction_settings_file"] == {
        "path": str(friction.resolve()),
        "sha256": hashlib.sha256(friction.read_bytes()).hexdigest()}
    assert twin["design"]["design_file"]["path"] == "controllers/data/design.toml"
