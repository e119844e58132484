task: hexapod_flat
arch: centralized
graph: local
mode: ippo
seed: 0
device: cuda
num_envs: 4096
max_iterations: null
total_env_steps: 5120000
run_name: centralized
log_root: /tmp/hx/fast_graph_4096
save_interval: 1000
resume: null
env:
  urdf: /work/main/robots/phantomx/phantomx.urdf
  action_mode: torque
  action_clip: 1.0
  torque_limit: 2.8
  position_scale: 0.5
  position_kp: 6.0
  position_kd: 0.05
  armature: 0.003
  physics_dt: 0.005
  decimation: 8
  episode_length: 1024
  segment_frame: body
  init_joint_noise: 0.0
  terminate_on_self_collision: true
  terminate_on_body_contact: true
  terminate_on_flip: true
  zero_reward_on_collision: true
  max_tilt: 1.2
  max_lin_speed: 10.0
  max_ang_speed: 50.0
  contact_margin: 0.005
  rewards:
    forward_velocity: 1.0
  terrain:
    name: flat
    params: {}
    seed: 0
  solver:
    iterations: 10
    ls_iterations: 10
    integrator: implicitfast
    cone: pyramidal
    deterministic: false
    nconmax: null
    njmax: null
    use_cuda_graph: true
policy:
  hidden_dims:
  - 64
  - 64
  activation: tanh
  init_std: 0.5
  obs_normalization: false
  leg_matmul: auto
  matmul_precision: highest
ppo:
  num_steps_per_env: 32
  num_learning_epochs: 5
  num_mini_batches: 16
  clip_param: 0.2
  gamma: 0.99
  lam: 0.95
  value_loss_coef: 0.5
  entropy_coef: 0.0
  learning_rate: 0.001
  max_grad_norm: 0.5
  schedule: adaptive
  desired_kl: 0.01
  vmapped_update: false
  cuda_graph_update: true
