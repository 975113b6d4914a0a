"""``powerctl resim --logs ... --config A.toml (--against B.toml | --reference DIR) --out DIR``."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path
from typing import Any

from controller.cli_contract import InputDir, InputFile, OutputDir, positive_int
from controller.commands import Command
from controller.errors import InputError
from sim_harness.progress import add_quiet_option, set_quiet


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--logs", nargs="+", required=True, metavar="GLOB|DIR",
                   help="CAN logs: files, globs ('logs/**/*.log') or folders (every .log, .asc,"
                        " .blf, .trc, .csv, .mf4 below); any format `powerctl replay` reads")
    p.add_argument("--config", required=True, metavar="A.toml", type=InputFile(".toml"),
                   help="the vehicle config under test (differences are this minus the baseline)")
    side = p.add_mutually_exclusive_group(required=True)
    side.add_argument("--against", metavar="B.toml", type=InputFile(".toml"),
                      help="the baseline: a second vehicle config (its own cell, motor, DBC"
                           " files if it names others)")
    side.add_argument("--reference", metavar="DIR", type=InputDir(what="resim --out folder"),
                      help="the baseline: the --out folder of an earlier powerctl resim run"
                           " (its --config outputs, e.g. of the previous release)")
    p.add_argument("--out", required=True, metavar="DIR", type=OutputDir(),
                   help="output folder: report.md, summary.json, manifest.json, results/,"
                        " outputs/, timing.json; a rerun into it skips finished logs")
    p.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local: one log after the other in this process (default); dask: Dask"
                        " distributed")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=positive_int, metavar="N",
                       help="--engine dask: start a local cluster of N worker processes"
                            " (default: the usable cores)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="--engine dask: use the running cluster at ADDRESS"
                            " (tcp://host:8786); its workers must read the logs and configs at"
                            " the same paths")
    p.add_argument("--fail-if", action="append", default=[], metavar="CONDITION",
                   help="CI gate, repeatable: exit 1 when \"SIGNAL.METRIC OP NUMBER\" holds on any"
                        " log (e.g. \"DischargeCurrentLimit.max_abs_a > 5\"; SIGNAL * = any;"
                        " METRIC ticks_differ, differ_fraction, first_differ_s, max_abs_<unit>,"
                        " mean_abs_<unit>, mean_diff_<unit>; OP > >= < <= == !=) or a log failed")
    add_quiet_option(p, "the summary is still printed")


def _usable_cores() -> int:
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _check_arguments(args: argparse.Namespace) -> None:
    if args.engine != "dask" and (args.workers is not None or args.scheduler is not None):
        raise InputError("--workers and --scheduler need --engine dask")
    for module in ("matplotlib", "tqdm"):
        if importlib.util.find_spec(module) is None:
            raise InputError(f"powerctl resim needs {module}: pip install 'powerctl[resim]'")


def summary_lines(summary: dict[str, Any], cached: int, timing: dict[str, Any],
                  out: Path) -> list[str]:
    """What the command prints: counts, the signals that differ, failures, files, throughput and
    the gate."""
    logs = summary["logs"]
    lines = [f"resim: {logs['total']} logs: {logs['compared']} compared ({cached} from the cache;"
             f" {logs['identical']} identical, {logs['differ']} differ), {logs['failed']} failed"]
    for key, s in summary["signals"].items():
        if not s["ticks_differ"]:
            continue
        text = (f"  {key}: differs on {s['logs_differ']} of {s['logs_compared']} logs"
                f" ({100 * s['differ_fraction']:.3g} % of ticks)")
        if s["kind"] == "numeric":
            mx = next(k for k in s if k.startswith("max_abs") and k != "max_abs_log")
            text += f", max abs diff {s[mx]:.4g} {s['unit']}"
        else:
            top = s["changes"][:3]
            text += ": " + ", ".join(f"{c['from']} → {c['to']} {c['time_s']:.4g} s" for c in top)
        lines.append(text)
    lines += [f"failed: {f['reason']}" for f in summary["failed"]]
    lines.append(f"report: {out / 'report.md'} (summary.json, manifest.json; run times in"
                 " timing.json)")
    if timing["logs_run"]:
        rate = timing["log_hours_per_wall_hour"]
        lines.append(f"throughput: {timing['log_time_run_s'] / 3600:.3g} log-h in"
                     f" {timing['run_wall_s']:.1f} s = {rate if rate is not None else '—'} log-h"
                     f" per wall-h ({timing['engine']}, {timing['workers']} worker(s))")
    gate = summary.get("gate")
    if gate is not None:
        if gate["passed"]:
            lines.append(f"gate: passed ({'; '.join(gate['conditions'])})")
        else:
            bad = sorted({v["log"] for v in gate["violations"]} |
                         {u["log"] for u in gate["unevaluated"]})
            lines.append(f"gate: FAILED on {len(bad)} log(s):")
            for v in gate["violations"]:
                lines.append(f"  {v['log']}: {v['condition']} ({v['signal']} = {v['value']:.6g})")
            for u in gate["unevaluated"]:
                lines.append(f"  {u['log']}: not evaluated ({u['reason']})")
    return lines


def _run(args: argparse.Namespace) -> int:
    from sim_harness.resim.engine import open_engine
    from sim_harness.resim.run import Request, run_resim

    _check_arguments(args)
    set_quiet(args.quiet)
    request = Request(logs=args.logs, config=args.config, out=Path(args.out),
                      against=args.against, reference=args.reference, fail_if=args.fail_if)
    workers = args.workers if args.workers is not None else _usable_cores()
    engine = open_engine(args.engine, workers, args.scheduler)
    try:
        run = run_resim(request, engine)
    finally:
        engine.close()
    for line in summary_lines(run.summary, run.cached, run.timing, request.out):
        print(line)
    return run.exit_code


COMMAND = Command(
    help="re-simulate a log archive through two controller set-ups and diff what they publish",
    description=(
        "Replay every log (open loop, stepped by log time) through the --config set-up and the"
        " baseline (--against a second config, or --reference an earlier run's outputs), compare"
        " every published signal tick by tick, and write per-log results, summary.json and a"
        " Markdown report with a plot of where the differences sit. Results are cached by the"
        " hashes of the log, both set-ups and the controller version. Exit 1 when a --fail-if"
        " condition holds on a log (or a log could not be evaluated), 2 on bad input."
    ),
    add_arguments=_add_arguments,
    run=_run,
)
