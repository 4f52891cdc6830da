"""``eps-design build``: synthesise, reduce, discretise and check every controller."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

NAMES = ("hinf_modified", "hinf_sksT", "pid", "cascade", "lqg")
FIXED_ORDER = ("pid", "cascade")
"""Methods whose order is fixed by their structure (no min_order/max_order search)."""


def _run(args: argparse.Namespace) -> int:
    from controllers.build import build
    from eps_rt.errors import DesignError
    from eps_rt.resources import artifacts_dir

    names = list(dict.fromkeys(args.controllers)) or list(NAMES)  # each built once
    unknown = [n for n in names if n not in NAMES]
    if unknown:
        raise DesignError(f"unknown controller {unknown[0]!r} (known: {', '.join(NAMES)})")
    out = args.out or artifacts_dir()
    t0 = time.perf_counter()

    def progress(line: str) -> None:
        print(f"[{time.perf_counter() - t0:5.1f} s] {line}", file=sys.stderr, flush=True)

    written: list = []
    results, errors = build(names, args.design, out, progress, strict=args.strict,
                            params_path=args.params, written=written,
                            friction_path=args.friction)
    if results:
        print(f"{'controller':<14} {'order':>9} {'gamma':>7}  Table 2 on the nonlinear model")
    for r in results:
        d = r.controller.design
        gamma = f"{d['gamma']:.3g}" if "gamma" in d else "-"
        passed = sum(1 for f in r.figures if f.passed)
        total = sum(1 for f in r.figures if f.passed is not None)
        # every figure, not only the misses: a retune is judged by how the met ones moved too
        met = ", ".join(_figure_text(f) for f in r.figures if f.passed)
        misses = ", ".join(f"{_figure_text(f)} ({f.target.text})" for f in r.misses)
        print(f"{r.controller.name:<14} {d['order_full']:>4} -> {d['order']:<2} {gamma:>7}  "
              f"{passed}/{total} met" + (f": {met}" if met else "")
              + (f"; MISS {misses}" if misses else ""))
    missing = [r for r in results if r.misses]
    searched = [r.controller.name for r in missing
                if r.controller.design["method"] not in FIXED_ORDER]
    fixed = [r.controller.name for r in missing if r.controller.design["method"] in FIXED_ORDER]
    if searched:
        # the order rule keeps what the full-order controller meets; say that no order met all
        print(f"no order meets every Table 2 target on the nonlinear model for "
              f"{', '.join(searched)} (every order from min_order to max_order checked; the "
              f"full-order controller misses them too): written with their MISS recorded in "
              f"design.requirements and design.order_selection; --strict refuses them")
    if fixed:   # no order search: "every order from min_order to max_order" was untrue here
        print(f"no order search for {', '.join(fixed)} (fixed order by structure), which miss "
              f"Table 2 targets on the nonlinear model: retune their gains; written with "
              f"their MISS recorded in design.requirements; --strict refuses them")
    # every file: after hinf_modified the compensated twin and DEFAULT are rewritten too,
    # which "wrote 1 artifact(s)" left out
    arts = [path.name for path in written if path.suffix == ".json"]
    default = [path for path in written if path.name == "DEFAULT"]
    if written:
        print(f"wrote {len(arts)} artifact(s) to {out} in {time.perf_counter() - t0:.1f} s"
              + (f" ({', '.join(arts)}" if arts else "")
              + (f"; DEFAULT = {default[0].read_text().strip()}" if default else "")
              + (")" if arts else ""), file=sys.stderr)
    else:   # "wrote 0 artifact(s) to DIR" named a folder the refused build never created
        state = "left as it was" if Path(out).is_dir() else "not created"
        print(f"wrote nothing in {time.perf_counter() - t0:.1f} s ({out} {state})",
              file=sys.stderr)
    for line in errors:
        print(f"error: {line}", file=sys.stderr)
    return 1 if errors else 0


def _figure_text(f) -> str:
    """A Table 2 figure as Table 3 of ``eps-design compare`` labels and rounds it
    (``Omax 0.084``, ``band 12.2``)."""
    from controllers.compare import COLUMNS
    from eps_rt.evaluation import format_value

    labels = {(m, name): head.split(" [")[0] for m, name, head in COLUMNS}
    label = labels.get((f.manoeuvre, f.name), f"{f.manoeuvre} {f.name}")
    return f"{label} {format_value(f.name, f.value, f.note)}"


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    from eps_rt.cli import path_arg

    parser = subparsers.add_parser(
        "build", help="synthesise, reduce and discretise the controllers into artifacts",
        description="Design every controller of the design file (default "
                    "controllers/data/design.toml), reduce it to the smallest order that "
                    "keeps the checks, discretise it (Tustin, prewarped at the crossover) and "
                    "write DIR/NAME.json. Without --out, DIR is controllers/artifacts: the "
                    "committed artifacts are overwritten, also with --design; try a retune "
                    "with --design COPY --out DIR. After hinf_modified, its "
                    "friction-compensated twin hinf_modified_fc.json and DEFAULT (the "
                    "service's default artifact) are rebuilt in the same folder. Prints a row "
                    "per controller: full and reduced order, gamma and every Table 2 figure "
                    "on the nonlinear model with friction, a missed one as MISS. Exit status "
                    "0 when every named controller was written (also with a MISS), 1 when "
                    "one was not (its one-line error last: a bad design file, infeasible "
                    "weights, no passing order, a MISS with --strict), 2 a malformed command "
                    "line.")
    parser.add_argument("controllers", nargs="*", metavar="NAME",
                        help=f"controllers to build (default: all of {', '.join(NAMES)})")
    parser.add_argument("--design", metavar="FILE.toml", type=path_arg,
                        help="design settings (default: controllers/data/design.toml)")
    parser.add_argument("--params", metavar="FILE.toml", type=path_arg,
                        help="plant parameter set (default: the design file's, else "
                             "bench_sim/data/eps_default.toml)")
    parser.add_argument("--friction", metavar="FILE.toml", type=path_arg,
                        help="friction-compensation settings of the twin hinf_modified_fc "
                             "(default: controllers/data/friction.toml); only when "
                             "hinf_modified is built")
    parser.add_argument("--out", metavar="DIR", type=path_arg,
                        help="where to write the artifacts (default: controllers/artifacts)")
    parser.add_argument("--strict", action="store_true",
                        help="refuse to write a controller that misses a Table 2 target on "
                             "the nonlinear model")
    parser.set_defaults(func=_run)
