"""``make demo``: the closed-loop ET-17 endurance with the repository's default configs.

Needs no data files: config/et17.toml (controller) and config/sim/et17_endurance.toml (plant and
scenario). Publishes the controller's state on the loopback telemetry hub while it runs (as
``sim endurance --telemetry``), so ``powerctl monitor`` in another terminal shows it. Prints the
summary and where the plots and logs are.
"""

from __future__ import annotations

import sys

from controller.cli_contract import EXIT_BAD_INPUT, one_line, report_interrupted
from controller.errors import InputError
from sim_harness.sim.command import DEFAULT_CONFIG, DEFAULT_SIM_CONFIG, REPO


def main(out_dir: str = "demo_out/endurance", telemetry: bool = True) -> int:
    """Run the demo; return the exit code."""
    from sim_harness.sim.command import format_summary, run_endurance

    out = REPO / out_dir
    print(f"closed-loop endurance: {DEFAULT_CONFIG.relative_to(REPO)} +"
          f" {DEFAULT_SIM_CONFIG.relative_to(REPO)} -> {out}")
    if telemetry:
        print("live view while it runs: powerctl monitor (in another terminal)")
    try:
        summary = run_endurance(DEFAULT_CONFIG, DEFAULT_SIM_CONFIG, out, telemetry=telemetry)
    except InputError as exc:
        print(f"demo: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as exc:
        return report_interrupted(str(exc), prog="demo")
    for line in format_summary(summary):
        print(line)
    print(f"plots: {', '.join(str(out / f) for f in summary['files'] if f.endswith('.png'))}")
    print(f"CAN log: {out / 'can.log'}  signals: {out / 'signals.csv'}"
          f"  summary: {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
