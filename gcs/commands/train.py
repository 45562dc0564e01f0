"""`gcs train NAME`: one training per module in gcs/lab/training/."""
from __future__ import annotations

import argparse

from gcs.commands._family import add_family, run_family


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_family(p, "gcs.lab.training", "training")


def run(args: argparse.Namespace) -> int:
    return run_family(args)
