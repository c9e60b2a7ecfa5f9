"""The executor flags shared by the commands that hand jobs to a pool (batch, data prepare)."""

from __future__ import annotations

import argparse


def add_executor_arguments(p: argparse.ArgumentParser, what: str, workers_note: str = "",
                           address_note: str = "") -> None:
    """--executor local|dask, --address ADDR, --workers N. `what`: the jobs that run there."""
    p.add_argument("--executor", choices=("local", "dask"), default="local",
                   help=f"where {what} run (default local)")
    p.add_argument("--address", metavar="ADDR",
                   help="Dask scheduler address (default: DASK_SCHEDULER_ADDRESS, else a "
                   f"LocalCluster){address_note}")
    p.add_argument("--workers", type=int, default=2,
                   help="processes of the local pool or the LocalCluster (default 2)"
                   + workers_note)
