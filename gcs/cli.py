"""`gcs`: the AeroTag command line.

Each subcommand lives in gcs/commands/<name>.py with `add_arguments(parser)` and `run(args) -> int`.
Those modules import only argparse-level things at the top; heavy imports go inside `run`, so
`gcs --help` stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from gcs.config import LOG_LEVELS

# name -> (module, one-line help). Order is the order `gcs --help` lists them.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("gcs.commands.demo", "run the station on the embedded simulated world (no hardware)"),
    "sim": ("gcs.commands.sim", "run only the simulated drone, world and watches"),
    "fly": ("gcs.commands.fly", "run the live station against a real or simulated drone"),
    "review": ("gcs.commands.review", "post-flight review of a recorded mission in the web view"),
    "fuse": ("gcs.commands.fuse", "offline identity fusion on posture observations (JSON Lines)"),
    "track": ("gcs.commands.track", "MOTChallenge tracks from a video file"),
    "posture": ("gcs.commands.posture", "offline posture classification of watch or video windows"),
    "train": ("gcs.commands.train", "train the posture models"),
    "eval": ("gcs.commands.eval", "evaluation tables (tracking, posture, fusion)"),
    "bench": ("gcs.commands.bench", "benchmarks"),
    "models": ("gcs.commands.models", "build and check the ONNX model files"),
    "data": ("gcs.commands.data", "fetch the real data sets into the cache"),
    "tlog": ("gcs.commands.tlog", "read a MAVLink telemetry log into a timeline"),
    "relay": ("gcs.commands.relay", "republish a camera stream over Zenoh"),
    "calibrate": ("gcs.commands.calibrate", "camera intrinsics from checkerboard views"),
    "watch-bridge": ("gcs.commands.watch_bridge", "republish a phone or watch sensor app (CSV, phyphox, "
                     "Sensor Logger) as a watch over Zenoh"),
    "missions": ("gcs.commands.missions", "recorded missions: list, purge, retention, import-tlog, export, rerun, search"),
    "watch-floor": ("gcs.commands.watch_floor", "supervisor station: every drone's people in one view"),
    "signing": ("gcs.commands.signing", "give the drone its MAVLink 2 signing key (SETUP_SIGNING)"),
}


def _log_level(text: str) -> str:
    if text.lower() not in LOG_LEVELS:
        raise argparse.ArgumentTypeError(f"'{text}' is not a log level (allowed: {', '.join(LOG_LEVELS)})")
    return text.lower()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gcs", description="AeroTag ground control station: tags people in a drone's video "
        "with their smartwatch identity.")
    parser.add_argument("--config", metavar="FILE", help="station configuration (TOML)")
    parser.add_argument("--set", metavar="SECTION.KEY=VALUE", action="append", default=[],
                        help="override one configuration value (repeatable)")
    parser.add_argument("--log-level", default=None, type=_log_level, metavar="LEVEL",
                        help=f"one of {', '.join(LOG_LEVELS)} (default: station.log_level)")
    parser.add_argument("--log-json", action="store_true", help="log one JSON object per line")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name != module_name:
                raise
            continue  # not built yet
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_module", None):
        parser.print_help()
        return 2
    from gcs.config import ConfigError, load_config
    from gcs.logs import setup_logging

    try:
        args.cfg = load_config(args.config, args.set)
    except ConfigError as e:
        print(f"gcs: {e}", file=sys.stderr)
        return 2
    setup_logging(args.log_level or args.cfg["station"]["log_level"],
                  json_lines=args.log_json or bool(args.cfg["station"]["log_json"]))
    try:
        return int(args._module.run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except ModuleNotFoundError as e:
        from gcs.extras import missing_extra_message

        if (msg := missing_extra_message(args.command, e)) is None:
            raise
        print(msg, file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
