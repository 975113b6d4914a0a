"""Regenerate the golden replay fixtures: ``python -m sim_harness.golden``.

``tests/data/golden_input.log`` is a 5 s synthetic drive (seed 3); ``golden_output.log`` is what
the controller sends when that log is replayed. Rerun after an intended change of behaviour
(model, limits, encoding) and review the diff of the output file.
"""

from __future__ import annotations

from pathlib import Path

from controller.config.loader import load_settings
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from sim_harness.replay.candump import CandumpWriter
from sim_harness.replay.engine import replay_stepped
from sim_harness.replay.readers import read_frames
from sim_harness.synthetic import write_log

REPO = Path(__file__).resolve().parent.parent
DATA = REPO / "tests" / "data"
CONFIG = REPO / "config" / "et17.toml"


def replay_to(log_in: Path, log_out: Path, config: Path = CONFIG) -> None:
    """Replay ``log_in`` (stepped) and write the controller's frames to ``log_out``."""
    settings = load_settings(config)
    controller = Controller(settings, load_settings_dbc(settings))
    writer = CandumpWriter(log_out, settings.bus.channel)
    try:
        replay_stepped(controller, read_frames(log_in), None,
                       on_tick_outputs=writer.write_messages)
    finally:
        writer.stop()


def main() -> None:
    """Write both golden files."""
    DATA.mkdir(parents=True, exist_ok=True)
    settings = load_settings(CONFIG)
    write_log(settings, DATA / "golden_input.log", duration_s=5.0, seed=3)
    replay_to(DATA / "golden_input.log", DATA / "golden_output.log")
    print(f"wrote {DATA / 'golden_input.log'} and {DATA / 'golden_output.log'}")


if __name__ == "__main__":
    main()
