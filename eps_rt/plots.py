"""PNG plots of reports and replays (matplotlib with the Agg backend, imported lazily).

Each function draws one figure from plain arrays into ``path`` and returns ``path``, so the
report and the replay comparison share one look and no caller needs a display. matplotlib is
imported inside the functions: importing this module costs nothing, and ``eps-rt --help``
stays fast.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

_DPI = 110


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    # fixed margins instead of tight_layout, which costs a full extra draw per figure
    fig.subplots_adjust(left=0.11, right=0.98, bottom=0.13, top=0.9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    _pyplot().close(fig)
    return path


def _decimate(*arrays: np.ndarray, limit: int = 6000) -> tuple[np.ndarray, ...]:
    """Every k-th sample so a line has at most about ``limit`` points (keeps plots small)."""
    n = arrays[0].shape[0]
    step = max(1, n // limit)
    return tuple(a[::step] for a in arrays)


def plot_lines(path: str | Path, t_s: np.ndarray, series: Sequence[tuple[str, np.ndarray]], *,
               title: str, ylabel: str, xlabel: str = "time [s]",
               spans: Sequence[tuple[float, float, str]] = ()) -> Path:
    """Several series over one time axis.

    Parameters
    ----------
    path : str or Path
        PNG to write.
    t_s : ndarray, shape (n,)
        Time [s].
    series : sequence of (label, ndarray shape (n,))
        The lines, in drawing order.
    title, ylabel, xlabel : str
        Labels (with units).
    spans : sequence of (t_from_s, t_to_s, label)
        Shaded intervals (e.g. the manoeuvres), labelled at the top.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    for k, (t0, t1, label) in enumerate(spans):
        ax.axvspan(t0, t1, color=f"C{k % 10}", alpha=0.08)
        ax.text(t0, 0.99 - 0.05 * (k % 3), f" {label}", transform=ax.get_xaxis_transform(),
                fontsize=7, va="top", color=f"C{k % 10}")
    for label, values in series:
        t, v = _decimate(np.asarray(t_s), np.asarray(values, dtype=float))
        ax.plot(t, v, label=label, linewidth=0.9)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if len(series) > 1:
        ax.legend(loc="best", fontsize=8)
    return _save(fig, Path(path))


def plot_histogram(path: str | Path, values: np.ndarray, *, title: str, xlabel: str,
                   marks: Sequence[tuple[str, float]] = ()) -> Path:
    """Histogram with a logarithmic count axis (tails stay visible) and vertical marks.

    ``marks`` are (label, value) pairs, e.g. the percentiles, drawn as dashed lines.
    """
    plt = _pyplot()
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    fig, ax = plt.subplots(figsize=(7, 4))
    if values.size:
        counts, edges = np.histogram(values, bins=min(200, max(10, values.size // 20)))
        # one filled outline instead of a rectangle per bin: the same picture, far cheaper
        ax.stairs(np.where(counts > 0, counts, 0.5), edges, fill=True, color="C0",
                  baseline=0.5)
        ax.set_yscale("log")
        ax.set_ylim(bottom=0.5)
    for k, (label, x) in enumerate(marks):
        ax.axvline(x, color=f"C{k + 1}", linestyle="--", linewidth=0.9, label=label)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("cycles")
    ax.grid(True, alpha=0.3)
    if marks:
        ax.legend(fontsize=8)
    return _save(fig, Path(path))


def plot_bode_magnitude(path: str | Path, frequency_hz: np.ndarray, ratio: np.ndarray, *,
                        title: str, tolerance: float, target_hz: float) -> Path:
    """Amplitude ratio measured/reference over frequency, with the ``1 +- tolerance`` band.

    Parameters
    ----------
    frequency_hz, ratio : ndarray, shape (m,)
        Stepped-sine frequencies [Hz] and amplitude ratios [1].
    tolerance : float
        Half width of the band around 1 (0.2 in Table 2).
    target_hz : float
        Frequency up to which the ratio must stay in the band (16 Hz), drawn as a line.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.axhspan(1.0 - tolerance, 1.0 + tolerance, color="C2", alpha=0.15,
               label=f"1 ± {tolerance:g}")
    ax.axvline(target_hz, color="C3", linestyle="--", linewidth=0.9,
               label=f"required up to {target_hz:g} Hz")
    ax.semilogx(frequency_hz, ratio, "o-", color="C0", label="measured / reference")
    ax.set_title(title)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("amplitude ratio [1]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, Path(path))


def exceedance(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Share of values at least x, at each bin's lower edge x, from a 1 µs histogram.

    Parameters
    ----------
    counts : ndarray, shape (m,)
        Counts per bin; bin b holds [b, b + 1) µs (the last one everything beyond), as
        :class:`eps_rt.timing.LatencyStats` keeps them.

    Returns
    -------
    x_us : ndarray, shape (k,)
        Lower bin edges 1, 2, ... up to the highest non-empty bin [µs] (k = 0 for an empty
        histogram, or one whose values are all below 1 µs).
    share : ndarray, shape (k,)
        Share of the values that lie at or beyond ``x_us`` [1]; the same bins as
        ``LatencyStats.percentile_us``, so a percentile q is at most x exactly where
        ``share(x) <= 1 - q / 100``.
    """
    counts = np.asarray(counts, dtype=np.int64)
    n = int(counts.sum())
    nz = np.flatnonzero(counts)
    if n == 0 or nz[-1] == 0:
        return np.zeros(0), np.zeros(0)
    at_least = np.cumsum(counts[::-1])[::-1]          # at_least[b]: values in bins >= b
    top = int(nz[-1])
    return np.arange(1, top + 1, dtype=float), at_least[1:top + 1] / n


def plot_exceedance(path: str | Path,
                    panels: Sequence[tuple[str, str, Sequence[tuple[str, np.ndarray]],
                                           Sequence[tuple[str, float, float]]]], *,
                    title: str) -> Path:
    """Exceedance curves (share of cycles at least x) of 1 µs histograms, log-log, side by side.

    A target "pq <= X" is the mark (X, 1 - q/100): the curve must pass on or below it. That
    reads at a glance where a histogram of counts hides the percentile in its tail.

    Parameters
    ----------
    path : str or Path
        PNG to write.
    panels : sequence of (title, xlabel, series, marks)
        One axes each: ``series`` are (label, counts shape (m,)) as :func:`exceedance` takes
        them; ``marks`` are (label, x_us, share) target points.
    title : str
        The figure's title.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 5.6), squeeze=False)
    for ax, (name, xlabel, series, marks) in zip(axes[0], panels, strict=True):
        floor = 1.0
        for k, (label, counts) in enumerate(series):
            x_us, share = exceedance(counts)
            if x_us.size == 0:
                continue
            floor = min(floor, float(share[-1]))
            ax.step(x_us, share, where="post", color=f"C{k % 10}", linewidth=1.1, label=label)
        for k, (label, x_us, share) in enumerate(marks):
            ax.plot([x_us], [share], marker="v", markersize=9, linestyle="none",
                    color="black" if k == 0 else "dimgrey", label=label)
            ax.axvline(x_us, color="grey", linestyle=":", linewidth=0.8)
            floor = min(floor, share)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(floor / 3, 1.5)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel(xlabel + " (1 us bins)")
        ax.set_ylabel("share of cycles at least x")
        ax.grid(True, which="both", alpha=0.3)
        # below the axes: inside, it covered the curves of a good loop (low, at the left)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
    fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.3, top=0.9, wspace=0.22)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path
