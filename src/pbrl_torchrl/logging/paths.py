"""Entity paths of a run's Rerun recording (shared by the writer, the blueprint, readback and plots)."""

import re

APPLICATION_ID = "pbrl_torchrl"
MEMBERS_ROOT = "/members"
POPULATION_ROOT = "/population"
EVENTS_PATH = "/events"
ROLLOUT_PREFIX = "/rollout"  # rollout views (logging.rollout) live under this root
MEMBER_LEAF = re.compile(r"^m(\d+)$")  # the leaf of a member series: /members/<metric>/m07
