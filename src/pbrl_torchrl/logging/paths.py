"""Entity paths of a run's Rerun recording (shared by the writer, the blueprint, readback and plots)."""

APPLICATION_ID = "pbrl_torchrl"
MEMBERS_ROOT = "/members"
POPULATION_ROOT = "/population"
EVENTS_PATH = "/events"
ROLLOUT_PREFIX = "/rollout"  # rollout views (logging.rollout) live under this root
