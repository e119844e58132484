# The paper's settings as far as they carry over: one environment, 1024 steps per PPO update,
# 32 minibatches, 10 epochs, constant learning rate 1e-4, entropy 0, segment positions in the world
# frame (the reference's odometry). Slow by design; hexapod_flat is the batched equivalent.
task: hexapod_flat_paper
num_envs: 1
env:
  segment_frame: world
  terrain:
    name: flat
ppo:
  num_steps_per_env: 1024
  num_mini_batches: 32
  num_learning_epochs: 10
  learning_rate: 1.0e-4
  schedule: fixed
  entropy_coef: 0.0
  value_loss_coef: 0.5
  max_grad_norm: 0.5
save_interval: 100
