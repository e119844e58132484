"""Terrains: a registry of generators, each a function from parameters (+ seed) to a :class:`Terrain`.

A new terrain is one function decorated with :func:`register_terrain`; tasks name it in their config (``terrain.name``,
``terrain.params``, and ``terrain.module``: the module or ``.py`` file that registers a terrain of your own, imported
before the terrain is built, so training, play and evaluation all find it; ``plugins=`` does the same for any script).
All robots share one terrain: every robot lives in its own simulated world, so robots spawned at the same place never
touch each other.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hexnewton.errors import ConfigError
from hexnewton.plugins import import_plugin


@dataclass(frozen=True)
class Terrain:
    """A ground plane (``heights is None``) or a height field centred on the world origin.

    Attributes:
        heights: elevation [m] of the grid points, shape (rows along y, columns along x), or None.
        size_x, size_y: extent of the height field [m] (ignored for a plane).
        spawn_box: (x_min, x_max, y_min, y_max) [m] where robots are spawned, facing +x.
    """

    heights: np.ndarray | None
    size_x: float = 0.0
    size_y: float = 0.0
    spawn_box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    @property
    def is_plane(self) -> bool:
        return self.heights is None

    @property
    def cell_size(self) -> float:
        """Largest grid spacing [m] (0 for a plane)."""
        if self.heights is None:
            return 0.0
        rows, cols = self.heights.shape
        return max(self.size_x / (cols - 1), self.size_y / (rows - 1))

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Terrain height [m] under points at ``x``, ``y`` [m], by the bilinear rule the kernels use
        (``kernels.terrain_height``); 0 on a plane, the edge's height beyond the map."""
        if self.heights is None:
            return np.zeros_like(np.asarray(x, dtype=np.float64))
        rows, cols = self.heights.shape
        u = np.clip((np.asarray(x) / self.size_x + 0.5) * (cols - 1), 0, cols - 1)
        v = np.clip((np.asarray(y) / self.size_y + 0.5) * (rows - 1), 0, rows - 1)
        c0 = np.minimum(np.floor(u).astype(int), cols - 2)
        r0 = np.minimum(np.floor(v).astype(int), rows - 2)
        fu, fv = u - c0, v - r0
        h = self.heights
        return (1 - fv) * ((1 - fu) * h[r0, c0] + fu * h[r0, c0 + 1]) + fv * (
            (1 - fu) * h[r0 + 1, c0] + fu * h[r0 + 1, c0 + 1]
        )


def surface_statistics(terrain: Terrain, window: float = 0.4) -> dict[str, float]:
    """How uneven a terrain is at a robot's scale: the grid spacing [m], the median and 90th percentile of the slope
    [deg] over the grid points, and the median relief [m] (highest minus lowest point) within square windows of side
    ``window`` [m] (about the PhantomX's footprint). A plane is all zeros."""
    from scipy import ndimage

    if terrain.heights is None:
        return {"cell_m": 0.0, "median_slope_deg": 0.0, "p90_slope_deg": 0.0, "median_relief_m": 0.0}
    h = terrain.heights.astype(np.float64)
    cell = terrain.cell_size
    gy, gx = np.gradient(h, cell)
    slope = np.degrees(np.arctan(np.hypot(gx, gy)))
    size = int(round(window / cell)) + 1
    relief = ndimage.maximum_filter(h, size=size) - ndimage.minimum_filter(h, size=size)
    return {
        "cell_m": cell,
        "median_slope_deg": float(np.median(slope)),
        "p90_slope_deg": float(np.percentile(slope, 90)),
        "median_relief_m": float(np.median(relief)),
    }


TerrainFn = Callable[..., Terrain]
_REGISTRY: dict[str, TerrainFn] = {}


def register_terrain(name: str) -> Callable[[TerrainFn], TerrainFn]:
    """Register ``fn(seed, **params) -> Terrain`` under ``name``."""

    def decorate(fn: TerrainFn) -> TerrainFn:
        _REGISTRY[name] = fn
        return fn

    return decorate


def terrain_names() -> list[str]:
    return sorted(_REGISTRY)


