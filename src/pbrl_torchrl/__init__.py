"""pbrl_torchrl: population-based reinforcement learning on TorchRL."""

__version__ = "0.2.0"
