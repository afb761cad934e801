"""``ludo doctor``: check an installation the way ``ros2 doctor`` does."""
from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser('doctor', help='check the installation (ROS wheels, RMW, discovery, versions)')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise SystemExit('ludo doctor: not built yet')
