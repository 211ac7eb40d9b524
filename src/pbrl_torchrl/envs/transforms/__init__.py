"""TorchRL transforms for the manipulation tasks."""

from pbrl_torchrl.envs.transforms.plai import PLAI, plai_update

__all__ = ["PLAI", "plai_update"]
