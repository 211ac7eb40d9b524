"""Isaac Gym AnymalTerrain-style terrain: a grid of tiles, rows = difficulty levels, columns = types.

Heights are an ``(ny, nx)`` float64 array ``heights[iy, ix]`` in metres, sampled every
``horizontal_scale`` metres; sample ``(iy, ix)`` sits at world ``(ix * h, iy * h)`` (the terrain's
corner is the world origin). Level ``l`` spans ``x in [border + l*tile, border + (l+1)*tile]`` and type
``t`` spans the same in ``y``. A flat border surrounds the tiles. Tile heights follow
isaacgym's ``terrain_utils`` (pyramid slopes, random uniform, pyramid stairs, discrete obstacles),
with the maxima scaled down for the Go1 (about half ANYmal's leg length); see docs/quadruped.md.

:meth:`Terrain.height` evaluates the surface MuJoCo collides with (each cell split into two
triangles) for any batch of points, vectorized in torch; ``mode="bilinear"`` gives the bilinear
interpolant instead (equal at the samples).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

TERRAIN_TYPES = ("smooth_slope", "rough_slope", "stairs_up", "stairs_down", "discrete", "random_uniform")


@dataclass
class TerrainConfig:
    num_levels: int = 10
    types: tuple[str, ...] = TERRAIN_TYPES
    tile_size: float = 8.0  # metres (Isaac: 8 x 8)
    border: float = 3.0  # flat border around the tiles, metres
    horizontal_scale: float = 0.1  # metres per sample
    vertical_scale: float = 0.005  # height quantization (Isaac's int16 heights)
    platform: float = 2.0  # flat square at each tile centre (spawn area), metres; at most 0.4 * tile_size
    max_slope: float = 0.35  # rise/run at the hardest level (Isaac: 0.4)
    rough_amplitude: float = 0.04  # +- metres of the random-uniform noise (Isaac: 0.05)
    max_step_height: float = 0.12  # stairs at the hardest level (Isaac: 0.05 + 0.175 = 0.225)
    min_step_height: float = 0.03
    step_width: float = 0.3  # (Isaac: 0.31)
    max_obstacle_height: float = 0.12  # discrete obstacles (Isaac: 0.025 + 0.15)
    min_obstacle_height: float = 0.02
    num_obstacles: int = 20
    seed: int = 0


@dataclass
class Terrain:
    config: TerrainConfig
    heights: np.ndarray  # (ny, nx) metres

    @property
    def size(self) -> tuple[float, float]:
        ny, nx = self.heights.shape
        h = self.config.horizontal_scale
        return (nx - 1) * h, (ny - 1) * h

    def tile_origin(self, level, ttype) -> tuple:
        """Centre (x, y) of tile (level, type); numpy or torch arrays broadcast."""
        c = self.config
        return c.border + (level + 0.5) * c.tile_size, c.border + (ttype + 0.5) * c.tile_size

    # -- MuJoCo ----------------------------------------------------------------------------
    def add_to_spec(self, spec: mujoco.MjSpec, name: str = "terrain", base_depth: float = 1.0) -> mujoco.MjsGeom:
        """Adds the heightfield asset and a world geom (contype=1, conaffinity=0) to ``spec``."""
        ny, nx = self.heights.shape
        lo, hi = float(self.heights.min()), float(self.heights.max())
        span = max(hi - lo, 1e-3)
        lx, ly = self.size
        hf = spec.add_hfield(name=name, nrow=ny, ncol=nx, size=[lx / 2, ly / 2, span, base_depth])
        hf.userdata = ((self.heights - lo) / span).astype(np.float32).ravel().tolist()
        geom = spec.worldbody.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_HFIELD,
            hfieldname=name,
            pos=[lx / 2, ly / 2, lo],
            contype=1,
            conaffinity=0,
            condim=3,
            friction=[1.0, 0.005, 0.0001],
            rgba=[0.55, 0.5, 0.45, 1],
        )
        return geom

    # -- torch lookup ------------------------------------------------------------------------
    def torch_heights(self, device: torch.device | str = "cpu") -> torch.Tensor:
        if getattr(self, "_t", None) is None or self._t.device != torch.device(device):
            self._t = torch.as_tensor(self.heights, dtype=torch.float64, device=device)
        return self._t

    def height(self, x: torch.Tensor, y: torch.Tensor, mode: str = "triangle") -> torch.Tensor:
        """Surface height at world points ``(x, y)`` (any equal shapes); points outside are clamped."""
        t = self.torch_heights(x.device)
        ny, nx = t.shape
        h = self.config.horizontal_scale
        fx = (x / h).clamp(0, nx - 1 - 1e-9)
        fy = (y / h).clamp(0, ny - 1 - 1e-9)
        ix = fx.floor().long().clamp(max=nx - 2)
        iy = fy.floor().long().clamp(max=ny - 2)
        u, v = fx - ix, fy - iy
        flat = t.reshape(-1)
        i00 = iy * nx + ix
        z00, z10, z01, z11 = flat[i00], flat[i00 + 1], flat[i00 + nx], flat[i00 + nx + 1]
        if mode == "bilinear":
            return (z00 * (1 - u) + z10 * u) * (1 - v) + (z01 * (1 - u) + z11 * u) * v
        # MuJoCo splits each cell along the (0,0)-(1,1) diagonal
        lower = u >= v
        return torch.where(lower, z00 + (z10 - z00) * u + (z11 - z10) * v, z00 + (z01 - z00) * v + (z11 - z01) * u)


def _tile(kind: str, d: float, n: int, c: TerrainConfig, rng: np.random.Generator) -> np.ndarray:
    """One ``(n, n)`` tile of difficulty ``d`` in [0, 1]; index [iy, ix], centre at n/2."""
    h = c.horizontal_scale
    coords = (np.arange(n) - (n - 1) / 2) * h
    xx, yy = np.meshgrid(coords, coords)
    cheb = np.maximum(np.abs(xx), np.abs(yy))  # distance to centre along the pyramid's rings
    half_plat = min(c.platform, 0.4 * c.tile_size) / 2  # small tiles keep 60% of their width non-flat
    half = (n - 1) / 2 * h
    z = np.zeros((n, n))
    if kind in ("smooth_slope", "rough_slope"):
        slope = c.max_slope * d
        z = slope * (half - np.maximum(cheb, half_plat))  # pyramid: highest (flat) at the platform
        z -= z.min()
        if kind == "rough_slope":
            z = z + rng.uniform(-c.rough_amplitude, c.rough_amplitude, size=(n, n)) * (cheb > half_plat)
    elif kind in ("stairs_up", "stairs_down"):
        step = c.min_step_height + (c.max_step_height - c.min_step_height) * d
        rings = np.floor((half - cheb) / c.step_width)
        rings_plat = np.floor((half - half_plat) / c.step_width)
        z = step * np.minimum(rings, rings_plat)
        if kind == "stairs_down":
            z = -z
    elif kind == "discrete":
        hmax = c.min_obstacle_height + (c.max_obstacle_height - c.min_obstacle_height) * d
        for _ in range(c.num_obstacles):
            w, l = rng.uniform(0.4, 1.0, size=2)
            cx, cy = rng.uniform(-half, half, size=2)
            mask = (np.abs(xx - cx) < w / 2) & (np.abs(yy - cy) < l / 2)
            z[mask] = rng.choice([-1.0, 1.0]) * rng.uniform(hmax / 2, hmax)
        z[cheb <= half_plat] = 0.0
    elif kind == "random_uniform":
        amp = c.rough_amplitude * (0.5 + 0.5 * d)
        z = rng.uniform(-amp, amp, size=(n, n))
        z[cheb <= half_plat] = 0.0
    elif kind == "flat":
        pass
    else:
        raise ValueError(f"unknown terrain type {kind!r}; known: {TERRAIN_TYPES + ('flat',)}")
    return z


def generate_terrain(config: TerrainConfig | None = None) -> Terrain:
    """Seeded terrain: ``num_levels`` rows of difficulty 0..1 along x, one column per type along y."""
    c = config or TerrainConfig()
    h = c.horizontal_scale
    n = int(round(c.tile_size / h))
    b = int(round(c.border / h))
    nx, ny = 2 * b + c.num_levels * n + 1, 2 * b + len(c.types) * n + 1
    heights = np.zeros((ny, nx))
    rng = np.random.default_rng(c.seed)
    for level in range(c.num_levels):
        d = level / max(c.num_levels - 1, 1)
        for t, kind in enumerate(c.types):
            x0, y0 = b + level * n, b + t * n
            heights[y0 : y0 + n + 1, x0 : x0 + n + 1] = _tile(kind, d, n + 1, c, rng)
    if c.vertical_scale > 0:
        heights = np.round(heights / c.vertical_scale) * c.vertical_scale
    return Terrain(c, heights)
