"""The paper's experimental protocol as one YAML: variants of a base recipe, each repeated S times.

The paper compares |P| in {1, 4, 8, 16} with S = (8, 2, 1, 1) runs so every variant trains 8
agents in total; |P| = 1 with 8 runs is the baseline, run here as one vectorized population of 8
independent seeds with evolution off (identical training, one process).

    base: configs/ppo/humanoid.yaml
    overrides: [train.total_env_steps=2000000]
    variants:
      - {name: ppo_baseline, runs: 1, overrides: [population.size=8, population.evolve=false]}
      - {name: pbrl_p4, runs: 2, overrides: [population.size=4]}
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from pbrl_torchrl.recipes.config import ConfigError, RunConfig, load_config


@dataclass
class Variant:
    name: str
    runs: int = 1
    overrides: list[str] = field(default_factory=list)


@dataclass
class Protocol:
    base: str
    overrides: list[str]
    variants: list[Variant]

    def configs(self, extra_overrides: list[str] | None = None) -> list[tuple[str, RunConfig]]:
        """(variant name, config) for every run, validated up front so a typo fails before run 1."""
        out = []
        for v in self.variants:
            for r in range(v.runs):
                cfg = load_config(self.base, [*self.overrides, *v.overrides, *(extra_overrides or [])])
                cfg.seed += r
                cfg.name = f"{v.name}-s{cfg.seed}"
                out.append((v.name, cfg.validate()))
        return out


def load_protocol(path: str | Path) -> Protocol:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"protocol file {str(path)!r} does not exist")
    data = yaml.safe_load(path.read_text()) or {}
    unknown = set(data) - {"base", "overrides", "variants"}
    if unknown:
        raise ConfigError(f"protocol {path}: unknown key(s) {sorted(unknown)}; valid: base, overrides, variants")
    if "base" not in data or not data.get("variants"):
        raise ConfigError(f"protocol {path}: needs 'base' (a recipe path) and a non-empty 'variants' list")
    base = Path(data["base"])
    if not base.is_absolute() and not base.exists():
        base = path.parent / base
    variants = []
    for i, v in enumerate(data["variants"]):
        if not isinstance(v, dict) or "name" not in v:
            raise ConfigError(f"protocol {path}: variants[{i}] must be a mapping with a 'name'")
        extra = set(v) - {"name", "runs", "overrides"}
        if extra:
            raise ConfigError(f"protocol {path}: variants[{i}] has unknown key(s) {sorted(extra)}; valid: name, runs, overrides")
        runs = v.get("runs", 1)
        if not isinstance(runs, int) or runs < 1:
            raise ConfigError(f"protocol {path}: variants[{i}].runs must be an integer >= 1, got {runs!r}")
        variants.append(Variant(str(v["name"]), runs, list(v.get("overrides", []))))
    return Protocol(str(base), list(data.get("overrides", [])), variants)
