"""A new mutation scheme in one file: Ray Tune's PBT explore step as `population.mutation: tune`.
With probability `resample_probability` a value is drawn afresh from the prior, otherwise it is
multiplied by `population.perturb_low` or `perturb_high` (50/50). Use it with `plugins: [explore.py]`."""

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from pbrl_torchrl.population import Mutation, register_mutation


@register_mutation("tune")
@dataclass
class TuneExplore(Mutation):
    low: float = 0.8
    high: float = 1.2
    resample_probability: float = 0.25  # Ray Tune's default
    clamp: bool = True

    @classmethod
    def from_config(cls, population):
        return cls(population.perturb_low, population.perturb_high, clamp=population.clamp)

    def _mutate(self, parents, space, generator):
        m = parents.batch_size[0]
        fresh = space.sample(m, generator)
        out = {}
        for name in space.names:
            resample = torch.rand(m, generator=generator, dtype=torch.float64) < self.resample_probability
            up = torch.rand(m, generator=generator, dtype=torch.float64) < 0.5
            factor = torch.where(
                up, torch.tensor(self.high, dtype=torch.float64), torch.tensor(self.low, dtype=torch.float64)
            )
            out[name] = torch.where(resample, fresh.get(name), parents.get(name) * factor)
        return TensorDict(out, batch_size=parents.batch_size)
