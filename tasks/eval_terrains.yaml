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
