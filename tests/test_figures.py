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


def _data_coords(ax, patch) -> np.ndarray:
    """A patch's corners in the axes' data coordinates."""
    return ax.transData.inverted().transform(
        patch.get_transform().transform(patch.get_path().vertices))


@pytest.fixture(scope="module")
def linear_runs():
    from controllers.compare import run_comparison

    arts = {n: load_artifact(n) for n in ("hinf_modified", "pid")}
    return run_comparison(arts, load_params(), DT, models=("linear",),
                          manoeuvres=("step_1nm", "sine_steering_0.5hz_80kph"))


def test_the_step_plot_spans_every_settling_time_and_draws_the_targets(linear_runs) -> None:
    # Before: compare drew its step plots over 0.05-0.45 s; pid settles (linear model, tset
    # 0.459 s after the 0.1 s step) at 0.559 s, outside the plot, so its miss could not be seen.
    from controllers.figures import manoeuvre_figure, step_window

    s = linear_runs.series[("pid", "linear")]["step_1nm"]
    t, y = s["t_s"], s["torque_nm"]
    outside = np.flatnonzero(np.abs(y - 1.0) > 0.05)    # by hand: the last sample off the band
    settled_at = t[outside[-1] + 1]
    assert 0.55 < settled_at < 0.57
    assert step_window("step_1nm") == (0.05, 0.6)       # 0.6 s: the record's end
    fig = manoeuvre_figure(linear_runs, "linear", "step_1nm", step_window("step_1nm"))
    ax = fig.axes[0]
    assert ax.get_xlim() == (0.05, 0.6) and ax.get_xlim()[1] >= settled_at
    legend = [x.get_text() for x in ax.get_legend().get_texts()]
    assert legend == ["reference", "hinf_modified", "pid", "Table 2: overshoot <= 0.1 Nm",
                      "Table 2: settling band +-0.05 Nm"]
    limit = next(line for line in ax.get_lines() if line.get_label().startswith("Table 2"))
    assert list(limit.get_ydata()) == [1.1, 1.1]
    band = next(p for p in ax.patches if p.get_label().startswith("Table 2"))
    np.testing.assert_allclose(sorted({round(v, 9) for v in _data_coords(ax, band)[:, 1]}),
                               [0.95, 1.05])
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_the_sine_steering_plot_shades_the_period_its_figure_leaves_out(linear_runs) -> None:
    from controllers.figures import manoeuvre_figure

    fig = manoeuvre_figure(linear_runs, "linear", "sine_steering_0.5hz_80kph")
    ax = fig.axes[0]
    span = next(p for p in ax.patches if p.get_label().startswith("first period"))
    x = _data_coords(ax, span)[:, 0]
    np.testing.assert_allclose([x.min(), x.max()], [0.0, 2.0], atol=1e-9)  # 1 / 0.5 Hz
    import matplotlib.pyplot as plt

    plt.close(fig)


# ---- helper-71's mutation round: lines, labels and axes of the pictures -------------------


def _hand_comparison():
    """Hand-made series of one controller on two models (distinct numbers per model)."""
    from controllers.compare import Comparison

    t = np.arange(0.0, 0.6, 1e-3)
    ref = np.where(t >= 0.1, 1.0, 0.0)
    series = {}
    for model, gain in (("linear", 1.0), ("detailed", 0.5)):
        series[("a", model)] = {"step_1nm": {
            "t_s": t, "torque_ref_nm": ref, "torque_nm": gain * ref * (1 - np.exp(-t / 0.02)),
            "motor_torque_cmd_nm": 3.0 * gain * ref}}
    return Comparison(series=series)


