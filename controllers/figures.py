"""Figures of ``eps-design compare``: step responses (paper Fig. 10), the sine steering
manoeuvre (Fig. 12) and Bode plots of S, T and KS of the sampled loops."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from bench_sim.params import EpsParams
from controllers.compare import Comparison
from controllers.plants import linear_model


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def step_window(manoeuvre: str) -> tuple[float, float]:
    """Time axis [s] of a step plot: 50 ms before the step to the record's end, so every
    settling time the table reports (up to the record's end) lies inside the plot."""
    from eps_rt.manoeuvres import get_manoeuvre

    m = get_manoeuvre(manoeuvre)
    return (max(0.0, m.t_step_s - 0.05), float(m.duration_s))


def manoeuvre_figure(comp: Comparison, model: str, manoeuvre: str,
                     t_window: tuple[float, float] | None = None, title: str = "") -> Any:
    """The figure of :func:`plot_manoeuvre` (matplotlib ``Figure``: torque axes, command axes).

    A reference step gets the Table 2 lines its figures are measured against (the overshoot
    limit and the settling band around the final reference); a sine steering run gets its first
    period shaded (its max deviation is taken after it).
    """
    from eps_rt.evaluation import BAND_NM, TABLE2
    from eps_rt.manoeuvres import ReferenceStep, SineSteering, get_manoeuvre

    plt = _plt()
    fig, (ax, au) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True,
                                 gridspec_kw={"height_ratios": [3, 1.4]})
    ref_done = False
    for (name, m), series in comp.series.items():
        if m != model or manoeuvre not in series:
            continue
        s = series[manoeuvre]
        if not ref_done:
            ax.plot(s["t_s"], s["torque_ref_nm"], "k--", lw=1.2, label="reference")
            ref_done = True
        ax.plot(s["t_s"], s["torque_nm"], lw=1.1, label=name)
        au.plot(s["t_s"], s["motor_torque_cmd_nm"], lw=0.9, label=name)
    man = get_manoeuvre(manoeuvre)
    if isinstance(man, ReferenceStep):
        final = float(man.reference_nm(man.duration_s))
        height = abs(final - float(man.reference_nm(0.0)))
        limit = next((q.bound for q in TABLE2
                      if (q.manoeuvre, q.figure) == (manoeuvre, "overshoot_nm")), None)
        if limit is not None:
            ax.axhline(final + limit, color="r", lw=0.8, ls=":",
                       label=f"Table 2: overshoot <= {limit:g} Nm")
        band = BAND_NM * height
        ax.axhspan(final - band, final + band, color="0.85", alpha=0.5, lw=0,
                   label=f"Table 2: settling band +-{band:g} Nm")
    if isinstance(man, SineSteering):
        ax.axvspan(0.0, 1.0 / man.frequency_hz, color="0.9", alpha=0.6, lw=0,
                   label="first period (max deviation taken after it)")
    ax.set_ylabel("steering torque [Nm]")
    au.set_ylabel("motor torque cmd [Nm]")
    au.set_xlabel("time [s]")
    if t_window:
        ax.set_xlim(*t_window)
    ax.grid(alpha=0.3)
    au.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    ax.set_title(title or f"{manoeuvre} on the {model} model")
    fig.tight_layout()
    return fig


