"""Procedural heightfield terrain (tiles of difficulty levels x types) and its torch height lookup."""

from pbrl_torchrl.envs.tasks.terrain.heightfield import TERRAIN_TYPES, Terrain, TerrainConfig, generate_terrain

__all__ = ["TERRAIN_TYPES", "Terrain", "TerrainConfig", "generate_terrain"]
