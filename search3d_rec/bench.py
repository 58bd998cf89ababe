"""`search3d-rec bench`: stage timings, peak memory and sizes on a default and a scaled synthetic room."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="small rooms only")


def run(args: argparse.Namespace) -> int:
    from search3d_rec.errors import InputError

    raise InputError("bench is not available in this build")
