# Walk forward on the paper's uneven ground: a 20 m x 20 m diamond-square height map, up to 0.10 m.
task: hexapod_rough
env:
  terrain:
    name: diamond_square
    params: {max_height: 0.10, roughness: 0.5, size: 20.0, resolution: 257}
    seed: 1
