"""``ludo dataset ...``: read, check, generate and summarise ATRNet-LUDO datasets.

The reader/validator commands live in ``ludo_sim.dataset_cli`` and the generator commands in
``ludo_sim.synth.cli``; each module has ``add_parsers(subparsers)``.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    from ludo_sim import dataset_cli
    from ludo_sim.synth import cli as synth_cli

    p = subparsers.add_parser('dataset', help='read, check, generate and summarise LUDO datasets')
    sub = p.add_subparsers(dest='dataset_command', metavar='SUBCOMMAND', required=True)
    dataset_cli.add_parsers(sub)
    synth_cli.add_parsers(sub)
