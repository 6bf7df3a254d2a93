"""``agentic-diffusion train --planner topview|fpv``: the one training loop lives in planners/diffusion/train.py."""

from planners.diffusion.train import add_arguments, run  # noqa: F401
