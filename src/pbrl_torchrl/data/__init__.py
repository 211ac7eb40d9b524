"""Per-member replay for off-policy populations."""

from pbrl_torchrl.data.replay import STEP_KEYS, PopulationReplayBuffer

__all__ = ["STEP_KEYS", "PopulationReplayBuffer"]
