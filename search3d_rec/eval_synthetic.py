"""`search3d-rec eval synthetic`: the method's benchmark tables on procedural rooms with ground truth."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", choices=["synthetic"], help="which benchmark")


def run(args: argparse.Namespace) -> int:
    from search3d_rec.errors import InputError

    raise InputError("eval is not available in this build")