def plot_manoeuvre(comp: Comparison, model: str, manoeuvre: str, path: Path,
                   t_window: tuple[float, float] | None = None, title: str = "") -> Path:
    """Torque of every controller and the reference over one manoeuvre on one model, and
    the motor-torque commands below (:func:`manoeuvre_figure`)."""
    plt = _plt()
    fig = manoeuvre_figure(comp, model, manoeuvre, t_window, title)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def loop_responses(p: EpsParams, art: Any, f_hz: np.ndarray, dt_s: float
                   ) -> dict[str, np.ndarray]:
    """S, T and KS of the sampled loop at ``f_hz`` (ZOH plant, one sample of delay).

    ``S = 1 / (1 - L)`` with ``L = K_y G1 + K_w G2`` the loop broken at the motor input
    (``u = +K y``); ``T`` the reference-to-torque response; ``KS`` the reference-to-command
    response. Complex arrays, shape (k,).
    """
    import control as ct

    lin = linear_model(p, "four_mass").select(["motor_torque_req_nm"],
                                              ["torque_nm", "rotor_velocity_radps"])
    Gd = ct.c2d(ct.ss(lin.A, lin.B, lin.C, lin.D), dt_s, method="zoh")
    z = np.exp(2j * math.pi * f_hz * dt_s)
    out = {"S": [], "T": [], "KS": []}
    nk = art.A.shape[0]
    for zi in z:
        G = (Gd.C @ np.linalg.solve(zi * np.eye(Gd.nstates) - Gd.A, Gd.B) + Gd.D) / zi
        K = (art.C @ np.linalg.solve(zi * np.eye(nk) - art.A, art.B) + art.D
             if nk else art.D)
        K = np.asarray(K).reshape(3)
        L = K[1] * G[0, 0] + K[2] * G[1, 0]
        s = 1.0 / (1.0 - L)
        out["S"].append(s)
        out["KS"].append(K[0] * s)
        out["T"].append(G[0, 0] * K[0] * s)
    return {k: np.array(v) for k, v in out.items()}


#: Lowest level drawn [dB] of each Bode panel: T down to -40 dB (the Table 2 band is 1 +- 0.2),
#: S and KS down to -80 dB (a Tustin zero at z = -1 takes |KS| to -240 dB at Nyquist, which
#: squashed every curve into the top fifth of the panel).
DB_FLOOR = {"S": -80.0, "T": -40.0, "KS": -80.0}


def bode_figure(p: EpsParams, artifacts: dict[str, Any], dt_s: float) -> Any:
    """The figure of :func:`plot_bode` (matplotlib ``Figure``; axes S, T, KS top down).

    Each panel spans its curves' peaks (3 dB above the highest, so a resonance is never cut
    off) down to :data:`DB_FLOOR`. An artifact with a friction compensation is drawn as its
    LTI part (the compensator is nonlinear), and its legend entry says so.
    """
    plt = _plt()
    f = np.logspace(-1, math.log10(0.5 / dt_s * 0.999), 400)
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    keys = ("S", "T", "KS")
    drawn: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for name, art in artifacts.items():
        r = loop_responses(p, art, f, dt_s)
        label = name + (" (LTI part)" if getattr(art, "friction_compensation", None) else "")
        for ax, key in zip(axes, keys, strict=True):
            db = 20 * np.log10(np.abs(r[key]) + 1e-300)
            drawn[key].append(db)
            ax.semilogx(f, db, label=label, lw=1.1)
    labels = ("S = 1/(1 - L) [dB]", "T: reference -> torque [dB]",
              "KS: reference -> motor torque [dB]")
    for ax, lab, key in zip(axes, labels, keys, strict=True):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, which="both")
        if drawn[key]:
            db = np.concatenate(drawn[key])
            top = float(np.max(db)) + 3.0
            if key == "T":
                ax.set_ylim(DB_FLOOR[key], max(15.0, top))
            else:
                ax.set_ylim(max(float(np.min(db)), DB_FLOOR[key]) - 3.0, top)
    axes[1].axhline(20 * math.log10(1.2), color="k", lw=0.6, ls=":",
                    label="Table 2: 1 +- 0.2")
    axes[1].axhline(20 * math.log10(0.8), color="k", lw=0.6, ls=":")
    axes[0].legend(fontsize=8, ncol=2)
    axes[1].legend(handles=axes[1].get_lines()[-2:-1], fontsize=8, loc="lower left")
    axes[-1].set_xlabel("frequency [Hz]")
    fig.suptitle(f"Sampled loops with the linear four-mass model ({1.0 / dt_s:g} Hz, one "
                 "sample delay)")
    fig.tight_layout()
    return fig


def plot_bode(p: EpsParams, artifacts: dict[str, Any], path: Path, dt_s: float) -> Path:
    """|S|, |T| and |KS| of every controller over 0.1 Hz to Nyquist (:func:`bode_figure`)."""
    plt = _plt()
    fig = bode_figure(p, artifacts, dt_s)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_build_times(times: dict[str, float], path: Path) -> Path:
    """Bar chart of build times per controller (scripts/bench_design.py)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(list(times), list(times.values()))
    ax.set_ylabel("build time [s]")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
