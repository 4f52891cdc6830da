"""The friction sweep's table and plot carry both disturbance figures (issue 7, DESIGN.md).

DESIGN.md reports each disturbance step by its peak deviation and its recovery time; the
sweep's rows held both, but its table and plot showed the peaks only.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from controllers.friction_sweep import COLUMNS, add_to_report, friction_sweep, markdown_table
from eps_rt.artifact import write_artifact


@pytest.fixture(scope="module")
def rows(tmp_path_factory) -> list[dict]:
    # a slow discrete PI on the torque error (stable on this plant, integrator at z = 1)
    dt, kp, ki = 1e-3, 0.01, 1.0
    path = write_artifact(tmp_path_factory.mktemp("art") / "pi_slow.json", name="pi_slow",
                          dt_s=dt, A=[[1.0]], B=[[dt, -dt, 0.0]], C=[[-ki]],
                          D=[[-kp, kp, 0.0]], design={"method": "test PI"})
    return friction_sweep([str(path)], levels=(1.0,), models=("nonlinear",),
                          manoeuvres=("steer_step_20deg", "rack_force_500n"))


def test_the_table_shows_peak_and_recovery_of_both_disturbances(rows) -> None:
    keys = [k for k, _ in COLUMNS]
    for manoeuvre in ("steer_step_20deg", "rack_force_500n"):
        assert f"{manoeuvre}:peak_deviation_nm" in keys
        assert f"{manoeuvre}:recovery_time_s" in keys
    head, _, line = markdown_table(rows).splitlines()
    cells = [c.strip() for c in line.strip("|").split("|")]
    names = [c.strip() for c in head.strip("|").split("|")]
    row = rows[0]
    for key, label in (("steer_step_20deg:recovery_time_s", "20deg recovery s"),
                       ("rack_force_500n:recovery_time_s", "500N recovery s")):
        value = row[key]
        assert value > 0.0  # inf: the slow PI never gets back into the band ("never")
        text = cells[names.index(label)]
        assert text == ("never" if math.isinf(value) else f"{value:.3f}" if value < 10
                        else f"{value:.1f}")
    assert {c for c in cells[3:]} - {"never"}  # the peaks are numbers


def test_the_plot_has_a_panel_per_column(rows, tmp_path: Path) -> None:
    import matplotlib.image

    text = add_to_report(tmp_path, rows)
    png = tmp_path / "friction_sweep.png"
    assert "friction_sweep.png" in text
    height, width = matplotlib.image.imread(png).shape[:2]
    # 4 panels a row, 3 x 4 inches each at 90 dpi: 13 columns need 4 rows (11 needed 3)
    assert (width, height) == (4 * 4 * 90, math.ceil(len(COLUMNS) / 4) * 3 * 90)
    assert len(COLUMNS) == 13
