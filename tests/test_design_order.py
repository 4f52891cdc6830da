"""Order selection of ``eps-design build`` when no order meets every Table 2 target.

The rule (``controllers.build.ORDER_RULE``) keeps, on the nonlinear model with friction, what
the full-order controller meets there. With dry friction even the full order misses the 3 Hz
sine and the band, so no order meets Table 2: the build must say so (not silently pick one),
record the rule, the refused orders and the full order's figures in the artifact, and a reduced
controller that loses a target must be refused with the target and both values named.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bench_sim.nonlinear import FourMassPlant
from bench_sim.params import load_params
from controllers.build import DEFAULT_DESIGN, ORDER_RULE, build_one, load_design
from eps_rt.errors import DesignError


def _with_orders(lo: int, hi: int) -> dict:
    doc = load_design()
    doc["hinf_modified"] = dict(doc["hinf_modified"], min_order=lo, max_order=hi)
    return doc


@pytest.fixture(scope="module")
def built():
    """hinf_modified from order 8 up (8: unstable loop, 9: loses the step overshoot)."""
    lines: list[str] = []
    p = load_params()
    res = build_one("hinf_modified", _with_orders(8, 12), p, FourMassPlant(p, friction=True),
                    lines.append)
    return res, lines


@pytest.mark.slow
def test_the_accepted_order_says_that_no_order_meets_table2(built) -> None:
    res, lines = built
    d = res.controller.design
    # the continuous controller's line gives gamma_min beside gamma: how far the weights
    # are from infeasible (it gave gamma alone)
    assert lines[0].startswith(f"hinf_modified: continuous controller of order "
                               f"{d['order_full']}, gamma {d['gamma']:.3g} (gamma_min "
                               f"{d['gamma_min']:.3g} x gamma_factor 1.2), crossover "), lines[0]
    assert d["gamma"] == pytest.approx(1.2 * d["gamma_min"])
    accepted = next(x for x in lines if " accepted " in x)
    assert accepted.startswith(f"hinf_modified: order {d['order']} accepted")
    assert "NO order in 8..12 meets every Table 2 target on the nonlinear model" in accepted
    assert f"the full-order controller (order {d['order_full']}) misses" in accepted
    # the orders above the accepted one were each checked before saying so
    for order in range(d["order"] + 1, 13):
        assert any(x.startswith(f"hinf_modified: order {order}: stable") for x in lines)
        # and what each missed is said, not only recorded: the last line of an order above
        # was "nonlinear check ..." with no result
        said = f"hinf_modified: order {order}: {d['order_selection']['scanned_above'][str(order)]}"
        assert said in lines, (said, lines)
        assert said.split(": ", 2)[2].startswith("misses ") and "sine_3hz" in said
    missed = [f for f in res.figures if f.passed is False]
    assert missed  # the dry-friction misses (docs/FRICTION.md): 3 Hz sine, band
    for f in missed:
        assert f"{f.manoeuvre} {f.name} {f.value:.3g}" in accepted


@pytest.mark.slow
def test_the_artifact_records_the_rule_the_refused_orders_and_the_full_order(built) -> None:
    res, _ = built
    d = res.controller.design
    sel = d["order_selection"]
    assert sel["rule"] == ORDER_RULE
    assert sel["orders"] == [8, 12]
    assert sel["meets_table2_nonlinear"] is False
    assert sel["first_acceptable"] == d["order"]
    assert sorted(int(k) for k in sel["refused"]) == list(range(8, d["order"]))
    # every order above it checked and found missing a target (or unstable)
    assert sorted(int(k) for k in sel["scanned_above"]) == list(range(d["order"] + 1, 13))
    assert all(v.startswith(("misses ", "sampled loop unstable"))
               for v in sel["scanned_above"].values())
    assert sel["refused"]["8"].startswith("sampled loop unstable (nominal |z| 1.")
    full = d["requirements_full_order"]
    assert sel["full_order_misses_nonlinear"] == [k for k, v in full.items()
                                                  if v["passed"] is False]
    # every target the reduced order misses, the full order misses too (the rule)
    own = {k for k, v in d["requirements"].items() if v["passed"] is False}
    assert own <= set(sel["full_order_misses_nonlinear"])
    # the refused order 9 names the target it lost with its value and the full order's
    lost = sel["refused"]["9"]
    assert lost.startswith("misses on the nonlinear model step_1nm overshoot_nm ")
    value = float(lost.split("overshoot_nm ")[1].split()[0])
    assert value > 0.1  # above its <= 0.100 Nm target
    assert f"order {d['order_full']}: {full['step_1nm.overshoot_nm']['value']:.3g})" in lost


@pytest.mark.slow
def test_a_reduced_controller_that_loses_a_target_is_refused_and_nothing_written(
        tmp_path: Path) -> None:
    text = DEFAULT_DESIGN.read_text()
    start = text.index("[hinf_modified]")
    old = "min_order = 4\nmax_order = 12"
    assert text.index(old, start) < text.index("[hinf_modified.w_d]")
    design = tmp_path / "design.toml"
    design.write_text(text[:start] + text[start:].replace(old, "min_order = 9\nmax_order = 9",
                                                          1))
    with pytest.raises(DesignError, match=r"hinf_modified: no order in 9\.\.9 passes the "
                                          r"checks \(last: order 9: misses on the nonlinear "
                                          r"model step_1nm overshoot_nm "):
        p = load_params()
        build_one("hinf_modified", load_design(design), p, FourMassPlant(p, friction=True))
    out_dir = tmp_path / "art"
    out = subprocess.run([sys.executable, "-m", "controllers.cli", "build", "hinf_modified",
                          "--design", str(design), "--out", str(out_dir)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert "error: hinf_modified: no order in 9..9 passes" in out.stderr
    assert not list(out_dir.glob("*.json")) and not (out_dir / "DEFAULT").exists()


def test_strict_refuses_a_controller_that_misses_table2(tmp_path: Path) -> None:
    out_dir = tmp_path / "art"
    out = subprocess.run([sys.executable, "-m", "controllers.cli", "build", "pid", "--strict",
                          "--out", str(out_dir)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    line = next(x for x in out.stderr.splitlines() if x.startswith("error: "))
    assert line.startswith("error: pid: misses Table 2 on the nonlinear model (")
    assert line.endswith("); not written (--strict)")
    assert "sine_3hz sine_max_deviation_nm" in line  # the dry-friction miss (README)
    # nothing written: no folder made for it, and no table head without a row
    assert not out_dir.exists()
    assert out.stdout == ""


def test_a_fixed_order_controller_with_misses_is_not_said_to_have_had_its_orders_searched(
        tmp_path: Path) -> None:
    # pid and cascade have no min_order/max_order: the closing line said "every order from
    # min_order to max_order checked" of them
    out = subprocess.run([sys.executable, "-m", "controllers.cli", "build", "pid", "cascade",
                          "--out", str(tmp_path / "art")], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and "Traceback" not in out.stderr
    closing = out.stdout.strip().splitlines()[-1]
    assert closing == ("no order search for pid, cascade (fixed order by structure), which "
                       "miss Table 2 targets on the nonlinear model: retune their gains; "
                       "written with their MISS recorded in design.requirements; --strict "
                       "refuses them")
    assert "min_order" not in out.stdout
