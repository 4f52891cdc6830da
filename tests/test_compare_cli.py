"""``eps-design compare``: which controllers it compares by default, what it prints.

Before, the default was the five controllers of issue 3 without ``hinf_modified_fc``, so the
friction sweep and Table 3 of ``eps-design compare`` never showed the friction-compensated
artifact issue 7 asks to compare at every friction level; and the sweep's table was written
to compare.md only, not printed beside Table 3 and the Monte Carlo.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bench_sim.params import load_params
from controllers.cli import main
from controllers.montecarlo import batch_simulate, sample_params
from eps_rt.manoeuvres import get_manoeuvre


def test_the_default_comparison_includes_the_compensated_artifact(tmp_path: Path,
                                                                   capsys) -> None:
    assert main(["compare", "--models", "linear", "--samples", "0", "--no-friction-sweep",
                 "--out", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    table = out[out.index("Table 3, linear model"):out.index("Disturbances, linear model")]
    names = [line.split()[0] for line in table.splitlines()[4:] if line.strip()]
    assert names == ["hinf_modified", "hinf_modified_fc", "hinf_sksT", "pid", "cascade", "lqg"]
    # the compensated artifact's row is its own loop (12 states: the base's 10 + prefilter)
    fc = next(line for line in table.splitlines() if line.startswith("hinf_modified_fc"))
    assert fc.split()[1] == "12"


@pytest.mark.slow
def test_the_friction_sweep_table_is_printed(tmp_path: Path, capsys) -> None:
    assert main(["compare", "pid", "--models", "nonlinear", "--quick", "--samples", "0",
                 "--out", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    section = out[out.index("Friction sweep"):]
    lines = section.splitlines()
    assert lines[1].split()[:3] == ["controller", "model", "friction"]
    assert "20deg recovery s" in lines[1] and "500N recovery s" in lines[1]
    rows = [line.split() for line in lines[2:] if line.startswith("pid ")]
    assert [(r[1], r[2]) for r in rows] == [("nonlinear", "0"), ("nonlinear", "100")]
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert "| pid | nonlinear | 100 |" in md


def test_the_monte_carlo_reports_progress_inside_a_long_manoeuvre() -> None:
    lines: list[str] = []
    samples = sample_params(load_params(), 2, seed=3)
    t, _, y = batch_simulate("pid", samples, "step_1nm", progress=lines.append, every_s=0.0)
    assert y.shape == (2, t.size) == (2, get_manoeuvre("step_1nm").time_grid(1e-3).size)
    assert len(lines) == t.size  # every_s = 0: a line per step
    assert lines[-1] == f"monte carlo pid: step_1nm {t[-1]:.1f} of {t[-1]:.1f} s simulated " \
                        "(2 samples)"


def test_a_comparison_without_a_sweep_model_says_the_sweep_was_skipped(tmp_path: Path,
                                                                        capsys) -> None:
    # the sweep runs on the nonlinear and detailed models: with --models linear it was left
    # out without a word, though the sweep is on by default
    assert main(["compare", "pid", "--models", "linear", "--samples", "0", "--out",
                 str(tmp_path / "cmp")]) == 0
    err = capsys.readouterr().err
    assert ("friction sweep skipped: it runs on the nonlinear and detailed models, and --models "
            "gave linear") in err
    assert "## Friction sweep" not in (tmp_path / "cmp" / "compare.md").read_text()


def test_the_report_names_the_command_that_made_it(tmp_path: Path) -> None:
    # compare.md's 'Command:' line was 'eps-design compare ' + sys.argv[2:]: run through
    # main(argv) (a script, this test) it named the calling program's arguments (here
    # pytest's) instead of the comparison's
    out = tmp_path / "my cmp"
    assert main(["compare", "pid", "--models", "linear", "--samples", "0",
                 "--no-friction-sweep", "--seed", "4", "--out", str(out)]) == 0
    md = (out / "compare.md").read_text()
    line = next(x for x in md.splitlines() if x.startswith("Command: "))
    assert line == (f"Command: `eps-design compare pid --models linear --samples 0 --seed 4 "
                    f"--no-friction-sweep --out '{out}'`")


def test_a_table_3_value_never_reads_as_meeting_a_target_it_fails() -> None:
    # 3 decimals (1 for a band) printed 0.2004 Nm against '<= 0.200' as '0.200 FAIL' and a
    # 15.96 Hz band against '>= 16.0' as '16.0 FAIL': the printed number met the printed
    # target beside its FAIL mark. The value now gets the decimals that show the miss.
    from controllers.compare import Comparison, table3
    from eps_rt.evaluation import TABLE2, Figure

    def fig(manoeuvre: str, name: str, value: float) -> Figure:
        q = next(q for q in TABLE2 if (q.manoeuvre, q.figure) == (manoeuvre, name))
        return Figure(manoeuvre, name, value, "", q, q.met_by(value))

    comp = Comparison()
    comp.orders["k"] = 4
    comp.figures[("k", "linear")] = [fig("step_1nm", "overshoot_nm", 0.0996),
                                     fig("step_1nm", "rise_time_s", 0.1000004),
                                     fig("step_1nm", "settling_time_s", 0.0504),
                                     fig("sine_1hz", "sine_max_deviation_nm", 0.2004),
                                     fig("frequency_response", "bandwidth_hz", 15.96)]
    row = table3(comp, "linear").splitlines()[-1]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells == ["k", "4", "0.100 ok", "0.1000004 FAIL", "0.050 ok", "-", "0.2004 FAIL",
                     "-", "15.96 FAIL"]


def test_the_report_shows_the_papers_table3_beside_ours(tmp_path: Path) -> None:
    """A control engineer reads our Table 3 against the paper's; compare.md had only ours.
    The paper's step figures as DESIGN.md quotes them: modified robust 0.032 / 0.033 / 0.050,
    state controller - / 0.044 / 0.072, PID 0.039 / 0.016 / 0.164, cascade 0.058 / 0.202 /
    0.255, S/KS/T 0.094 / 0.093 / 0.236."""
    from controllers.compare import Comparison, write_report

    text = write_report(Comparison(), [], tmp_path, {}, "eps_default", "x").read_text()
    section = text[text.index("## The paper's Table 3, for comparison"):]
    rows = [line for line in section.splitlines() if line.startswith("| ")][1:]
    assert rows == ["| hinf_modified (modified robust) | 0.032 | 0.033 | 0.050 |",
                    "| lqg (state controller) | - | 0.044 | 0.072 |",
                    "| pid (PID) | 0.039 | 0.016 | 0.164 |",
                    "| cascade (cascade) | 0.058 | 0.202 | 0.255 |",
                    "| hinf_sksT (S/KS/T) | 0.094 | 0.093 | 0.236 |"]


def test_the_report_names_the_file_and_digest_of_each_artifact(tmp_path: Path) -> None:
    """An engineer's scratch build and the committed artifact have the same name inside;
    compare.md named a row by the word given ('pid', 'DIR/pid.json') and nothing else, so a
    report could not say which build of DIR/pid.json it measured."""
    import hashlib

    from eps_rt.resources import artifacts_dir

    mine = tmp_path / "scratch" / "pid.json"
    mine.parent.mkdir()
    mine.write_bytes((Path(artifacts_dir()) / "pid.json").read_bytes())
    from controllers.build import DEFAULT_DESIGN, build

    design = tmp_path / "mine.toml"
    design.write_bytes(DEFAULT_DESIGN.read_bytes() + b"# mine\n")
    assert build(["pid"], design, tmp_path / "built")[1] == []
    built = tmp_path / "built" / "pid.json"
    out = tmp_path / "cmp"
    assert main(["compare", "pid", str(mine), str(built), "--models", "linear", "--samples",
                 "0", "--no-friction-sweep", "--out", str(out)]) == 0
    md = (out / "compare.md").read_text()
    committed = (Path(artifacts_dir()) / "pid.json").resolve()
    sha = hashlib.sha256(committed.read_bytes()).hexdigest()
    assert f"| pid | {committed} | {sha} | not recorded |" in md
    assert f"| {mine} | {mine.resolve()} | {sha} | not recorded |" in md
    made = hashlib.sha256(design.read_bytes()).hexdigest()[:16]
    assert (f"| {built} | {built.resolve()} | {hashlib.sha256(built.read_bytes()).hexdigest()} "
            f"| {design.resolve()} (sha256 {made}) |") in md


def test_a_folder_compares_every_artifact_in_it(tmp_path: Path, capsys) -> None:
    """A scratch build folder (eps-design build --out DIR) against a committed artifact:
    'eps-design compare DIR pid' was 'cannot read controller artifact DIR: [Errno 21] Is a
    directory'. A folder is its *.json, the known controllers in their order."""
    from eps_rt.resources import artifacts_dir

    folder = tmp_path / "scratch"
    folder.mkdir()
    for name in ("cascade", "pid"):
        (folder / f"{name}.json").write_bytes((Path(artifacts_dir()) / f"{name}.json")
                                              .read_bytes())
    (folder / "DEFAULT").write_text("pid\n")   # not an artifact: left out
    assert main(["compare", str(folder), "pid", "--models", "linear", "--samples", "0",
                 "--no-friction-sweep", "--out", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    table = out[out.index("Table 3, linear model"):out.index("Disturbances, linear model")]
    names = [line.split()[0] for line in table.splitlines()[4:] if line.strip()]
    assert names == [str(folder / "pid.json"), str(folder / "cascade.json"), "pid"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["compare", str(empty), "--out", str(tmp_path / "cmp2")]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"error: {empty}: a folder without a controller artifact (*.json)")
    assert not (tmp_path / "cmp2").exists()


def test_a_hand_edited_design_file_record_is_shown_not_a_traceback(tmp_path: Path) -> None:
    # helper-63's review: design.design_file as a string (a hand-edited artifact) made
    # compare end in AttributeError ('str' object has no attribute 'get')
    import json

    from eps_rt.resources import artifacts_dir

    doc = json.loads((Path(artifacts_dir()) / "pid.json").read_text())
    doc["design"]["design_file"] = "my_design.toml"
    edited = tmp_path / "pid.json"
    edited.write_text(json.dumps(doc))
    out = tmp_path / "cmp"
    assert main(["compare", str(edited), "--models", "linear", "--samples", "0",
                 "--no-friction-sweep", "--out", str(out)]) == 0
    md = (out / "compare.md").read_text()
    assert "| 'my_design.toml' (not a {path, sha256} record) |" in md
