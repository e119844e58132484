# hexapod_flat_paper on the original's uneven ground: one 20 m x 20 m diamond-square map up to 0.10 m, untiled, with
# nothing beyond its edge (a robot that walks off falls onto a catch plane and earns nothing more), friction 1.
extends: hexapod_flat_paper
task: hexapod_rough_paper
env:
  terrain:
    name: diamond_square
    params: {max_height: 0.10, roughness: 0.5, size: 20.0, resolution: 257, tiles_x: 1, tiles_y: 1}
    seed: 1
    friction: 1.0  # Gazebo-Bullet's effective friction on the height map (inferred)
