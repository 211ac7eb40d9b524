"""The terrain task's pieces: procedural heightfield terrain (tiles of difficulty levels x types) and its
torch height lookup, the Go1 model edits, velocity commands, the curriculum, frames and reward terms."""

from pbrl_torchrl.envs.tasks.terrain.heightfield import (
    TERRAIN_TYPES,
    Terrain,
    TerrainConfig,
    generate_terrain,
)

__all__ = ["TERRAIN_TYPES", "Terrain", "TerrainConfig", "generate_terrain"]
