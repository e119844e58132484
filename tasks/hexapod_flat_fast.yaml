# hexapod_flat for one GPU, in a hurry: the paper's budget of 5.12 M env steps per controller in 40 iterations of
# 4096 envs x 32 steps, 16 minibatches of 8192 samples, 4 PPO epochs (40 x 4 x 16 = 2560 gradient steps, against
# 157 x 5 x 4 = 3140 for hexapod_flat's 1024-env runs), the update captured as one CUDA graph. On one
# NVIDIA H200: decentralized 19.0 s after the first iteration, return 489.7 on flat (docs/PERFORMANCE.md). Meant
# for device=cuda; on the CPU the update runs eagerly and 4096 envs are slow.
task: hexapod_flat_fast
num_envs: 4096
env:
  terrain:
    name: flat
ppo:
  num_mini_batches: 16
  num_learning_epochs: 4
  cuda_graph_update: true
