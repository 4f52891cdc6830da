"""``controllers.figures``: the Bode plots of ``eps-design compare`` draw what their labels say.

The expected answers come from a loop closed here with python-control (``interconnect`` of the
ZOH plant of ``bench_sim.linear``, a one-sample delay and the artifact's own A, B, C, D read
from its JSON file), not from ``controllers.figures``.

Before: the T panel was fixed at -40..15 dB, so hinf_sksT's 20.4 dB resonance at 12 Hz was cut
off at 15 dB; the KS panel spanned -250..20 dB because hinf_modified_fc's Tustin zero at Nyquist
reaches -240 dB, which squashed every curve into the panel's top fifth; and hinf_modified_fc was
drawn as its LTI part under its plain name.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import control as ct
import numpy as np
import pytest

from bench_sim.linear import four_mass_model
from bench_sim.params import load_params
from eps_rt.artifact import load_artifact

DT = 1e-3
ARTIFACTS = Path(__file__).resolve().parents[1] / "controllers" / "artifacts"


def closed_loop(name: str) -> ct.StateSpace:
    """(r, d) -> (torque, command, plant input): d adds at the plant input (input sensitivity)."""
    p = load_params()
    lin = four_mass_model(p).select(["motor_torque_req_nm"], ["torque_nm", "rotor_velocity_radps"])
    g = ct.c2d(ct.ss(lin.A, lin.B, lin.C, lin.D), DT, method="zoh")
    g = ct.ss(g.A, g.B, g.C, g.D, DT, inputs=["up"], outputs=["y1", "y2"], name="G")
    z = ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], DT, inputs=["u"], outputs=["ud"], name="Z")
    add = ct.summing_junction(["ud", "d"], "up", dt=DT, name="add")
    doc = json.loads((ARTIFACTS / f"{name}.json").read_text())
    k = ct.ss(*(np.atleast_2d(np.array(doc[m], dtype=float)) for m in "ABCD"), doc["dt"],
              inputs=["r", "y1", "y2"], outputs=["u"], name="K")
    return ct.interconnect([g, z, add, k], inplist=["r", "d"], outlist=["y1", "u", "up"],
                           inputs=["r", "d"], outputs=["y1", "u", "up"])


@pytest.mark.parametrize("name", ["hinf_modified", "pid"])
def test_loop_responses_are_the_loop_closed_with_python_control(name: str) -> None:
    from controllers.figures import loop_responses

    f = np.array([0.5, 3.0, 10.0, 30.0, 100.0])
    resp = closed_loop(name)(np.exp(2j * math.pi * f * DT))      # (outputs, inputs, k)
    mine = loop_responses(load_params(), load_artifact(name), f, DT)
    np.testing.assert_allclose(mine["T"], resp[0, 0], rtol=1e-6)
    np.testing.assert_allclose(mine["KS"], resp[1, 0], rtol=1e-6)
    np.testing.assert_allclose(mine["S"], resp[2, 1], rtol=1e-6)


def test_the_bode_panels_show_every_peak_and_a_readable_range() -> None:
    from controllers.figures import bode_figure

    names = ("hinf_modified", "hinf_modified_fc", "hinf_sksT")
    fig = bode_figure(load_params(), {n: load_artifact(n) for n in names}, DT)
    ax_s, ax_t, ax_ks = fig.axes[:3]
    f = np.logspace(-1, math.log10(499.5), 2000)
    resp = closed_loop("hinf_sksT")(np.exp(2j * math.pi * f * DT))
    t_peak_db = float(np.max(20 * np.log10(np.abs(resp[0, 0]))))
    ks_peak_db = float(np.max(20 * np.log10(np.abs(resp[1, 0]))))
    assert 19.5 < t_peak_db < 21.5   # hinf_sksT's resonance near 12 Hz: a 10x gain
    assert ax_t.get_ylim()[1] >= t_peak_db          # before: 15 dB, the peak cut off
    assert ax_t.get_ylim()[0] == -40.0
    assert ax_ks.get_ylim()[1] >= ks_peak_db
    assert ax_ks.get_ylim()[0] >= -83.0             # before: about -250 dB
    assert ax_s.get_ylim()[0] >= -83.0
    labels = [t.get_text() for t in ax_s.get_legend().get_texts()]
    assert labels == ["hinf_modified", "hinf_modified_fc (LTI part)", "hinf_sksT"]
    assert [t.get_text() for t in ax_t.get_legend().get_texts()] == ["Table 2: 1 +- 0.2"]
    import matplotlib.pyplot as plt

    plt.close(fig)