def import_terrain_module(module: str | None) -> None:
    """Import ``module``, which registers terrains of its own: a dotted module name on the Python path, or the path of
    a ``.py`` file (relative to the working directory), as ``plugins=`` imports it. None: nothing to import."""
    if module:
        import_plugin(module, option="env.terrain.module")


def make_terrain(name: str, params: dict | None = None, seed: int = 0, module: str | None = None) -> Terrain:
    """Build the registered terrain ``name`` (after importing ``module``, see :func:`import_terrain_module`);
    parameters are checked against the generator's signature."""
    import_terrain_module(module)
    if name not in _REGISTRY:
        hint = "" if module else " (a terrain of your own: plugins=<module, .py file or folder that registers it>)"
        raise ConfigError(f"unknown terrain '{name}'; registered terrains: {terrain_names()}{hint}")
    fn = _REGISTRY[name]
    params = dict(params or {})
    accepted = [p for p in inspect.signature(fn).parameters if p != "seed"]
    unknown = [key for key in params if key not in accepted]
    if unknown:
        raise ConfigError(f"terrain '{name}' has no parameters {unknown}; accepted: {accepted}")
    terrain = fn(seed=seed, **params)
    if terrain.heights is not None:
        validate_heights(terrain, name)
    return terrain


def validate_heights(terrain: Terrain, name: str) -> None:
    heights = terrain.heights
    if heights.ndim != 2 or min(heights.shape) < 2:
        raise ConfigError(f"terrain '{name}': heights must be a 2-d grid of at least 2 x 2, got shape {heights.shape}")
    if not np.all(np.isfinite(heights)):
        bad = int(np.size(heights) - np.count_nonzero(np.isfinite(heights)))
        raise ConfigError(
            f"terrain '{name}': height field contains {bad} non-finite values (NaN/inf); heights must be finite [m]"
        )
    if terrain.size_x <= 0 or terrain.size_y <= 0:
        raise ConfigError(f"terrain '{name}': size must be positive [m], got {terrain.size_x} x {terrain.size_y}")
    x0, x1, y0, y1 = terrain.spawn_box
    if not (
        -terrain.size_x / 2 <= x0 <= x1 <= terrain.size_x / 2 and -terrain.size_y / 2 <= y0 <= y1 <= terrain.size_y / 2
    ):
        raise ConfigError(f"terrain '{name}': spawn box {terrain.spawn_box} does not lie inside the terrain")


def edge_spawn_box(
    size: float, margin: float = 1.0, depth: float = 1.0, width: float | None = None
) -> tuple[float, float, float, float]:
    """Spawn near the -x edge, so the robot has the most terrain ahead of it; across half the width.

    Args:
        size: extent of the terrain along x [m].
        margin, depth: the box starts ``margin`` [m] inside the -x edge and is ``depth`` [m] deep.
        width: extent along y [m]; ``size`` when None (a square terrain).
    """
    half = size / 2
    half_width = (size if width is None else width) / 2
    return (-half + margin, -half + margin + depth, -half_width / 2, half_width / 2)


def mirror_tile_x(heights: np.ndarray, tiles: int) -> np.ndarray:
    """``tiles`` copies of a height grid side by side along x, every second one mirrored.

    Mirroring makes neighbouring copies share their seam column, so the ground stays continuous and every
    patch of it is a patch of the original: the same bumps, only more of them ahead of the robot.
    """
    copies = [heights]
    for k in range(1, tiles):
        copy = heights[:, ::-1] if k % 2 else heights
        copies.append(copy[:, 1:])
    return np.concatenate(copies, axis=1)


def mirror_tile_y(heights: np.ndarray, tiles: int) -> np.ndarray:
    """``tiles`` (odd) copies of a height grid along y with the original in the middle, its neighbours mirrored.

    As :func:`mirror_tile_x`, the ground stays continuous across the seams; the middle copy keeps the original's
    place, so robots spawned on it stand on the same ground as on the untiled map and only go further sideways.
    """
    side = (tiles - 1) // 2
    mirrored = heights[::-1]
    above = [(mirrored if k % 2 else heights)[1:] for k in range(1, side + 1)]
    below = [(mirrored if k % 2 else heights)[:-1] for k in range(1, side + 1)]
    return np.concatenate(below[::-1] + [heights] + above, axis=0)


