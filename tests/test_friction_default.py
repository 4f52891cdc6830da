"""The DEFAULT rule at its edges (docs/FRICTION.md section 6), and choose_default on the
committed artifacts.

The rule's own test (test_friction.py) has a candidate strictly better than its base
everywhere but the check it breaks; at the edges the rule's words decide: 'meets every
target the LTI one meets, more of them' (or all of them), 'does not enlarge the bump',
'misses no more targets at 50 and 150 %', 'on the detailed model at 50, 100 and 150 %'.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from controllers.friction_design import choose_default, default_rule

ARTIFACTS = Path(__file__).resolve().parents[1] / "controllers" / "artifacts"
S02, S1, S3 = ("sine_0.2hz:sine_max_deviation_nm", "sine_1hz:sine_max_deviation_nm",
               "sine_3hz:sine_max_deviation_nm")
BAND, SETTLE = "frequency_response:bandwidth_hz", "step_1nm:settling_time_s"


def _rows(base: dict, cand: dict, bump: tuple[float, float] = (0.05, 0.05)) -> dict:
    """``{(name, model, level): row}``: ``base`` / ``cand`` give the misses at
    ``(model, level)``, none where not given; ``bump`` the nominal bumps (base, candidate)."""
    rows = {}
    for model in ("nonlinear", "detailed"):
        for lv in (0.5, 1.0, 1.5):
            for name, misses, b in (("base", base, bump[0]), ("cand", cand, bump[1])):
                rows[(name, model, lv)] = {"misses": list(misses.get((model, lv), [])),
                                           "discontinuity_nm": b}
    return rows


def _failed(rows: dict) -> set[str]:
    return {k for k, ok in default_rule(rows, "base", "cand").items() if not ok}


def test_a_candidate_that_meets_every_target_as_its_base_does_may_be_the_default() -> None:
    # both meet all of Table 2 everywhere, the same bump: 'more of them (or all of them)'
    # holds, the bump is not enlarged; dropping 'or all of them' or making the comparisons
    # strict would keep a candidate that is as good everywhere from ever being chosen
    assert _failed(_rows({}, {})) == set()


def test_the_same_bump_and_the_same_number_of_misses_off_nominal_are_no_worse() -> None:
    # nominal: the candidate meets 3 Hz, which the base misses; at 50 and 150 % both miss
    # one target (other ones): 'no more' misses, not fewer
    base = {("nonlinear", 1.0): [S3], ("nonlinear", 0.5): [S3], ("nonlinear", 1.5): [BAND]}
    cand = {("nonlinear", 0.5): [BAND], ("nonlinear", 1.5): [S3]}
    assert _failed(_rows(base, cand, bump=(0.067, 0.067))) == set()
    assert _failed(_rows(base, cand, bump=(0.067, 0.0671))) == {"bump"}


@pytest.mark.parametrize(("where", "failed"), [
    (("nonlinear", 0.5), {"robust"}),
    (("nonlinear", 1.5), {"robust"}),
    (("detailed", 0.5), {"detailed"}),
    (("detailed", 1.0), {"detailed"}),
    (("detailed", 1.5), {"detailed"}),
])
def test_every_level_of_every_model_is_checked(where, failed) -> None:
    # one extra miss at one level of one model is enough to keep the base: at each of 50 and
    # 150 % on the four-mass model, at each of 50, 100 and 150 % on the detailed one
    base = {("nonlinear", 1.0): [S3]}
    assert _failed(_rows(base, {where: [S02]})) == failed


def test_off_nominal_misses_are_counted_on_the_four_mass_model() -> None:
    # the detailed model's extra misses are 'detailed', not 'robust', and the nominal figures
    # are the four-mass model's at 100 % (not 150 %)
    base = {("nonlinear", 1.0): [S3], ("nonlinear", 1.5): [BAND]}
    assert _failed(_rows(base, {("detailed", 1.5): [S02, BAND]})) == {"detailed"}
    assert _failed(_rows(base, {("nonlinear", 1.5): [S3]})) == set()
    assert _failed(_rows(base, {("nonlinear", 1.5): [S02, S3]})) == {"robust"}


@pytest.mark.slow
def test_the_committed_compensated_artifact_is_not_the_default(tmp_path: Path) -> None:
    """choose_default on copies of the committed pair: the compensated artifact passes keeps,
    gains (nominal: it meets the band the base misses), bump (0.033 against 0.067 Nm) and
    robust (at 50 % both miss two targets: no more) and fails detailed: on the detailed model
    at 50 % friction it misses the settling time and the 1 Hz sine (0.233 Nm) that the base
    meets (0.193 Nm), so DEFAULT is the base. Each artifact is measured on its own rows and
    each level with its own friction (at 100 % the compensated artifact meets both)."""
    for name in ("hinf_modified", "hinf_modified_fc"):
        shutil.copy(ARTIFACTS / f"{name}.json", tmp_path / f"{name}.json")
    lines: list[str] = []
    choice, rows = choose_default(tmp_path, progress=lines.append)
    assert choice == "hinf_modified"
    assert (tmp_path / "DEFAULT").read_text() == "hinf_modified\n"
    assert set(rows) == {(n, m, lv) for n in ("hinf_modified", "hinf_modified_fc")
                         for m in ("nonlinear", "detailed") for lv in (0.5, 1.0, 1.5)}
    checks = default_rule(rows, "hinf_modified", "hinf_modified_fc")
    assert checks == {"keeps": True, "gains": True, "bump": True, "robust": True,
                      "detailed": False}
    assert lines[-1].endswith("detailed FAILED -> DEFAULT = hinf_modified")

    def row(name: str, model: str, lv: float) -> dict:
        return rows[(name, model, lv)]

    fc, base = row("hinf_modified_fc", "nonlinear", 1.0), row("hinf_modified", "nonlinear", 1.0)
    assert set(base["misses"]) - set(fc["misses"]) == {BAND}
    # issue 7's bump target: at least halved against the uncompensated controller
    assert 0.0 < fc["discontinuity_nm"] <= 0.5 * base["discontinuity_nm"]
    assert [len(row(n, "nonlinear", 0.5)["misses"]) for n in ("hinf_modified",
                                                               "hinf_modified_fc")] == [2, 2]
    fc, base = row("hinf_modified_fc", "detailed", 0.5), row("hinf_modified", "detailed", 0.5)
    assert set(fc["misses"]) - set(base["misses"]) == {SETTLE, S1}
    assert fc[S1] > 0.2 >= base[S1]              # Table 2's 1 Hz target: missed, met
    for lv in (1.0, 1.5):
        assert set(row("hinf_modified_fc", "detailed", lv)["misses"]) <= set(
            row("hinf_modified", "detailed", lv)["misses"])
    assert SETTLE not in row("hinf_modified_fc", "detailed", 1.0)["misses"]
