"""Model analyses: natural frequencies and mode shapes (paper 3.1), discontinuities (3.2)."""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from bench_sim.linear import (
    four_mass_matrices,
    four_mass_model,
    natural_frequencies_hz,
    three_mass_matrices,
    three_mass_model,
)
from bench_sim.params import EpsParams

EFFECTS = ("friction", "backlash", "rack_torsion", "bearing", "belt")
BACKLASH_PERCENT = (50, 100, 150, 200, 250)


@dataclass
class ModeTable:
    """Undamped modes of one model (free oscillator: driver and tyre off, paper 3.1).

    Attributes
    ----------
    model : str
    coords : list of str
        Coordinate names with units.
    freqs_hz : ndarray, shape (n,)
    shapes : ndarray, shape (n, n)
        Column k: mode k in the model's own coordinates, largest entry +1.
    rack_equivalent : ndarray, shape (n, n)
        The same modes as rack-equivalent displacement (each angle divided by its
        transmission to the rack), largest entry +1: shows which masses move against which.
    kinetic_share : ndarray, shape (n, n)
        Share of each mass in the mode's kinetic energy (columns sum to 1).
    """

    model: str
    coords: list[str]
    freqs_hz: np.ndarray
    shapes: np.ndarray
    rack_equivalent: np.ndarray
    kinetic_share: np.ndarray


def mode_tables(p: EpsParams) -> list[ModeTable]:
    """Mode tables of the four-mass and the three-mass model."""
    ip, ib, ie = p.i_pin_rad_per_m, p.i_bsd_rad_per_m, p.i_bel
    out = []
    for name, (M, _, K), coords, to_rack in (
        ("four-mass", four_mass_matrices(p),
         ["phi_swh_rad", "x_rac_m", "phi_bnu_rad", "phi_rot_rad"], [ip, 1.0, ib, ib * ie]),
        ("three-mass", three_mass_matrices(p), ["phi_swh_rad", "x_rac_m", "phi_rot_rad"],
         [ip, 1.0, ib * ie]),
    ):
        freqs, shapes = natural_frequencies_hz(M, K)
        rack = shapes / np.asarray(to_rack)[:, None]
        idx = np.argmax(np.abs(rack), axis=0)
        rack = rack / rack[idx, np.arange(rack.shape[1])]
        kinetic = np.diag(M)[:, None] * shapes**2
        out.append(ModeTable(name, coords, freqs, shapes, rack,
                             kinetic / kinetic.sum(axis=0, keepdims=True)))
    return out


def damped_poles(p: EpsParams) -> dict[str, list[tuple[float, float]]]:
    """Natural frequency [Hz] and damping ratio of the poles with driver arm and tyre on."""
    result = {}
    for name, model in (("four-mass", four_mass_model(p)), ("three-mass", three_mass_model(p))):
        ev = np.linalg.eigvals(model.A)
        ev = ev[ev.imag >= 0.0]
        wn = np.abs(ev)
        order = np.argsort(wn)
        result[name] = [(float(wn[i] / (2 * math.pi)), float(-ev[i].real / wn[i]))
                        for i in order if wn[i] > 0.0]
    return result


