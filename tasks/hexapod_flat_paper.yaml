# The original study's set-up on flat ground (REFERENCE.md, "The original set-up, point by point"); every key below
# is one of its points. Departures, each a setting of its own: 64 envs x 16 steps per update instead of one env x
# 1024 steps (the same 1024 samples; collected twice as fast as 16 x 64, which the fragment-length check
# compares: num_envs=16 ppo.num_steps_per_env=64), MuJoCo Warp at 5 ms instead of Gazebo-Bullet at 1 ms (faithful:
# env.physics_dt=0.001 env.decimation=40 env.armature=0), armature 0.01 kg m^2 (the reference robot is unstable at 5 ms
# with less), elliptic friction cones (pyramidal ones let the robot sink into ground of friction 10).
task: hexapod_flat_paper
num_envs: 64
max_iterations: 5000  # PPO updates of 1024 samples
save_interval: 250
env:
  urdf: robots/phantomx/phantomx_reference.urdf  # 8.78 kg, the original's joint ranges, no damping
  armature: 0.01
  terminate_on_self_collision: true  # the only termination besides the step limit
  terminate_on_body_contact: false
  terminate_on_flip: false
  zero_reward_on_collision: true
  reset_mode: drop  # spawn at z = 1 m, all joints 0, zero torques until the robot rests
  drop_height: 1.0
  spawn_point: [-8.5, 0.0]  # 1.5 m inside the height map's -x edge
  off_terrain: no_progress  # the map has nothing beyond its edge
  terrain:
    name: flat
    friction: 10.0  # Gazebo-Bullet's effective friction on the ground plane (inferred)
  solver:
    cone: elliptic
    jacobian: sparse  # how MuJoCo Warp stores the constraint Jacobian, not what it computes: the evaluation of the
    # paper study's flat controllers moved the compared difference by +1.6 (-1.3 to +4.7) on flat and -1.2 (-4.2 to
    # +2.0) on the 0.10 m map against dense (docs/PERFORMANCE.md); the simulation 1.3-1.8x faster on an H100
policy:
  init_std: 0.357143  # 1 N·m per torque (log-std 0), in actions of 2.8 N·m
ppo:
  num_steps_per_env: 16
  num_mini_batches: 32  # of 32 samples
  num_learning_epochs: 10
  learning_rate: 1.0e-4
  schedule: fixed
  adam_eps: 1.0e-5
  normalize_advantage_per_mini_batch: true  # baselines ppo2 normalises each minibatch's advantages
  clip_param: 0.2
  entropy_coef: 0.0
  value_loss_coef: 0.5
  max_grad_norm: 0.5
  gamma: 0.99
  lam: 0.95
