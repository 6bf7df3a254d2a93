"""``agentic-diffusion onboard``: the onboard node as a process, on a real vehicle or a simulated one.

The real vehicle's path (``drone_link.onboard.cli``) imports no simulator; the simulated vehicles
(``--sim``, ``--vehicle betaflight-sitl``) are assembled in ``drone_link.simulated.node``, imported only for them.
"""

from __future__ import annotations

import argparse

from drone_link.onboard.cli import add_arguments  # noqa: F401 (the CLI's interface)


def run(args: argparse.Namespace) -> int:
    if args.vehicle == "betaflight-serial":
        from drone_link.onboard import cli

        return cli.run(args)
    from drone_link.simulated import node

    return node.run(args)