def test_the_step_plot_draws_each_controllers_torque_and_command_on_its_model() -> None:
    import matplotlib.pyplot as plt

    from controllers.figures import manoeuvre_figure

    comp = _hand_comparison()
    s = comp.series[("a", "detailed")]["step_1nm"]
    fig = manoeuvre_figure(comp, "detailed", "step_1nm")
    ax, au = fig.axes[:2]
    drawn = {line.get_label(): line for line in ax.get_lines()}
    np.testing.assert_array_equal(drawn["a"].get_ydata(), s["torque_nm"])
    np.testing.assert_array_equal(drawn["reference"].get_ydata(), s["torque_ref_nm"])
    assert [line.get_label() for line in au.get_lines()] == ["a"]   # one model only
    np.testing.assert_array_equal(au.get_lines()[0].get_ydata(), s["motor_torque_cmd_nm"])
    assert [line.get_label() for line in ax.get_lines()].count("a") == 1
    assert ax.get_ylabel() == "steering torque [Nm]"
    assert au.get_ylabel() == "motor torque cmd [Nm]"
    assert au.get_xlabel() == "time [s]"
    assert ax.get_title() == "step_1nm on the detailed model"
    plt.close(fig)


def test_a_static_controller_has_the_loop_of_its_gains() -> None:
    """u = kr r + ky torque (no states): S = 1/(1 - ky G z^-1), T = kr G z^-1 S, KS = kr S,
    with G the ZOH torque response evaluated by python-control."""
    from controllers.figures import loop_responses
    from eps_rt.artifact import write_artifact

    kr, ky = 0.4, -0.3
    p = load_params()
    lin = four_mass_model(p).select(["motor_torque_req_nm"], ["torque_nm"])
    g = ct.c2d(ct.ss(lin.A, lin.B, lin.C, lin.D), DT, method="zoh")
    f = np.array([0.5, 5.0, 50.0])
    z = np.exp(2j * math.pi * f * DT)
    gz = np.array([complex(np.squeeze(g(zi))) for zi in z]) / z
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        art = load_artifact(write_artifact(Path(d) / "k.json", name="k", dt_s=DT, A=[], B=[],
                                           C=[], D=[[kr, ky, 0.0]], design={"method": "t"}))
    r = loop_responses(p, art, f, DT)
    s = 1.0 / (1.0 - ky * gz)
    np.testing.assert_allclose(r["S"], s, rtol=1e-6)
    np.testing.assert_allclose(r["KS"], kr * s, rtol=1e-6)
    np.testing.assert_allclose(r["T"], kr * gz * s, rtol=1e-6)


def test_the_bode_axes_are_hz_up_to_nyquist_with_the_table_2_band() -> None:
    import matplotlib.pyplot as plt

    from controllers.figures import bode_figure

    fig = bode_figure(load_params(), {"pid": load_artifact("pid")}, DT)
    ax_s, ax_t, ax_ks = fig.axes[:3]
    x = ax_s.get_lines()[0].get_xdata()
    assert x[0] == pytest.approx(0.1) and x[-1] == pytest.approx(0.999 * 500.0)  # in Hz
    assert ax_ks.get_xlabel() == "frequency [Hz]"
    assert "(1000 Hz, one sample delay)" in fig._suptitle.get_text()
    # pid's T at the drawn frequencies: the loop closed with python-control
    resp = closed_loop("pid")(np.exp(2j * math.pi * x * DT))
    np.testing.assert_allclose(10 ** (ax_t.get_lines()[0].get_ydata() / 20),
                               np.abs(resp[0, 0]), rtol=1e-3, atol=1e-6)
    band = sorted(float(line.get_ydata()[0]) for line in ax_t.get_lines()[1:])
    assert band == pytest.approx([20 * math.log10(0.8), 20 * math.log10(1.2)])  # -1.94, 1.58
    assert len(ax_s.get_lines()) == 1 and len(ax_ks.get_lines()) == 1
    # the T panel: -40 dB to 3 dB above its peak, at least 15 dB
    t_peak = float(np.max(ax_t.get_lines()[0].get_ydata()))
    assert ax_t.get_ylim() == pytest.approx((-40.0, max(15.0, t_peak + 3.0)))
    s_db = ax_s.get_lines()[0].get_ydata()
    assert ax_s.get_ylim() == pytest.approx((max(float(np.min(s_db)), -80.0) - 3.0,
                                             float(np.max(s_db)) + 3.0))
    plt.close(fig)
