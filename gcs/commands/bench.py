"""`gcs bench NAME`: one benchmark per module in gcs/lab/benchmarks/."""
from __future__ import annotations

import argparse

from gcs.commands._family import add_family, run_family


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_family(p, "gcs.lab.benchmarks", "benchmark")


def run(args: argparse.Namespace) -> int:
    return run_family(args)
