"""A new run logger in one file: every row as one JSON line (`train.logger: jsonl`), e.g. for a
log shipper. Use it with `plugins: [jsonl_logger.py]` and `train.logger=jsonl`. (After a resume it
appends: rows a killed process logged past its checkpoint appear twice; the CSV logger cuts them.)"""

import json
import math
import os
import uuid

from pbrl_torchrl.logging import register_logger


@register_logger("jsonl")
class JsonlLogger:
    supports_rollout_views = False

    def __init__(self, path, recording_id=None):
        self.file, self.recording_id, self.enabled = open(path, "a"), recording_id or uuid.uuid4().hex, True

    @classmethod
    def open_run(cls, run_dir, num_members, *, flush_every, resume_from, recording_id=None):
        return cls(run_dir / "log.jsonl", recording_id), []

    def _write(self, **row):
        self.file.write(json.dumps(row) + "\n")

    def log_member_scalars(self, iteration, env_steps, metrics):
        for name, values in metrics.items():
            for member, value in enumerate(values.tolist()):
                if not math.isnan(value):
                    self._write(iteration=iteration, env_steps=env_steps, metric=name, member=member, value=value)

    def log_population_scalars(self, iteration, env_steps, metrics):
        for name, value in metrics.items():
            if not math.isnan(float(value)):
                self._write(iteration=iteration, env_steps=env_steps, metric=name, value=float(value))

    def log_event(self, iteration, env_steps, text, level="INFO"):
        self._write(iteration=iteration, env_steps=env_steps, event=text, level=level)

    def sync(self):
        self.file.flush()
        os.fsync(self.file.fileno())

    def close(self, compact=False):
        self.sync()
        self.file.close()
