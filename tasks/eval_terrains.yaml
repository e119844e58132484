# Terrains any checkpoint can be evaluated on (scripts/evaluate.py terrain=<name>). The rough maps
# share one seed, different from the training map's, so evaluation is on ground never trained on.
flat:
  name: flat
rough_005:
  name: diamond_square
  params: {max_height: 0.05, roughness: 0.5, size: 20.0, resolution: 257, tiles_x: 3, tiles_y: 3}
  seed: 1001
rough_010:
  name: diamond_square
  params: {max_height: 0.10, roughness: 0.5, size: 20.0, resolution: 257, tiles_x: 3, tiles_y: 3}
  seed: 1001
rough_015:
  name: diamond_square
  params: {max_height: 0.15, roughness: 0.5, size: 20.0, resolution: 257, tiles_x: 3, tiles_y: 3}
  seed: 1001
# Uneven at the robot's scale (its feet stand about 0.2 m apart; the maps above vary little within that): finer cells and
# more small-scale relief. Slopes and relief per map: docs/TERRAINS.md (python scripts/terrain_stats.py).
bumpy_2cm:
  name: diamond_square
  params: {max_height: 0.06, roughness: 0.9, size: 20.0, resolution: 1025, tiles_x: 3, tiles_y: 3}
  seed: 1001
bumpy_4cm:
  name: diamond_square
  params: {max_height: 0.12, roughness: 0.85, size: 20.0, resolution: 513, tiles_x: 3, tiles_y: 3}
  seed: 1001
# Steps: square blocks 0.3 m wide of random height up to 4 cm, on a 2 cm grid (a block's edge a ramp over 2 cm).
steps_4cm:
  name: steps
  params: {max_height: 0.04, step_size: 0.3, size: 20.0, grid: 0.02, tiles_x: 3, tiles_y: 3}
  seed: 1001
# A plane rising along +x by 10 degrees: the robot walks uphill.
slope_10deg:
  name: slope
  params: {angle: 10.0, size: 20.0, resolution: 201, tiles_x: 3, tiles_y: 3}
  seed: 1001
