# Walk forward on flat ground (the paper's main condition). Torque control at 25 Hz, the paper's
# observation with segment positions in the body frame, PPO batched over many envs.
task: hexapod_flat
env:
  terrain:
    name: flat