def format_mode_tables(p: EpsParams) -> str:
    """The modes as a plain-text table (what ``eps-sim modes`` prints)."""
    lines = [f"parameter set: {p.name}", "",
             "Undamped free oscillator (driver arm and tyre off), paper section 3.1:"]
    for table in mode_tables(p):
        lines.append("")
        lines.append(f"{table.model} model")
        head = "  mode  freq_Hz   " + "".join(f"{c:>14}" for c in table.coords)
        for title, data in (("shape (own coordinates, largest = 1)", table.shapes),
                            ("shape (rack-equivalent displacement, largest = 1)",
                             table.rack_equivalent),
                            ("kinetic energy share", table.kinetic_share)):
            lines.append(f"  {title}")
            lines.append(head)
            for k, f in enumerate(table.freqs_hz):
                label = "rigid" if f < 1e-3 else f"{k}"
                lines.append(f"  {label:>5} {f:8.2f}   "
                             + "".join(f"{v:14.4f}" for v in data[:, k]))
    lines += ["", "Damped poles with driver arm and tyre (and PT1 motor):"]
    for name, poles in damped_poles(p).items():
        text = ", ".join(f"{f:.2f} Hz (zeta {z:.3f})" for f, z in poles)
        lines.append(f"  {name}: {text}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# Discontinuities (paper section 3.2)


@dataclass
class Excitation:
    """Motor-torque excitation of the discontinuity study.

    A sine of ``amplitude_nm`` at ``frequency_hz`` for ``duration_s``, the driver holding the
    wheel (driver angle 0) and the tyre load on, as the paper's bench test with the motor as
    actuator; the first period is settling and is left out of the figures.
    """

    amplitude_nm: float = 0.5
    frequency_hz: float = 0.5
    duration_s: float = 4.0

    def motor_torque_nm(self, t_s: np.ndarray) -> np.ndarray:
        return self.amplitude_nm * np.sin(2.0 * math.pi * self.frequency_hz * t_s)


def simulate_detailed(p: EpsParams, excitation: Excitation, effects: dict[str, bool],
                      period_s: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Steering torque of the detailed model under the excitation.

    Returns
    -------
    t_s, torque_nm : ndarray, shape (k,)
        Sampled every ``period_s`` after each advance.
    """
    from bench_sim.detailed import DetailedPlant

    plant = DetailedPlant(p, **effects)
    n = round(excitation.duration_s / period_s)
    t = np.arange(n) * period_s
    u = excitation.motor_torque_nm(t)
    torque = np.empty(n)
    for k in range(n):
        plant.advance(period_s, u[k], 0.0, 0.0)
        torque[k] = plant.torque_nm
    return t + period_s, torque


def _metrics(t: np.ndarray, torque: np.ndarray, ref: np.ndarray, skip_s: float,
             period_s: float) -> dict[str, float]:
    keep = t > skip_s
    dev = torque[keep] - ref[keep]
    # "discontinuity": the peak of the torque's second difference, per period^2, against the
    # reference's: a kink or step in the torque shows as a spike here
    curv = np.abs(np.diff(torque[keep], 2)).max() / period_s**2
    curv_ref = np.abs(np.diff(ref[keep], 2)).max() / period_s**2
    return {"max_dev_nm": float(np.abs(dev).max()), "rms_dev_nm": float(np.sqrt(np.mean(dev**2))),
            "peak_curvature_nm_per_s2": float(curv), "reference_curvature_nm_per_s2":
            float(curv_ref)}


def discontinuity_study(p: EpsParams, excitation: Excitation | None = None,
                        progress: Callable[[str], None] | None = None) -> dict:
    """Paper 3.2: one nonlinear effect at a time, then the backlash from 50 % to 250 %.

    Returns
    -------
    dict
        ``t_s``, ``reference_nm`` (all effects off), ``effects`` {name: torque array},
        ``backlash`` {percent: torque array, with only backlash on}, and ``metrics`` with
        ``max_dev_nm``, ``rms_dev_nm`` and the peak curvature of each run.
    """
    exc = excitation or Excitation()
    say = progress or (lambda _msg: None)
    off = dict.fromkeys(EFFECTS, False)
    say("reference (every effect off)")
    t, ref = simulate_detailed(p, exc, off)
    skip = 1.0 / exc.frequency_hz
    period = float(t[1] - t[0])
    runs: dict[str, np.ndarray] = {}
    metrics: dict[str, dict[str, float]] = {}
    for name in EFFECTS:
        say(f"effect on: {name}")
        _, runs[name] = simulate_detailed(p, exc, {**off, name: True})
        metrics[name] = _metrics(t, runs[name], ref, skip, period)
    backlash: dict[int, np.ndarray] = {}
    for pct in BACKLASH_PERCENT:
        say(f"backlash {pct} % of nominal")
        q = replace(p, backlash_bsd_m=p.backlash_bsd_m * pct / 100.0)
        _, backlash[pct] = simulate_detailed(q, exc, {**off, "backlash": True})
        metrics[f"backlash_{pct}pct"] = _metrics(t, backlash[pct], ref, skip, period)
    return {"t_s": t, "reference_nm": ref, "effects": runs, "backlash": backlash,
            "metrics": metrics, "excitation": exc}


def summary_markdown(p: EpsParams, study: dict) -> str:
    """A short report: which effect changes the steering torque how much."""
    exc: Excitation = study["excitation"]
    m = study["metrics"]
    ranked = sorted(EFFECTS, key=lambda n: m[n]["max_dev_nm"], reverse=True)
    lines = [
        "# Steering-torque discontinuities (paper section 3.2)", "",
        f"Detailed model, parameter set `{p.name}`. Excitation: motor torque "
        f"{exc.amplitude_nm:g} Nm sine at {exc.frequency_hz:g} Hz for {exc.duration_s:g} s, "
        "driver holding the wheel, tyre load on. One nonlinear effect on at a time; the "
        "reference has every effect off. Figures after the first period.", "",
        "| run | max deviation [Nm] | RMS deviation [Nm] | peak curvature [Nm/s^2] "
        "(reference) |", "|---|---|---|---|"]
    ref_curv = m[ranked[0]]["reference_curvature_nm_per_s2"]
    for name in [*EFFECTS, *(f"backlash_{pct}pct" for pct in BACKLASH_PERCENT)]:
        r = m[name]
        lines.append(f"| {name} | {r['max_dev_nm']:.4f} | {r['rms_dev_nm']:.4f} | "
                     f"{r['peak_curvature_nm_per_s2']:.1f} ({ref_curv:.1f}) |")
    top = ranked[0]
    lines += ["", f"Largest effect: **{top}** (max deviation {m[top]['max_dev_nm']:.3f} Nm); "
              "then " + ", ".join(f"{n} {m[n]['max_dev_nm']:.3f} Nm" for n in ranked[1:]) + "."]
    dev = [m[f"backlash_{pct}pct"]["max_dev_nm"] for pct in BACKLASH_PERCENT]
    grows = all(b >= a for a, b in itertools.pairwise(dev))
    lines.append(f"Backlash from 50 % to 250 % of nominal ({p.backlash_bsd_m * 1e6:g} um): max "
                 f"deviation {dev[0]:.4f} -> {dev[-1]:.4f} Nm, "
                 + ("growing with its size" if grows else "not monotonic in its size") + ".")
    lines.append("Paper: dry friction is the main cause; backlash a small one growing with its "
                 "size; rack rotation and belt nothing visible, ball-nut translation almost "
                 "nothing.")
    return "\n".join(lines) + "\n"


def write_discontinuity_report(p: EpsParams, out_dir: Path, excitation: Excitation | None = None,
                               progress: Callable[[str], None] | None = None) -> dict:
    """Run :func:`discontinuity_study` and write PNGs and ``summary.md`` into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    study = discontinuity_study(p, excitation, progress)
    t, ref = study["t_s"], study["reference_nm"]
    exc: Excitation = study["excitation"]
    keep = t > 1.0 / exc.frequency_hz
    u = exc.motor_torque_nm(t - (t[1] - t[0]))

    fig, axes = plt.subplots(len(EFFECTS), 1, figsize=(9, 2.2 * len(EFFECTS)), sharex=True)
    for ax, name in zip(axes, EFFECTS, strict=True):
        ax.plot(t[keep], ref[keep], "k-", lw=1.0, label="reference (all off)")
        ax.plot(t[keep], study["effects"][name][keep], "r-", lw=0.8, label=f"{name} on")
        ax.set_ylabel("torque [Nm]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Steering torque, one nonlinear effect at a time")
    fig.tight_layout()
    fig.savefig(out_dir / "effects_time.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 5))
    ax.plot(u[keep], ref[keep], "k-", lw=1.2, label="reference")
    for name in EFFECTS:
        ax.plot(u[keep], study["effects"][name][keep], lw=0.8, label=name)
    ax.set_xlabel("motor torque request [Nm]")
    ax.set_ylabel("steering torque [Nm]")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    ax.set_title("Steering torque against motor torque (hysteresis)")
    fig.tight_layout()
    fig.savefig(out_dir / "effects_hysteresis.png", dpi=110)
    plt.close(fig)

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for pct, y in study["backlash"].items():
        ax1.plot(t[keep], y[keep], lw=0.8, label=f"{pct} %")
        ax2.plot(t[keep], y[keep] - ref[keep], lw=0.8, label=f"{pct} %")
    ax1.plot(t[keep], ref[keep], "k--", lw=0.8, label="no backlash")
    ax1.set_ylabel("torque [Nm]")
    ax2.set_ylabel("torque - reference [Nm]")
    ax2.set_xlabel("time [s]")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, ncol=3)
    fig.suptitle("Backlash 50 % to 250 % of nominal (paper Figure 6)")
    fig.tight_layout()
    fig.savefig(out_dir / "backlash_sweep.png", dpi=110)
    plt.close(fig)

    (out_dir / "summary.md").write_text(summary_markdown(p, study))
    return study


def stderr_progress(message: str) -> None:
    """Progress line on stderr."""
    print(f"[discontinuities] {message}", file=sys.stderr, flush=True)