@register_terrain("flat")
def flat(seed: int = 0) -> Terrain:
    """An infinite ground plane at z = 0; robots spawn at the origin."""
    return Terrain(heights=None)


def diamond_square_heights(levels: int, roughness: float, rng: np.random.Generator) -> np.ndarray:
    """Raw diamond-square elevation on a (2**levels + 1)^2 grid, in arbitrary units.

    ``roughness`` in (0, 1] is the factor by which the random displacement shrinks at each finer level:
    larger values keep more small-scale bumps.
    """
    n = 2**levels + 1
    h = np.zeros((n, n))
    h[0, 0], h[0, -1], h[-1, 0], h[-1, -1] = rng.uniform(-1, 1, 4)
    step, scale = n - 1, 1.0
    while step > 1:
        half = step // 2
        # diamond step: centre of each square = mean of its corners + noise
        corners = (
            h[0:-1:step, 0:-1:step] + h[0:-1:step, step::step] + h[step::step, 0:-1:step] + h[step::step, step::step]
        )
        h[half::step, half::step] = corners / 4 + rng.uniform(-scale, scale, corners.shape)
        # square step: edge midpoints = mean of their (up to four) neighbours + noise
        for row_start, col_start in ((0, half), (half, 0)):
            rows = np.arange(row_start, n, step)
            cols = np.arange(col_start, n, step)
            r, c = np.meshgrid(rows, cols, indexing="ij")
            total = np.zeros(r.shape)
            count = np.zeros(r.shape)
            for dr, dc in ((-half, 0), (half, 0), (0, -half), (0, half)):
                rr, cc = r + dr, c + dc
                ok = (rr >= 0) & (rr < n) & (cc >= 0) & (cc < n)
                total[ok] += h[rr[ok], cc[ok]]
                count[ok] += 1
            h[r, c] = total / count + rng.uniform(-scale, scale, r.shape)
        step, scale = half, scale * roughness
    return h


def check_layout(name: str, size: float, tiles_x, tiles_y) -> None:
    """A map's side [m] and its copies along x and y (as :func:`diamond_square` takes them)."""
    if not size > 0:
        raise ConfigError(f"terrain '{name}': size must be > 0 [m], got {size}")
    if not (isinstance(tiles_x, int) and tiles_x >= 1):
        raise ConfigError(f"terrain '{name}': tiles_x must be a whole number >= 1, got {tiles_x!r}")
    if not (isinstance(tiles_y, int) and tiles_y >= 1 and tiles_y % 2 == 1):
        raise ConfigError(f"terrain '{name}': tiles_y must be an odd whole number >= 1, got {tiles_y!r}")


def tiled_map(heights: np.ndarray, size: float, tiles_x: int, tiles_y: int) -> Terrain:
    """One square map's heights [m] (``size`` [m] a side) in mirrored copies along x and y, robots spawned near its
    -x edge across the middle copy's half width."""
    heights = mirror_tile_y(mirror_tile_x(heights, tiles_x), tiles_y)
    length = tiles_x * size
    return Terrain(
        heights=heights.astype(np.float32),
        size_x=length,
        size_y=tiles_y * size,
        spawn_box=edge_spawn_box(length, width=size),
    )


