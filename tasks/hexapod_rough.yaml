# Walk forward on the paper's uneven ground: a 20 m x 20 m diamond-square height map, up to 0.10 m, mirrored into
# 3 x 3 tiles (60 m x 60 m, robots start on the middle row) so that an episode is not cut short at the map's edge,
# as on the evaluation maps (tasks/eval_terrains.yaml).
task: hexapod_rough
env:
  terrain:
    name: diamond_square
    params: {max_height: 0.10, roughness: 0.5, size: 20.0, resolution: 257, tiles_x: 3, tiles_y: 3}
    seed: 1
