"""``uavnav export``: a run's greedy policy in one file that loads without the run folder."""

from __future__ import annotations

import argparse

from uavnav.api.policies import export_policy


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """``uavnav export``."""
    p = subparsers.add_parser(
        "export",
        help="write a run's greedy policy to one file that loads without the run folder",
        description=export_command.__doc__,
    )
    p.add_argument("run", metavar="DIR", help="a run folder written by uavnav train")
    p.add_argument(
        "--out",
        required=True,
        metavar="FILE",
        help="the file to write: model.pt for our agents, model.zip for an SB3 baseline",
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        metavar="PT",
        help="the checkpoint to export (default: DIR/checkpoints/final.pt, final.zip for SB3)",
    )
    p.set_defaults(func=export_command)


def export_command(args: argparse.Namespace) -> int:
    """Write a run's greedy policy into one file that uavnav.load_policy, uavnav evaluate and
    uavnav enjoy read without the run folder: for our agents a .pt file (the network's
    state_dict and the resolved config, loadable with torch.load(..., weights_only=True)), for
    an SB3 baseline a copy of its SB3 model file."""
    path = export_policy(args.run, args.out, args.checkpoint)
    print(f"{args.run}: greedy policy written to {path}")
    print(f"load it with uavnav.load_policy({str(path)!r}), or: uavnav evaluate {path}")
    return 0
