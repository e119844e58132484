"""The simulation: the hexapod env on Newton, its Warp kernels (observations, rewards, terminations), terrains and
the legs' contacts with height maps. Imports only the package's core (config, robot, layout, errors)."""
