# hexapod_flat for one GPU, in a hurry: the paper's budget of 5.12 M env steps per controller in 40 iterations of
# 4096 envs x 32 steps, 16 minibatches of 8192 samples (about the gradient steps of 157 iterations of 1024 envs x 4
# minibatches), 4 PPO epochs, the update captured as one CUDA graph. Session 36, one NVIDIA H200: decentralized
# 19.0 s after the first iteration, return 489.7 on flat (docs/PERFORMANCE.md). Meant for device=cuda; on the CPU
# the update runs eagerly and 4096 envs are slow.
task: hexapod_flat_fast
num_envs: 4096
env:
  terrain:
    name: flat
ppo:
  num_mini_batches: 16
  num_learning_epochs: 4
  cuda_graph_update: true
