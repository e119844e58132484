task: hexapod_flat_paper
algorithm: ppo
arch: decentralized
graph: local
mode: ippo
seed: 4
device: cuda
num_envs: 256
max_iterations: 5000
total_env_steps: 5120000
run_name: decentralized_s4
log_root: logs
save_interval: 100
resume: null
plugins: []
env:
  urdf: robots/phantomx/phantomx_reference.urdf
  action_mode: torque
  action_clip: 1.0
  torque_limit: 2.8
  position_scale: 0.5
  position_kp: 6.0
  position_kd: 0.05
  armature: 0.01
  physics_dt: 0.005
  decimation: 8
  episode_length: 1024
  segment_frame: body
  init_joint_noise: 0.0
  reset_mode: drop
  drop_height: 1.0
  settle_time: 2.0
  spawn_point:
  - -8.5
  - 0.0
  off_terrain: no_progress
  terminate_on_self_collision: true
  terminate_on_body_contact: false
  terminate_on_flip: false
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
    friction: 10.0
    module: null
  solver:
    solver: newton
    iterations: 10
    ls_iterations: 10
    jacobian: sparse
    integrator: implicitfast
    cone: elliptic
    deterministic: false
    nconmax: null
    njmax: null
    use_cuda_graph: true
    contacts: auto
    sorted_contacts: false
    contact_gap: 0.005
    reduce_contacts: true
    height_field_colliders: all
    leg_contacts: closed_form
    box_contacts: closed_form
  perturb:
    failed_leg: -1
    failed_leg_after: 0.0
    failed_leg_mode: limp
    leg_torque_scale:
    - 1.0
    - 1.0
    - 1.0
    - 1.0
    - 1.0
    - 1.0
    action_delay: 0
    push_impulse: 0.0
    push_interval: 2.0
    body_mass_scale:
    - 1.0
    - 1.0
    friction: []
    friction_redraw: env
    obs_noise: {}
policy:
  hidden_dims:
  - 64
  - 64
  activation: tanh
  init_std: 0.357143
  obs_normalization: false
  leg_matmul: auto
  matmul_precision: highest
ppo:
  num_steps_per_env: 4
  num_learning_epochs: 10
  num_mini_batches: 32
  clip_param: 0.2
  gamma: 0.99
  lam: 0.95
  value_loss_coef: 0.5
  entropy_coef: 0.0
  learning_rate: 0.0001
  max_grad_norm: 0.5
  schedule: fixed
  desired_kl: 0.01
  adam_eps: 1.0e-05
  normalize_advantage_per_mini_batch: true
  vmapped_update: false
  cuda_graph_update: true
  compile_update: true
  cuda_graph_rollout: false
shac:
  horizon: 32
  gamma: 0.99
  lam: 0.95
  actor_learning_rate: 0.002
  critic_learning_rate: 0.002
  schedule: linear
  adam_betas:
  - 0.7
  - 0.95
  max_grad_norm: 1.0
  critic_iterations: 16
  critic_mini_batches: 4
  target_critic_alpha: 0.2
  fall_height: 0.03
  substep: 0.00025
  keep_substep_states: true
  memory_fraction: 0.8