@register_terrain("diamond_square")
def diamond_square(
    seed: int = 0,
    max_height: float = 0.10,
    roughness: float = 0.5,
    size: float = 20.0,
    resolution: int = 257,
    tiles_x: int = 1,
    tiles_y: int = 1,
) -> Terrain:
    """Uneven ground from the diamond-square algorithm, as in the paper (20 m x 20 m, up to 0.10 m).

    Args:
        max_height: highest point [m]; heights span [0, max_height].
        roughness: in (0, 1]; larger is bumpier at small scales.
        size: side of the square map [m].
        resolution: grid points per side; ``resolution - 1`` must be a power of two.
        tiles_x: copies of the map along +x (:func:`mirror_tile_x`), so the ground ahead is ``tiles_x * size``
            long [m] with the same bumps. A robot walking 0.6 m/s covers about 24 m in a 1024-step episode, more
            than the 19 m ahead of it on one 20 m map: the evaluation terrains and ``hexapod_rough`` use 3 copies,
            so an episode ends by its step limit or a fall, not by reaching the far edge.
        tiles_y: copies along y, an odd number with the original in the middle (:func:`mirror_tile_y`); robots
            spawn across the middle copy's half width either way. A controller whose heading drifts can leave a 20 m
            map sideways within an episode (5-15 m from a spawn point to a side edge): the evaluation terrains and
            ``hexapod_rough`` use 3 copies, so the ground is 60 m wide (25-35 m to a side edge).
    """
    if not max_height > 0:
        raise ConfigError(f"terrain 'diamond_square': max_height must be > 0 [m], got {max_height}")
    if not 0 < roughness <= 1:
        raise ConfigError(f"terrain 'diamond_square': roughness must be in (0, 1], got {roughness}")
    check_layout("diamond_square", size, tiles_x, tiles_y)
    levels = int(round(np.log2(max(resolution - 1, 1))))
    if resolution < 3 or 2**levels + 1 != resolution:
        accepted = [2**k + 1 for k in range(2, 12)]
        raise ConfigError(
            f"terrain 'diamond_square': resolution must be 2**k + 1 grid points, got {resolution}; accepted: {accepted}"
        )
    raw = diamond_square_heights(levels, roughness, np.random.default_rng(seed))
    return tiled_map((raw - raw.min()) / (raw.max() - raw.min()) * max_height, size, tiles_x, tiles_y)


@register_terrain("steps")
def steps(
    seed: int = 0,
    max_height: float = 0.04,
    step_size: float = 0.3,
    size: float = 20.0,
    grid: float = 0.02,
    tiles_x: int = 1,
    tiles_y: int = 1,
) -> Terrain:
    """Square blocks of random height: ground of steps, uneven at the robot's scale.

    Args:
        max_height: highest block [m]; each block's height is uniform in [0, max_height].
        step_size: side of a block [m] (the robot's feet stand about 0.2 m apart).
        size: side of the square map [m].
        grid: spacing of the height field's points [m]; a block's edge is a ramp over one spacing.
        tiles_x, tiles_y: mirrored copies along x and y, as in :func:`diamond_square`.
    """
    check_layout("steps", size, tiles_x, tiles_y)
    if not max_height > 0 or not 0 < grid < step_size:
        raise ConfigError(
            f"terrain 'steps': max_height must be > 0 [m] and 0 < grid < step_size [m], got {max_height}, {grid}, "
            f"{step_size}"
        )
    points = int(round(size / grid)) + 1
    blocks = int(np.ceil(size / step_size))
    block_heights = np.random.default_rng(seed).uniform(0.0, max_height, (blocks, blocks))
    index = np.minimum((np.arange(points) * (size / (points - 1)) / step_size).astype(int), blocks - 1)
    return tiled_map(block_heights[np.ix_(index, index)], size, tiles_x, tiles_y)


@register_terrain("slope")
def slope(
    seed: int = 0, angle: float = 10.0, size: float = 20.0, resolution: int = 201, tiles_x: int = 1, tiles_y: int = 1
) -> Terrain:
    """A plane rising along +x (the robot walks uphill) by ``angle`` [deg]; ``angle < 0`` descends.

    Args:
        size: side of one map [m]; ``tiles_x`` maps long along x (the slope goes on, not mirrored) and ``tiles_y``
            wide, as :func:`diamond_square`'s copies lay them out.
        resolution: grid points along a map's side (the surface is a plane: its spacing only has to stay below the
            environment's largest cell).
    """
    check_layout("slope", size, tiles_x, tiles_y)
    if not -30.0 <= angle <= 30.0:
        raise ConfigError(f"terrain 'slope': angle must be within [-30, 30] degrees, got {angle}")
    if resolution < 3:
        raise ConfigError(f"terrain 'slope': resolution must be >= 3 grid points, got {resolution}")
    length, width = tiles_x * size, tiles_y * size
    cols = tiles_x * (resolution - 1) + 1
    rows = tiles_y * (resolution - 1) + 1
    x = np.linspace(0.0, length, cols)
    heights = np.tile(x * np.tan(np.radians(angle)), (rows, 1))
    heights -= heights.min()
    return Terrain(
        heights=heights.astype(np.float32), size_x=length, size_y=width, spawn_box=edge_spawn_box(length, width=size)
    )
