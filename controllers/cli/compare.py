"""``eps-design compare``: Table 3 per controller and model, figures, Monte Carlo."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

#: The five controllers of issue 3 and the friction-compensated one of issue 7 (its sweep and
#: Table 3 beside the base it compensates).
NAMES = ("hinf_modified", "hinf_modified_fc", "hinf_sksT", "pid", "cascade", "lqg")


def _run(args: argparse.Namespace) -> int:
    from bench_sim.params import load_params
    from controllers.compare import (
        MODELS,
        montecarlo_table,
        run_comparison,
        table3,
        write_report,
    )
    from controllers.figures import plot_bode, plot_manoeuvre, step_window
    from controllers.montecarlo import run_montecarlo
    from eps_rt.artifact import load_artifact
    from eps_rt.errors import ConfigError

    # each compared once; a folder is the artifacts in it
    names = list(dict.fromkeys(_expand_folders(args.controllers))) or list(NAMES)
    samples = args.samples if args.samples is not None else (20 if args.quick else 100)
    if samples < 0:
        raise ConfigError(f"--samples must be >= 0, got {samples}")
    if args.seed < 0:  # numpy's generators take no negative seed (a traceback after the tables)
        raise ConfigError(f"--seed must be >= 0, got {args.seed}")
    models = list(dict.fromkeys(args.models or MODELS))
    bad = [m for m in models if m not in MODELS]
    if bad:
        raise ConfigError(f"unknown model {bad[0]!r} (known: {', '.join(MODELS)})")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"cannot create the report folder {out}: File exists")
    t0 = time.perf_counter()

    def progress(line: str) -> None:
        print(f"[{time.perf_counter() - t0:6.1f} s] {line}", file=sys.stderr, flush=True)

    p = load_params(args.params)
    arts = {n: load_artifact(n) for n in names}
    dt = next(iter(arts.values())).dt_s
    # one sample time for every plant and manoeuvre: another dt would run at the wrong rate
    for name, art in arts.items():
        if abs(art.dt_s - dt) > 1e-9 * dt:
            raise ConfigError(f"{name}: dt = {art.dt_s:g} s, but {names[0]} has {dt:g} s; "
                              f"compare artifacts of one sample time")
    try:  # only now: a refused name or parameter file leaves no empty report folder
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"cannot create the report folder {out}: {error.strerror}") from None
    comp = run_comparison(arts, p, dt, models, progress=progress)
    figures = {}
    window = step_window("step_1nm")  # to the record's end: every tset the table gives
    if "nonlinear" in models:
        figures["Step responses, nonlinear model (paper Fig. 10)"] = plot_manoeuvre(
            comp, "nonlinear", "step_1nm", out / "fig10_step_nonlinear.png", window,
            "1 Nm reference step, nonlinear four-mass model with friction").name
        figures["Sine steering 0.5 Hz at 80 km/h, nonlinear model (paper Fig. 12)"] = \
            plot_manoeuvre(comp, "nonlinear", "sine_steering_0.5hz_80kph",
                           out / "fig12_sine_steering_nonlinear.png",
                           title="driver steers 30 deg at 0.5 Hz, 80 km/h").name
    for model in models:
        if model != "nonlinear":
            figures[f"Step responses, {model} model"] = plot_manoeuvre(
                comp, model, "step_1nm", out / f"fig10_step_{model}.png", window,
                f"1 Nm reference step, {model} model").name
    figures["Bode plots of S, T and KS"] = plot_bode(p, arts, out / "bode_s_t_ks.png", dt).name
    mc = []
    if samples > 0:
        progress(f"monte carlo: {samples} samples, seed {args.seed}")
        mc = run_montecarlo(arts, p, samples, seed=args.seed, dt_s=dt, progress=progress)
    sections = []
    rows: list = []
    sweep_models = [m for m in models if m in ("nonlinear", "detailed")]
    if not sweep_models and not args.no_friction_sweep:   # it was left out without a word
        progress(f"friction sweep skipped: it runs on the nonlinear and detailed models, and "
                 f"--models gave {', '.join(models)}")
    if sweep_models and not args.no_friction_sweep:
        from controllers.friction_sweep import LEVELS, add_to_report, friction_sweep

        levels = (0.0, 1.0) if args.quick else LEVELS
        if args.quick:
            sweep_models = sweep_models[:1]
        progress(f"friction sweep: {len(names)} controller(s) x {', '.join(sweep_models)} x "
                 f"{', '.join(f'{100 * lv:.0f} %' for lv in levels)}")
        rows = friction_sweep(names, levels, sweep_models, params=p, progress=progress)
        sections.append(add_to_report(out, rows))
    report = write_report(comp, mc, out, figures, f"{p.name}", _command(args), sections, dt)
    for model in models:
        print(f"\nTable 3, {model} model (Table 2 targets; ok/FAIL per figure)")
        print(table3(comp, model, style="plain"))
        print(f"\nDisturbances, {model} model")
        print(table3(comp, model, style="plain", disturbances=True))
    if mc:
        print(f"\nMonte Carlo ({samples} samples, +-20 %, seed {args.seed})")
        print(montecarlo_table(mc, style="plain"))
    if rows:
        from controllers.friction_sweep import sweep_table

        print("\nFriction sweep (Table 2 and disturbance figures against the friction level)")
        print(sweep_table(rows, style="plain"))
    print(f"\nreport: {report}", file=sys.stderr)
    return 0


def _expand_folders(words: list[str]) -> list[str]:
    """Each word that is a folder (a scratch ``eps-design build --out DIR``) becomes the
    artifacts in it, the known controllers first in their order, then any other ``*.json``;
    a committed artifact's bare name stays that name (`eps_rt.artifact.load_artifact`).
    Before, a folder was 'cannot read controller artifact DIR: [Errno 21] Is a directory'.

    Raises
    ------
    ConfigError
        For a folder without a ``.json`` file.
    """
    from eps_rt.errors import ConfigError
    from eps_rt.resources import artifacts_dir

    out: list[str] = []
    order = {name: i for i, name in enumerate(NAMES)}
    for word in words:
        folder = Path(word)
        bare_name = "/" not in word and (Path(artifacts_dir()) / f"{word}.json").is_file()
        if bare_name or not folder.is_dir():
            out.append(word)
            continue
        files = sorted(folder.glob("*.json"),
                       key=lambda f: (order.get(f.stem, len(NAMES)), f.name))
        if not files:
            raise ConfigError(f"{word}: a folder without a controller artifact (*.json)")
        out += [str(f) for f in files]
    return out


def _command(args: argparse.Namespace) -> str:
    """The command that makes this report again, from the parsed arguments (not sys.argv,
    which is another program's when compare runs through ``main(argv)``)."""
    import shlex

    words = ["eps-design", "compare", *args.controllers]
    if args.models:
        words += ["--models", *args.models]
    if args.samples is not None:
        words += ["--samples", str(args.samples)]
    if args.seed != 1:
        words += ["--seed", str(args.seed)]
    words += ["--quick"] * bool(args.quick) + ["--no-friction-sweep"] * bool(
        args.no_friction_sweep)
    if args.params:
        words += ["--params", str(args.params)]
    return shlex.join([*words, "--out", str(args.out)])


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    from eps_rt.cli import path_arg

    parser = subparsers.add_parser(
        "compare", help="Table 3 of every controller on three models, figures, Monte Carlo",
        description="Run every Table 2 manoeuvre, the disturbance steps (20 deg driver angle, "
                    "500 N rack force) and the 0.5 Hz / 80 km/h sine steering manoeuvre with "
                    "each artifact named (default: the committed ones) on the linear, "
                    "nonlinear four-mass and detailed "
                    "models; print Table 3 with pass/fail per target; write a markdown report "
                    "with step responses (paper Fig. 10), the sine steering run (Fig. 12), "
                    "Bode plots of S, T, KS and a seeded Monte Carlo over +-20 % production "
                    "tolerances, and a friction sweep (0-150 % of nominal friction) with "
                    "friction_sweep.png.")
    parser.add_argument("controllers", nargs="*", metavar="NAME",
                        help="artifact names (committed, in controllers/artifacts), paths "
                             "of artifact files, or folders (every *.json in it, e.g. an "
                             "'eps-design build --out DIR'; default: the five controllers "
                             "and hinf_modified_fc, the friction-compensated one)")
    parser.add_argument("--out", metavar="DIR", default="compare_out", type=path_arg,
                        help="folder for compare.md and the PNG figures (default: compare_out)")
    parser.add_argument("--models", nargs="+", metavar="MODEL",
                        help="subset of: linear nonlinear detailed (default: all)")
    parser.add_argument("--samples", type=int, metavar="N",
                        help="Monte Carlo samples (default 100, 20 with --quick, 0: none)")
    parser.add_argument("--seed", type=int, default=1,
                        help="Monte Carlo seed, >= 0 (default 1)")
    parser.add_argument("--quick", action="store_true",
                        help="fewer Monte Carlo samples (20); friction sweep at 0 and 100 %% "
                             "on the first sweep model only")
    parser.add_argument("--no-friction-sweep", action="store_true",
                        help="skip the friction sweep (0, 50, 100, 150 %% of nominal friction "
                             "on the nonlinear and detailed models, issue 7)")
    parser.add_argument("--params", metavar="FILE.toml", type=path_arg,
                        help="plant parameter set (default: bench_sim/data/eps_default.toml)")
    parser.set_defaults(func=_run)
