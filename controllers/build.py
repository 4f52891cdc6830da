"""``eps-design build``: synthesise, reduce, discretise, check and write every controller.

Per controller (settings in ``controllers/data/design.toml``):

1. the continuous controller: H-infinity (S/KS/T or modified), PID, cascade or LQG/LTR;
2. its full-order Tustin discretisation, prewarped at the loop's crossover, as the reference;
3. order selection (H-infinity and LQG; `ORDER_RULE`): for orders ``min_order ... max_order``
   ascending, balanced truncation (:mod:`controllers.reduction`) then Tustin; an order whose
   controller is stable (integrators allowed) and whose sampled loop is stable with the linear
   plant *and* with every friction linearisation is run on the nonlinear four-mass model with
   friction and the driver arm (the acceptance model). The first that meets there every
   Table 2 target the full-order controller meets is acceptable; if it misses targets, the
   orders above it are checked for one that meets every Table 2 target, which is taken
   instead; if none does, the first acceptable is taken and the build says that no order of
   the range meets Table 2 (the linear figures are recorded, not required);
4. the artifact: written through ``eps_rt.artifact.write_artifact`` and loaded back into the
   runtime's executor, whose commands must equal the design's state space on a test signal;
5. after a new ``hinf_modified``: its friction-compensated twin ``hinf_modified_fc`` and the
   ``DEFAULT`` choice (`controllers.friction_design.update_compensated`), so they always
   derive from the committed base.

A Table 2 target that even the full-order controller misses on the nonlinear model (the dry
friction: DESIGN.md facts) is a miss of the design, not of the reduction: no order meets it, and
the build says so (the accepted order's progress line and the summary: "NO order in 4..12
meets every Table 2 target"), prints it as MISS and records it (``design.requirements``, the
full order's figures in ``design.requirements_full_order``, and ``design.order_selection``:
the rule, the orders refused and why, the first acceptable, what each order above it missed,
``meets_table2_nonlinear``); ``--strict`` refuses to write it.
Infeasible weights, a solver failure or no order that passes give a one-line ``DesignError``
and no artifact for that controller.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import control as ct
import numpy as np

from bench_sim.params import EpsParams, load_params, params_sha256
from controllers import classic, hinf, lqg, model_following, plants, reduction, settings
from controllers.checks import (
    discrete_stability,
    figures_record,
    requirement_figures,
    write_round_trip,
)
from controllers.simulate import DiscreteController, LinearPlant, loop_limits
from eps_rt.errors import DesignError, EpsRtError, shown
from eps_rt.evaluation import Figure
from eps_rt.tomlfile import load_toml

DEFAULT_DESIGN = Path(__file__).with_name("data") / "design.toml"
CONTROLLERS = ("hinf_modified", "hinf_sksT", "pid", "cascade", "lqg")
_METHODS = ("hinf_modified", "hinf_sksT", "pid", "cascade", "lqg")

Progress = Callable[[str], None]


GAMMA_FACTOR = 1.2
"""Default ``gamma_factor`` of an H-infinity table: the controller at this multiple of gamma_min."""
GAMMA_MAX = 100.0
"""Default ``gamma_max`` of an H-infinity table: infeasible weights above it."""


def load_design(path: str | Path | None = None) -> dict:
    """The design settings (TOML) as a dict.

    Raises
    ------
    DesignError
        If the file is missing, not TOML, lacks ``[loop]`` or a controller's ``method``, or
        has a key of the wrong type (:func:`controllers.settings.check_common`).
    """
    file = Path(path) if path is not None else DEFAULT_DESIGN
    doc = load_toml(file, "design file", DesignError)
    for key in ("loop", "reduction"):
        if not isinstance(doc.get(key), dict):
            raise DesignError(f"design file '{file}': missing table [{key}]")
    for name in CONTROLLERS:
        if name in doc and not isinstance(doc[name], dict):
            raise DesignError(f"design file '{file}': {name} must be a table [{name}], got "
                              f"{doc[name]!r}")
        if name in doc and "method" not in doc[name]:  # said "got None"
            raise DesignError(f"design file '{file}': [{name}] has no 'method' (one of "
                              f"{', '.join(_METHODS)})")
        if name in doc and doc[name].get("method") not in _METHODS:
            raise DesignError(f"design file '{file}': [{name}] method must be one of "
                              f"{', '.join(_METHODS)}, got {doc[name].get('method')!r}")
    settings.check_common(doc, f"design file '{file}'")
    doc["_source"] = str(file)
    doc["_sha256"] = hashlib.sha256(file.read_bytes()).hexdigest()
    return doc


def design_file_record(doc: Mapping) -> dict | None:
    """Which design file an artifact was built from (``design.design_file``): its path
    (relative to the repository when inside it) and the SHA-256 of its bytes, so that
    ``sha256sum FILE`` tells whether a copy is the one; None for a design that was not read
    from a file as it is (``_sha256`` absent: a test's edited dict)."""
    if "_sha256" not in doc:
        return None
    return file_record(doc["_source"], doc["_sha256"])


def file_record(path: str | Path, sha256: str | None = None) -> dict:
    """``{"path", "sha256"}`` of a settings file an artifact was built from: the path
    relative to the repository when inside it, the SHA-256 of its bytes (``sha256``, or
    read now)."""
    file = Path(path).resolve()
    root = DEFAULT_DESIGN.resolve().parents[2]
    relative = file.relative_to(root) if file.is_relative_to(root) else file
    if sha256 is None:
        sha256 = hashlib.sha256(file.read_bytes()).hexdigest()
    return {"path": str(relative), "sha256": sha256}


@dataclass
class BuildResult:
    """One built controller and the evidence for it."""

    controller: DiscreteController
    figures: list[Figure]
    linear_figures: list[Figure]
    info: dict = field(default_factory=dict)

    @property
    def misses(self) -> list[Figure]:
        """Table 2 targets missed on the nonlinear model."""
        return [f for f in self.figures if f.passed is False]


def continuous_controller(name: str, section: Mapping, p: EpsParams, where: str
                          ) -> tuple[ct.StateSpace, dict]:
    """The continuous controller of one TOML section and what to record about it."""
    method = section["method"]
    if method == "hinf_modified":
        P = plants.modified_plant(p, section, where)
        res = hinf.synthesize(P, 3, 1, gamma_factor=section.get("gamma_factor", GAMMA_FACTOR),
                              gamma_max=section.get("gamma_max", GAMMA_MAX), name=name,
                              weights="w_s/w_t/w_ks, the disturbance weights w_d and the "
                                      "noise weights w_n1/w_n2")
        return res.K, {"gamma": res.gamma, "gamma_min": res.gamma_min,
                       "closed_loop_hinf_norm": res.closed_loop_norm}
    if method == "hinf_sksT":
        P = plants.sks_t_plant(p, section, where)
        res = hinf.synthesize(P, 1, 1, gamma_factor=section.get("gamma_factor", GAMMA_FACTOR),
                              gamma_max=section.get("gamma_max", GAMMA_MAX), name=name)
        k = res.K  # input e = r - y  ->  (r, y, w) = (k, -k, 0)
        K = ct.ss(k.A, np.hstack([k.B, -k.B, np.zeros_like(k.B)]), k.C,
                  np.hstack([k.D, -k.D, np.zeros_like(k.D)]))
        return K, {"gamma": res.gamma, "gamma_min": res.gamma_min,
                   "closed_loop_hinf_norm": res.closed_loop_norm}
    if method == "pid":
        return classic.pid(section, where), {}
    if method == "cascade":
        return classic.cascade(section, where), {}
    return lqg.lqg_ltr(p, section, where), {}


def _loop_gain(p: EpsParams, K: ct.StateSpace, delay_s: float) -> ct.StateSpace:
    """Loop gain broken at the plant input, ``L = -(K_y G1 + K_w G2) e^{-s delay}``."""
    G = plants.design_plant(p, "four_mass", delay_s)
    Gu = ct.ss(G.A, np.asarray(G.B)[:, :1], G.C, np.asarray(G.D)[:, :1])
    Kyw = ct.ss(K.A, np.asarray(K.B)[:, 1:3], K.C, np.asarray(K.D)[:, 1:3])
    return -ct.series(Gu, Kyw)


def _passes(figures: Sequence[Figure]) -> set[tuple[str, str]]:
    return {(f.manoeuvre, f.name) for f in figures if f.passed}


def _discrete(name: str, Kc: ct.StateSpace, dt_s: float, prewarp_hz: float,
              design: dict) -> DiscreteController:
    Kd = reduction.discretise(Kc, dt_s, prewarp_hz)
    A = np.asarray(Kd.A, dtype=float).reshape(Kd.nstates, Kd.nstates)
    return DiscreteController(name, dt_s, A, np.asarray(Kd.B, dtype=float).reshape(-1, 3),
                              np.asarray(Kd.C, dtype=float).reshape(1, -1),
                              np.asarray(Kd.D, dtype=float).reshape(1, 3), design)


def _order_key(section: Mapping, key: str, default: int, where: str) -> int:
    value = section.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise DesignError(f"{where}: '{key}' must be an integer >= 1, got {shown(value)}")
    return value


def _controller_stable(c: DiscreteController) -> bool:
    if c.A.size == 0:
        return True
    z = np.linalg.eigvals(c.A)
    ok = np.abs(z) <= 1.0 + 1e-9
    marginal = np.abs(z) >= 1.0 - 1e-6
    return bool(np.all(ok) and np.all(~marginal | (np.abs(z - 1.0) <= 1e-6)))


def _as_ss(c: DiscreteController) -> ct.StateSpace:
    return ct.ss(c.A, c.B, c.C, c.D, c.dt_s)


def build_one(name: str, doc: Mapping, p: EpsParams, nonlinear_plant: Any,
              progress: Progress = lambda s: None) -> BuildResult:
    """Design, reduce, discretise and check one controller (nothing written).

    Raises
    ------
    DesignError
        On infeasible weights, a solver failure, an unstable full-order loop, or no order up
        to ``max_order`` that passes the checks of the module docstring.
    """
    if name not in doc:
        raise DesignError(f"{doc.get('_source', 'design')}: no table [{name}]")
    section, loop, red = doc[name], doc["loop"], doc["reduction"]
    where = f"{doc.get('_source', 'design')} [{name}]"
    settings.check_section(section, where)
    dt = float(loop["dt_s"])
    # [loop]'s executor limits, recorded in the artifact (design.loop_limits) so that every
    # later simulation of it (compare, friction sweep, Monte Carlo, the compensated twin)
    # runs at the limits it was chosen at
    limits = loop_limits({"loop_limits": {key: float(loop[key]) for key in
                                          ("torque_limit_nm", "rate_limit_nm_per_s")
                                          if key in loop}})
    robust = bool(section.get("robust_stability",
                              doc.get("acceptance", {}).get("robust_stability", True)))
    t0 = time.perf_counter()
    try:
        Kc, info = continuous_controller(name, section, p, where)
    except DesignError as error:
        # the synthesis' own lines (infeasible weights, SB10FD failures) named neither the
        # design file nor the table, nor that "gamma up to X" is the table's gamma_max
        raise DesignError(_with_source(str(error), section, where)) from None
    n_full = Kc.nstates
    delay_s = float(section.get("delay_s", 1.5 * dt))
    fc = reduction.crossover_hz(_loop_gain(p, Kc, delay_s))
    prewarp = float(red.get("prewarp_hz", 0.0)) or min(fc, 0.4 / dt)
    # gamma_min too: how far the weights are from infeasible, which gamma alone hid
    gamma_text = (f", gamma {info['gamma']:.3g} (gamma_min {info['gamma_min']:.3g} x "
                  f"gamma_factor {float(section.get('gamma_factor', GAMMA_FACTOR)):g})"
                  if "gamma" in info else "")
    progress(f"{name}: continuous controller of order {n_full}{gamma_text}, crossover "
             f"{fc:.1f} Hz ({time.perf_counter() - t0:.1f} s)")
    lin = LinearPlant(p, dt)
    # what else the result depends on besides the section: the shared [reduction] and the
    # effective robust-stability flag (the section's own or [acceptance]'s), so that the
    # artifact alone says how to build it again
    design_base = {"method": section["method"], "settings": _plain(section),
                   "reduction": _plain(red), "robust_stability": robust,
                   "order_full": n_full, "crossover_hz": fc, "prewarp_hz": prewarp,
                   "dt_s": dt, "loop_limits": dict(limits), **info}

    mf = section.get("model_following")

    def candidate(Kr: ct.StateSpace) -> DiscreteController:
        c = _discrete(name, Kr, dt, prewarp, dict(design_base))
        # two-degree-of-freedom reference path (controllers.model_following), if configured
        return model_following.fold(c, p, mf, f"{where}.model_following") if mf else c

    full = candidate(Kc)
    rho_n, rho_w, case = discrete_stability(p, _as_ss(full), dt, robust)
    if not _controller_stable(full):
        z_max = float(np.max(np.abs(np.linalg.eigvals(full.A))))
        raise DesignError(f"{name}: the full-order discrete controller is unstable (controller "
                          f"|z|max = {z_max:.4f}, only integrators at z = 1 are allowed); "
                          f"retune {where}")
    if rho_n >= 1.0:
        raise DesignError(f"{name}: the full-order discrete controller does not stabilise the "
                          f"sampled loop (loop |z|max = {rho_n:.4f}); retune {where}")
    orders = [n_full]
    if section["method"] in ("hinf_modified", "hinf_sksT", "lqg"):
        lo = _order_key(section, "min_order", 1, where)
        hi = _order_key(section, "max_order", n_full, where)
        if lo > hi:
            raise DesignError(f"{where}: min_order {lo} > max_order {hi}")
        if lo > n_full:
            raise DesignError(f"{where}: min_order {lo} is above the order {n_full} of the "
                              f"continuous controller; lower it to at most {n_full}")
        orders = [*range(lo, min(hi, n_full) + 1)]
    full_nl: list[Figure] | None = None
    last_reason = "no order tried"
    tried: dict[str, str] = {}  # order -> why it was refused (the artifact records it)
    scale = np.array([1.0, 1.0, float(red.get("velocity_scale_radps", 50.0))])
    slow = 2.0 * math.pi * float(red.get("slow_hz", 0.5))
    first: tuple | None = None  # the smallest order meeting what the full order meets
    scanned: dict[str, str] = {}  # orders above it, looked at for one meeting all of Table 2
    chosen: tuple | None = None
    for order in orders:
        if first is None and last_reason.startswith("order "):
            progress(f"{name}: {last_reason}")
        reason, c, stab = _stable_candidate(Kc, order, scale, slow, candidate, p, dt, robust)
        if c is None:
            if first is None:
                tried[str(order)] = reason
                last_reason = f"order {order}: {reason}"
            else:
                scanned[str(order)] = reason
                progress(f"{name}: order {order}: {reason}")
            continue
        rho_w, case = stab[1], stab[2]
        progress(f"{name}: order {order}: stable (worst {case}, |z| {rho_w:.4f}); "
                 f"nonlinear check ...")
        if full_nl is None:
            full_nl = (requirement_figures(full, nonlinear_plant, dt, limits=limits)[0]
                       if order < n_full else None)
        nl_figs, _ = requirement_figures(c, nonlinear_plant, dt, limits=limits)
        missed = [f for f in nl_figs if f.passed is False]
        if first is not None:
            scanned[str(order)] = ("meets every Table 2 target" if not missed else
                                   "misses " + ", ".join(f"{f.manoeuvre} {f.name} "
                                                         f"{f.value:.3g}" for f in missed))
            # what it missed: the line before only said "nonlinear check ..."
            progress(f"{name}: order {order}: {scanned[str(order)]}")
            if not missed:
                chosen = (order, c, nl_figs, stab)
                break
            continue
        if full_nl is not None and not _passes(full_nl) <= _passes(nl_figs):
            lost = _lost_targets(full_nl, nl_figs, n_full)
            tried[str(order)] = f"misses on the nonlinear model {lost}"
            last_reason = f"order {order}: {tried[str(order)]}"
            continue
        first = (order, c, nl_figs, stab)
        if not missed:
            chosen = first
            break
        if order < orders[-1]:
            progress(f"{name}: order {order} meets what the full order meets but misses "
                     f"{len(missed)} Table 2 target(s); checking orders {order + 1}.."
                     f"{orders[-1]} for one that meets them all ...")
    if first is None:
        raise DesignError(f"{name}: no order in {orders[0]}..{orders[-1]} passes the checks "
                          f"(last: {last_reason}); in {where}")  # which file: it said none
    order, c, nl_figs, (rho_n, rho_w, case) = chosen or first
    lin_figs, _ = requirement_figures(c, lin, dt, limits=limits)
    reference = full_nl if full_nl is not None else nl_figs
    full_misses = [f"{f.manoeuvre}.{f.name}" for f in reference if f.passed is False]
    c.design.update(order=c.A.shape[0], discrete_loop_rho=rho_n, worst_linearisation=case,
                    worst_linearisation_rho=rho_w,
                    requirements=figures_record(nl_figs),
                    requirements_linear=figures_record(lin_figs),
                    order_selection={
                        "rule": ORDER_RULE, "orders": [orders[0], orders[-1]],
                        "refused": dict(tried), "first_acceptable": first[0],
                        "scanned_above": dict(scanned),
                        "meets_table2_nonlinear": chosen is not None,
                        "full_order_misses_nonlinear": full_misses})
    if full_nl is not None:
        c.design["requirements_full_order"] = figures_record(full_nl)
    progress(f"{name}: order {order} accepted ({time.perf_counter() - t0:.1f} s)"
             + _miss_note(nl_figs, reference, order, n_full, orders, first[0]))
    return BuildResult(c, nl_figs, lin_figs, {"full_nonlinear": full_nl})


def _with_source(text: str, section: Mapping, where: str) -> str:
    """A synthesis error with the design file and table it came from (and, for the
    H-infinity ones, which key "gamma up to X" is), unless it names them already."""
    if where in text:
        return text
    extra = ""
    if section["method"] in ("hinf_modified", "hinf_sksT") and "gamma up to" in text:
        extra = f", gamma_max = {float(section.get('gamma_max', GAMMA_MAX)):g}"
    return f"{text}; in {where}{extra}"


def _stable_candidate(Kc: ct.StateSpace, order: int, scale: np.ndarray, slow: float,
                      candidate: Callable[[ct.StateSpace], DiscreteController], p: EpsParams,
                      dt: float, robust: bool
                      ) -> tuple[str, DiscreteController | None, tuple[float, float, str]]:
    """The discrete controller of one order, or why it is refused (reduction, an unstable
    controller, an unstable sampled loop): ``(reason, controller or None, (rho_nominal,
    rho_worst, worst_case))``."""
    try:
        Kr = reduction.reduce(Kc, order, scale, slow)
    except DesignError as error:
        return str(error), None, (math.nan, math.nan, "")
    c = candidate(Kr)
    if not _controller_stable(c):
        return "the discrete controller has a pole outside |z| <= 1", None, (math.nan,
                                                                           math.nan, "")
    rho_n, rho_w, case = discrete_stability(p, _as_ss(c), dt, robust)
    if rho_n >= 1.0 or rho_w >= 1.0:
        worst = f", {case} |z| {rho_w:.4f}" if case != "nominal" else ""
        return (f"sampled loop unstable (nominal |z| {rho_n:.4f}{worst})", None,
                (rho_n, rho_w, case))
    return "", c, (rho_n, rho_w, case)


#: How `build_one` chooses the order (recorded in every artifact's ``design.order_selection``).
ORDER_RULE = ("smallest order from min_order to max_order whose discrete controller is stable "
              "(integrators allowed), whose sampled loop is stable with the linear plant and "
              "every friction linearisation, and which meets every Table 2 target on the "
              "nonlinear four-mass model with friction and the driver arm; if no order does, "
              "the smallest such order that meets there every target the full-order "
              "controller meets (the build says so)")


def _lost_targets(full: Sequence[Figure], reduced: Sequence[Figure], n_full: int) -> str:
    """The targets the full order meets and a reduced one misses, with both values."""
    by = {(f.manoeuvre, f.name): f for f in full}
    lost = sorted(_passes(full) - _passes(reduced))
    return "; ".join(
        f"{f.manoeuvre} {f.name} {f.value:.3g} ({f.target.text if f.target else '-'}; order "
        f"{n_full}: {by[(f.manoeuvre, f.name)].value:.3g})"
        for f in reduced if (f.manoeuvre, f.name) in lost)


def _miss_note(figures: Sequence[Figure], reference: Sequence[Figure], order: int,
               n_full: int, orders: Sequence[int], first: int) -> str:
    """The end of the accepted order's progress line: whether it meets Table 2, and when it
    does not, that no order of the searched range does (each was checked)."""
    missed = [f for f in figures if f.passed is False]
    if not missed:
        above = f" (order {first} meets only what the full order meets)" if order != first else ""
        return f"; the smallest order that meets every Table 2 target on the nonlinear model{above}"
    text = ", ".join(f"{f.manoeuvre} {f.name} {f.value:.3g} ({f.target.text})"
                     for f in missed if f.target is not None)
    n_ref = sum(1 for f in reference if f.passed is False)
    who = (f"the full-order controller (order {n_full}) misses {n_ref} target(s)"
           if order < n_full else f"{n_full} is the only order")
    return (f"; NO order in {orders[0]}..{orders[-1]} meets every Table 2 target on the "
            f"nonlinear model ({who}); this order keeps what the full order meets and misses "
            f"{text} (written with MISS; --strict refuses it)")


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def provenance(p: EpsParams) -> dict:
    """Plant parameter set and tool versions for the artifact's ``design``."""
    import platform

    import scipy
    import slycot

    return {"plant_params": p.name, "plant_params_sha256": params_sha256(p),
            "tools": {"python": platform.python_version(), "control": ct.__version__,
                      "slycot": slycot.__version__, "numpy": np.__version__,
                      "scipy": scipy.__version__}}


def write_checked(result: BuildResult, out_dir: Path, p: EpsParams, doc: Mapping) -> Path:
    """Write the artifact and check the round trip through the runtime's executor
    (`controllers.checks.write_round_trip`).

    Raises
    ------
    DesignError
        If the executor loaded from the file does not reproduce the design's commands.
    """
    c = result.controller
    c.design.update(provenance(p))
    source = design_file_record(doc)
    if source is not None:
        c.design["design_file"] = source
    return write_round_trip(out_dir / f"{c.name}.json", name=c.name, dt_s=c.dt_s, A=c.A,
                            B=c.B, C=c.C, D=c.D, design=c.design)


def build(names: Sequence[str], design_path: str | Path | None, out_dir: str | Path,
          progress: Progress = lambda s: None, strict: bool = False,
          params_path: str | Path | None = None, compensate: bool = True,
          written: list[Path] | None = None, friction_path: str | Path | None = None
          ) -> tuple[list[BuildResult], list[str]]:
    """Build the named controllers into ``out_dir``.

    With ``compensate`` (default) a newly written ``hinf_modified`` is followed by its
    friction-compensated twin and the ``DEFAULT`` choice (step 5 of the module docstring),
    with the friction settings of ``friction_path`` (default
    ``controllers/data/friction.toml``), read and checked before any synthesis.

    Returns
    -------
    results : list of BuildResult
        The controllers written.
    errors : list of str
        One line per controller that was not written (the others are still built).

    ``written``, when given, receives the path of every file written, in order: the
    artifacts, then ``hinf_modified_fc.json`` and ``DEFAULT`` when they were rebuilt.
    """
    written = [] if written is None else written
    from bench_sim.nonlinear import FourMassPlant

    doc = load_design(design_path)
    friction = None
    if compensate and "hinf_modified" in names:
        # read now: a bad copy of friction.toml refused after hinf_modified was written
        # would leave a base without its twin and a stale DEFAULT
        from controllers.friction_settings import DEFAULT_SETTINGS_PATH, load_settings

        friction = load_settings(friction_path)
        friction_file = file_record(friction_path or DEFAULT_SETTINGS_PATH)
    elif friction_path is not None:
        raise DesignError(f"friction settings '{friction_path}' are used only when "
                          f"hinf_modified is built (for its twin hinf_modified_fc)")
    from_design = doc.get("plant", {}).get("params") or None
    try:
        p = load_params(params_path or from_design)
    except EpsRtError as error:
        if params_path or not from_design:
            raise
        # the user typed no such path: say where it came from and how it is resolved
        raise DesignError(f"design file '{doc['_source']}' [plant] params: {error} (a "
                          f"relative path is taken from the current directory, {Path.cwd()})"
                          ) from None
    out = Path(out_dir)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise DesignError(f"cannot create the artifact folder {out}: {error.strerror}") from None
    plant = FourMassPlant(p, friction=True)
    results, errors = [], []
    for name in names:
        try:
            res = build_one(name, doc, p, plant, progress)
            if strict and res.misses:
                miss = ", ".join(f"{f.manoeuvre} {f.name} {f.value:.3g}" for f in res.misses)
                raise DesignError(f"{name}: misses Table 2 on the nonlinear model ({miss}); "
                                  f"not written (--strict)")
            written.append(write_checked(res, out, p, doc))
            results.append(res)
        except EpsRtError as error:
            errors.append(str(error))
            # where in the sequence; the line itself closes the output (eps-design build
            # printed it twice, here and there)
            progress(f"{name}: not written (the error is at the end)")
    if compensate and any(r.controller.name == "hinf_modified" for r in results):
        # the compensated artifact and DEFAULT are derived from hinf_modified: rebuild them
        # with it, or choose_default refuses the stale pair (sha of another base)
        from controllers.friction_design import update_compensated

        progress("hinf_modified_fc: friction compensation on the new base; choosing DEFAULT "
                 "(nonlinear and detailed model, 50/100/150 % friction) ...")
        try:
            path, choice = update_compensated(p, out, friction, progress=progress,
                                              settings_file=friction_file)
            written += [path, out / "DEFAULT"]
            progress(f"wrote {path.name}; DEFAULT = {choice}")
        except EpsRtError as error:
            errors.append(f"hinf_modified_fc: {error}")
            progress("hinf_modified_fc: not written (the error is at the end)")
    if created and not any(out.iterdir()):
        out.rmdir()     # nothing written: no empty folder left behind for a refused build
    return results, errors
