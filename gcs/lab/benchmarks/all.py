"""Run every benchmark in turn with its defaults (what `make bench` does)."""
from __future__ import annotations

import argparse
import importlib
import subprocess
import sys

from gcs.commands._family import members


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--only", nargs="*", default=None, help="benchmark names to run")


def run(args: argparse.Namespace) -> int:
    names = [n for n in members("gcs.lab.benchmarks") if n != "all"]
    if args.only:
        names = [n for n in names if n.replace("_", "-") in args.only or n in args.only]
    failed = []
    for name in names:
        print(f"\n=== gcs bench {name.replace('_', '-')} ===", flush=True)
        r = subprocess.run([sys.executable, "-m", "gcs.cli", "bench", name.replace("_", "-")])
        if r.returncode != 0:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}")
    return 1 if failed else 0
