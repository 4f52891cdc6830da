"""The compensated artifact (``build_compensated``) records its own order and figures.

Before, it copied the base's ``design`` whole: ``order`` 10 for an A of 12 states (the
reference prefilter's two), and ``requirements`` with the base's 0.664 Nm at 3 Hz and 12.0 Hz
band although its own loop gives other figures; and it was written without the pre-write
checks of ``eps-design build`` (sampled loop, executor round trip).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from bench_sim.params import load_params, scale_friction
from controllers.friction_design import update_compensated
from controllers.friction_sweep import evaluate_point
from eps_rt.artifact import load_artifact

ARTIFACTS = Path(__file__).resolve().parents[1] / "controllers" / "artifacts"


@pytest.fixture(scope="module")
def updated(tmp_path_factory) -> tuple[Path, list[str]]:
    """`update_compensated` (what eps-design build runs) on a copy of the committed base."""
    folder = tmp_path_factory.mktemp("fc")
    shutil.copy(ARTIFACTS / "hinf_modified.json", folder / "hinf_modified.json")
    lines: list[str] = []
    path, _ = update_compensated(load_params(), folder, progress=lines.append)
    return path, lines


@pytest.fixture(scope="module")
def built(updated) -> tuple[Path, dict, dict]:
    path, _ = updated
    base = json.loads((path.parent / "hinf_modified.json").read_text())
    return path, json.loads(path.read_text()), base


@pytest.mark.slow
def test_choosing_the_default_shows_progress_per_measurement(updated) -> None:
    path, lines = updated
    assert lines[0] == "wrote hinf_modified_fc.json (its checks passed); choosing DEFAULT"
    measured = [x for x in lines if x.startswith("DEFAULT: measuring ")]
    # 2 artifacts x 2 models x 3 friction levels, each announced before it runs
    assert len(measured) == 12 == len(set(measured))
    assert "DEFAULT: measuring hinf_modified_fc on the detailed model at 50 % friction" in measured
    # the rule's verdict is said, check by check (docs/FRICTION.md section 6)
    rule = next(x for x in lines if x.startswith("DEFAULT rule for hinf_modified_fc against "
                                                 "hinf_modified: "))
    verdicts = dict(part.rsplit(" ", 1) for part in
                    rule.split(": ", 1)[1].split(" -> ")[0].split(", "))
    assert set(verdicts) == {"keeps", "gains", "bump", "robust", "detailed"}
    default = (path.parent / "DEFAULT").read_text().strip()
    assert rule.endswith(f"-> DEFAULT = {default}")
    assert (default == "hinf_modified_fc") == all(v == "ok" for v in verdicts.values())


@pytest.mark.slow
def test_the_compensated_artifact_records_its_own_order(built) -> None:
    path, doc, base = built
    d = doc["design"]
    n_prefilter = d["reference_prefilter"]["order"]
    assert n_prefilter == 2  # the pt2 of friction.toml
    assert d["order"] == len(doc["A"]) == len(base["A"]) + n_prefilter
    assert d["order_base"] == base["design"]["order"] == len(base["A"])
    assert d["order_full"] == base["design"]["order_full"]  # the continuous controller's
    assert d["base_order_selection"] == base["design"]["order_selection"]
    assert "order_selection" not in d and "requirements_full_order" not in d
    assert not list(path.parent.glob(".*.check.json"))  # the round trip's file is gone


@pytest.mark.slow
def test_its_requirements_are_its_own_loop_with_the_compensation(built) -> None:
    path, doc, base = built
    own = doc["design"]["requirements"]
    # the sweep's row at nominal friction (the row choose_default measures): same figures
    row = evaluate_point(load_artifact(path), "nonlinear", scale_friction(load_params(), 1.0))
    for key, rec in own.items():
        manoeuvre, figure = key.rsplit(".", 1)  # figure names hold no dot, "sine_0.2hz" does
        value = row[f"{manoeuvre}:{figure}"]
        assert (rec["value"] is None and not math.isfinite(value)) or rec["value"] == value
    # and not the base's: the compensation and the prefilter change the 3 Hz sine
    key = "sine_3hz.sine_max_deviation_nm"
    assert own[key]["value"] != base["design"]["requirements"][key]["value"]
    assert set(doc["design"]["requirements_linear"]) == set(own)
    assert doc["design"]["worst_linearisation_rho"] < 1.0
