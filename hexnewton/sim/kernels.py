"""Warp kernels of the hexapod environment, batched over all envs (one thread per env).

Orchestration lives in :mod:`hexnewton.sim.env`; this module holds only device code. Units: metres,
seconds, radians, newton-metres. Body poses are Newton transforms (position, quaternion xyzw),
body twists are (linear velocity of the COM, angular velocity), both in the world frame.
"""

from __future__ import annotations

import warp as wp

# Action modes (EnvCfg.action_mode)
ACTION_TORQUE = wp.constant(0)
ACTION_POSITION = wp.constant(1)

REWARD_TERMS: tuple[str, ...] = (
    "forward_velocity",  # body COM velocity along world x [m/s] (the paper's reward)
    "lateral_velocity",  # -|v_y| [m/s]
    "action_rate",  # -sum of squared action changes
    "torque",  # -sum of squared normalised joint torques (torque mode)
    "upright",  # z of the body's up axis minus 1 (0 when level)
    "alive",  # 1 per step
)
"""Named reward terms, in the order of the ``terms`` vector ``evaluate_step_kernel`` computes (a new term: its name
here and its value there); a task weights them with ``env.rewards: {name: weight}``."""
NUM_REWARD_TERMS = len(REWARD_TERMS)

# Bits of an env's fall record (``fell``): the body touched the ground after it was clear of it, the body tilted past
# a flip; either is recorded whether or not it ends the episode
FALL_TOUCHED = wp.constant(1)
FALL_FLIPPED = wp.constant(2)

# Columns of the per-group episode statistics buffer, named by STAT_NAMES
STAT_EPISODES = wp.constant(0)
STAT_RETURN = wp.constant(1)
STAT_LENGTH = wp.constant(2)
STAT_DISTANCE = wp.constant(3)
STAT_SELF_COLLISION = wp.constant(4)
STAT_BODY_CONTACT = wp.constant(5)
STAT_FLIP = wp.constant(6)
STAT_TIME_OUT = wp.constant(7)
STAT_GUARD = wp.constant(8)
STAT_OFF_TERRAIN = wp.constant(9)
STAT_TERMS = wp.constant(10)  # first of NUM_REWARD_TERMS columns, one per reward term
STAT_NAMES: tuple[str, ...] = (
    "episodes",
    "return",
    "length",
    "distance",
    "self_collision",
    "body_contact",
    "flip",
    "time_out",
    "guard",
    "off_terrain",
) + tuple(f"term_{name}" for name in REWARD_TERMS)
"""Names of the per-group episode statistics' columns, in the order of the STAT_* constants above."""
NUM_STATS = len(STAT_NAMES)

LEGS = 6
JOINTS = 18


@wp.struct
class TerrainSampler:
    """Height of the ground under a point: a plane at z = 0, or a bilinear height field."""

    heights: wp.array2d[float]  # [m], rows along y, columns along x
    size_x: float  # [m]
    size_y: float  # [m]
    is_plane: int


@wp.struct
class RobotGeometry:
    """Where things are in one world's slice of the Newton arrays, and the robot's collision shapes."""

    bodies_per_world: int
    coords_per_world: int
    dofs_per_world: int
    segment_body: wp.array2d[int]  # [leg, segment] -> body index within a world
    joint_coord: wp.array[int]  # [joint] -> joint_q index within a world (action order)
    joint_dof: wp.array[int]  # [joint] -> joint_qd / joint_f index within a world
    command_sign: wp.array[float]  # [joint] +1 or -1 (left coxa mirrored)
    joint_lower: wp.array[float]  # [rad]
    joint_upper: wp.array[float]  # [rad]
    default_q: wp.array[float]  # [rad] pose that reset and position targets start from
    leg_pairs: wp.array2d[int]  # [pair, 2] legs checked against each other for self-collision
    foot_offset: wp.vec3  # foot sphere centre in the tibia link frame [m]
    foot_radius: float  # [m]
    femur_radius: float  # [m]
    tibia_radius: float  # [m]
    body_half_extents: wp.vec3  # [m]


@wp.struct
class Perturbations:
    """Each group of envs' perturbations (``env.perturb``; hexnewton.sim.perturbations builds them from one setting
    per group, so the controllers or perturbation levels that share a simulator can each have their own). Indexed by
    group: env // group_size."""

    group_size: int
    leg_torque_scale: wp.array2d[float]  # [group, leg] torque factor
    failed_leg: wp.array[int]  # [group] the leg that fails, -1: none
    fail_step: wp.array[int]  # [group] the episode's control step from which it has failed
    locked: wp.array[int]  # [group] 1: the failed leg's joints are locked at their angles then, 0: it is limp
    action_delay: wp.array[int]  # [group] control steps
    push_force: wp.array[float]  # [group] [N] on the body over one control step (impulse / control step); 0: none
    push_interval: wp.array[int]  # [group] control steps between an env's pushes
    obs_noise_std: wp.array2d[float]  # [group, actor observation entry] std of the Gaussian noise added
    friction_range: wp.array2d[float]  # [group, 2] [low, high] friction coefficient drawn at every reset
    friction_each_episode: wp.array[int]  # [group] 1: friction drawn anew at every reset (friction_redraw=episode)


@wp.struct
class TerminationConfig:
    max_episode_length: int
    self_collision: int
    body_contact: int
    flip: int
    min_up_z: float  # body z axis' world z below this counts as a flip
    max_lin_speed: float  # [m/s] beyond this the state is treated as non-physical
    max_ang_speed: float  # [rad/s]
    contact_margin: float  # [m]
    zero_reward_on_collision: int
    off_terrain_no_progress: int  # 0: leaving a height map truncates the episode; 1: no reward from then on


@wp.func
def terrain_height(t: TerrainSampler, x: float, y: float) -> float:
    if t.is_plane != 0:
        return 0.0
    rows = t.heights.shape[0]
    cols = t.heights.shape[1]
    u = wp.clamp((x / t.size_x + 0.5) * float(cols - 1), 0.0, float(cols - 1))
    v = wp.clamp((y / t.size_y + 0.5) * float(rows - 1), 0.0, float(rows - 1))
    c0 = wp.min(int(wp.floor(u)), cols - 2)
    r0 = wp.min(int(wp.floor(v)), rows - 2)
    fu = u - float(c0)
    fv = v - float(r0)
    h00 = t.heights[r0, c0]
    h01 = t.heights[r0, c0 + 1]
    h10 = t.heights[r0 + 1, c0]
    h11 = t.heights[r0 + 1, c0 + 1]
    return (1.0 - fv) * ((1.0 - fu) * h00 + fu * h01) + fv * ((1.0 - fu) * h10 + fu * h11)


@wp.func
def on_terrain(t: TerrainSampler, x: float, y: float, margin: float) -> bool:
    if t.is_plane != 0:
        return True
    return wp.abs(x) < 0.5 * t.size_x - margin and wp.abs(y) < 0.5 * t.size_y - margin


@wp.func
def closest_segment_parameters(p1: wp.vec3, q1: wp.vec3, p2: wp.vec3, q2: wp.vec3) -> wp.vec2:
    """Parameters ``(s, t)`` in [0, 1] of the closest points ``p1 + s (q1 - p1)`` and ``p2 + t (q2 - p2)`` of two
    segments (Ericson, Real-Time Collision Detection 5.1.9); a segment of no length is its point."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    s = float(0.0)
    t = float(0.0)
    eps = 1.0e-12
    if a <= eps and e <= eps:
        return wp.vec2(0.0, 0.0)
    if a <= eps:
        t = wp.clamp(f / e, 0.0, 1.0)
    else:
        c = wp.dot(d1, r)
        if e <= eps:
            s = wp.clamp(-c / a, 0.0, 1.0)
        else:
            b = wp.dot(d1, d2)
            denom = a * e - b * b
            if denom > eps:
                s = wp.clamp((b * f - c * e) / denom, 0.0, 1.0)
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = wp.clamp(-c / a, 0.0, 1.0)
            elif t > 1.0:
                t = 1.0
                s = wp.clamp((b - c) / a, 0.0, 1.0)
    return wp.vec2(s, t)


@wp.func
def segment_distance(p1: wp.vec3, q1: wp.vec3, p2: wp.vec3, q2: wp.vec3) -> float:
    """Closest distance [m] between segments p1-q1 and p2-q2."""
    st = closest_segment_parameters(p1, q1, p2, q2)
    return wp.length((p1 + (q1 - p1) * st[0]) - (p2 + (q2 - p2) * st[1]))


@wp.func
def inside_box(p: wp.vec3, half: wp.vec3, inflate: float) -> bool:
    return wp.abs(p[0]) < half[0] + inflate and wp.abs(p[1]) < half[1] + inflate and wp.abs(p[2]) < half[2] + inflate


@wp.func
def foot_position(body_q: wp.array[wp.transform], geo: RobotGeometry, base: int, leg: int) -> wp.vec3:
    return wp.transform_point(body_q[base + geo.segment_body[leg, 2]], geo.foot_offset)


@wp.func
def leg_points(body_q: wp.array[wp.transform], geo: RobotGeometry, base: int, leg: int):
    """Femur joint, tibia joint and foot centre of a leg [m, world]."""
    femur = wp.transform_get_translation(body_q[base + geo.segment_body[leg, 1]])
    tibia = wp.transform_get_translation(body_q[base + geo.segment_body[leg, 2]])
    return femur, tibia, foot_position(body_q, geo, base, leg)


@wp.func
def self_collision(body_q: wp.array[wp.transform], geo: RobotGeometry, base: int) -> bool:
    """True if two legs' capsules overlap, or a tibia/foot is inside the body box."""
    root = body_q[base]
    for p in range(geo.leg_pairs.shape[0]):
        fa, ta, ca = leg_points(body_q, geo, base, geo.leg_pairs[p, 0])
        fb, tb, cb = leg_points(body_q, geo, base, geo.leg_pairs[p, 1])
        rf = geo.femur_radius
        rt = wp.max(geo.tibia_radius, geo.foot_radius)
        if segment_distance(fa, ta, fb, tb) < rf + rf:
            return True
        if segment_distance(fa, ta, tb, cb) < rf + rt:
            return True
        if segment_distance(ta, ca, fb, tb) < rt + rf:
            return True
        if segment_distance(ta, ca, tb, cb) < rt + rt:
            return True
    for leg in range(LEGS):
        femur, tibia, foot = leg_points(body_q, geo, base, leg)
        foot_b = wp.transform_point(wp.transform_inverse(root), foot)
        mid_b = wp.transform_point(wp.transform_inverse(root), 0.5 * (tibia + foot))
        if inside_box(foot_b, geo.body_half_extents, geo.foot_radius) or inside_box(
            mid_b, geo.body_half_extents, geo.tibia_radius
        ):
            return True
    return False


@wp.func
def body_touches_ground(root: wp.transform, geo: RobotGeometry, terrain: TerrainSampler, margin: float) -> bool:
    """True if any of 3 x 3 points on the body box's underside is at or below the terrain."""
    h = geo.body_half_extents
    for i in range(3):
        for j in range(3):
            local = wp.vec3(h[0] * float(i - 1), h[1] * float(j - 1), -h[2])
            p = wp.transform_point(root, local)
            if p[2] < terrain_height(terrain, p[0], p[1]) + margin:
                return True
    return False


@wp.func
def is_finite_transform(x: wp.transform) -> bool:
    p = wp.transform_get_translation(x)
    q = wp.transform_get_rotation(x)
    return wp.isfinite(p) and wp.isfinite(q)


@wp.func
def commanded_torque(command: float, torque_limit: float) -> float:
    """[N·m] the torque of a signed command (action 1.0: ``torque_limit``), clipped to +/- ``torque_limit``."""
    return wp.clamp(command * torque_limit, -torque_limit, torque_limit)


@wp.kernel
def apply_actions_kernel(
    actions: wp.array2d[float],
    geo: RobotGeometry,
    action_mode: int,
    action_clip: float,
    torque_limit: float,
    position_scale: float,
    last_action: wp.array2d[float],
    left_terrain: wp.array[int],
    episode_length: wp.array[int],
    perturb: Perturbations,
    action_history: wp.array3d[float],
    joint_f: wp.array[float],
    joint_target_q: wp.array[float],
):
    """Clip the policy's actions, remember them, and write joint torques [N·m] or PD targets [rad]. A robot that
    walked past a no-progress map's edge (``left_terrain``) is given action 0 from then on: no torque, or the
    default pose's targets, so that it lies on the catch plane instead of tumbling over it.

    Perturbations (``perturb``, of the env's group; torque mode): the torque commanded is that of the action
    ``action_delay`` steps before (``action_history[env, k]`` holds the action of k + 1 steps before; none in an
    episode's first ``action_delay`` steps), times its leg's ``leg_torque_scale``, and 0 on ``failed_leg`` from the
    episode's step ``fail_step`` on."""
    env = wp.tid()
    step = episode_length[env]
    group = env // perturb.group_size
    action_delay = perturb.action_delay[group]
    for j in range(JOINTS):
        a = wp.clamp(actions[env, j], -action_clip, action_clip)
        if not wp.isfinite(a) or left_terrain[env] != 0:
            a = 0.0
        last_action[env, j] = a
        applied = a
        if action_delay > 0:
            applied = action_history[env, action_delay - 1, j]
            if step < action_delay:
                applied = 0.0
            for k in range(action_delay - 1, 0, -1):
                action_history[env, k, j] = action_history[env, k - 1, j]
            action_history[env, 0, j] = a
        command = geo.command_sign[j] * applied
        if action_mode == ACTION_TORQUE:
            leg = j // 3
            strength = perturb.leg_torque_scale[group, leg]
            if leg == perturb.failed_leg[group] and step >= perturb.fail_step[group]:
                strength = 0.0  # limp, or locked by lock_leg_kernel
            joint_f[env * geo.dofs_per_world + geo.joint_dof[j]] = strength * commanded_torque(command, torque_limit)
        else:
            target = wp.clamp(geo.default_q[j] + position_scale * command, geo.joint_lower[j], geo.joint_upper[j])
            joint_target_q[env * geo.coords_per_world + geo.joint_coord[j]] = target


@wp.kernel
def lock_leg_kernel(
    episode_length: wp.array[int],
    perturb: Perturbations,
    geo: RobotGeometry,
    mjc_joint: wp.array[int],
    free_range: wp.array[wp.vec2],
    joint_q: wp.array[float],
    jnt_range: wp.array2d[wp.vec2],
):
    """``env.perturb.failed_leg_mode=locked``: in the envs of groups with a locked leg, each of its joints (joint j in
    action order: ``geo.joint_coord[j]`` in an env's coordinates, ``mjc_joint[j]`` in MuJoCo's model) gets, at the
    episode's step ``fail_step``, a range collapsed to its angle [rad] then, so that MuJoCo's joint-limit constraint
    holds it there; before that step (and so after every reset) its own range ``free_range[j]``."""
    env, k = wp.tid()
    group = env // perturb.group_size
    leg = perturb.failed_leg[group]
    if perturb.locked[group] == 0 or leg < 0:
        return
    j = 3 * leg + k
    step = episode_length[env]
    fail_step = perturb.fail_step[group]
    if step < fail_step:
        jnt_range[env, mjc_joint[j]] = free_range[j]
    elif step == fail_step:
        q = joint_q[env * geo.coords_per_world + geo.joint_coord[j]]
        jnt_range[env, mjc_joint[j]] = wp.vec2(q, q)


@wp.func
def group_rng_key(env_seed: wp.array[int], env: int, group_size: int) -> int:
    """The seed of an env's perturbation draws: its own seed and its index in its group, so the envs of several
    controllers' groups of one seed draw alike."""
    return env_seed[env] + (env % group_size) * 7919


@wp.kernel
def push_kernel(
    episode_length: wp.array[int],
    env_seed: wp.array[int],
    group_size: int,
    bodies_per_world: int,
    perturb: Perturbations,
    body_f_0: wp.array[wp.spatial_vector],
    body_f_1: wp.array[wp.spatial_vector],
):
    """``env.perturb.push_impulse``: the force [N] on each env's body for this control step (on both state buffers the
    physics steps alternate between): its group's ``push_force`` in a random horizontal direction once every
    ``push_interval`` control steps, at a random phase per env (from its seed and index in its group, so the envs of
    several controllers' groups of one seed are pushed alike), else none."""
    env = wp.tid()
    group = env // perturb.group_size
    interval_steps = perturb.push_interval[group]
    force = perturb.push_force[group]
    key = group_rng_key(env_seed, env, group_size)
    phase = int(wp.randf(wp.rand_init(key, 104729)) * float(interval_steps))
    count = episode_length[env] + phase
    f = wp.spatial_vector(wp.vec3(0.0), wp.vec3(0.0))
    if force > 0.0 and count % interval_steps == interval_steps - 1:
        angle = 2.0 * wp.pi * wp.randf(wp.rand_init(key, 200003 + count // interval_steps))
        f = wp.spatial_vector(wp.vec3(force * wp.cos(angle), force * wp.sin(angle), 0.0), wp.vec3(0.0))
    body_f_0[env * bodies_per_world] = f
    body_f_1[env * bodies_per_world] = f


@wp.kernel
def redraw_friction_kernel(
    done: wp.array[int],
    perturb: Perturbations,
    env_seed: wp.array[int],
    group_size: int,
    reset_count: wp.array[int],
    robot_geoms: wp.array[int],
    geom_friction: wp.array2d[wp.vec3],
):
    """``env.perturb.friction_redraw=episode``: an env that is reset gets a friction coefficient drawn uniformly from
    its group's ``friction_range``, on every one of its robot's MuJoCo geoms (``robot_geoms``; the ground's is 0, and
    MuJoCo takes the larger of two), from its seed, index in its group and count of resets: the envs of several
    controllers' groups of one seed draw alike."""
    env, k = wp.tid()
    group = env // perturb.group_size
    if done[env] == 0 or perturb.friction_each_episode[group] == 0:
        return
    rng = wp.rand_init(group_rng_key(env_seed, env, group_size), 300007 + reset_count[env])
    low = perturb.friction_range[group, 0]
    mu = low + (perturb.friction_range[group, 1] - low) * wp.randf(rng)
    g = robot_geoms[k]
    f = geom_friction[env, g]
    geom_friction[env, g] = wp.vec3(mu, f[1], f[2])


@wp.func
def reward_terms(
    lin: wp.vec3,
    up: wp.vec3,
    last_action: wp.array2d[float],
    previous_action: wp.array2d[float],
    joint_f: wp.array[float],
    geo: RobotGeometry,
    env: int,
    torque_limit: float,
):
    """The unweighted reward terms of REWARD_TERMS for env ``env`` after a control step: ``lin`` the body's COM
    velocity [m/s] and ``up`` its up axis, both in the world frame; the step's and the previous step's actions; the
    commanded joint torques [N·m] (``joint_f``). Differentiable (the differentiable robot's reward calls it too)."""
    action_rate = float(0.0)
    torque = float(0.0)
    for j in range(JOINTS):
        da = last_action[env, j] - previous_action[env, j]
        action_rate += da * da
        tau = joint_f[env * geo.dofs_per_world + geo.joint_dof[j]] / torque_limit
        torque += tau * tau
    return wp.vector(lin[0], -wp.abs(lin[1]), -action_rate, -torque, up[2] - 1.0, 1.0, length=NUM_REWARD_TERMS)


@wp.kernel
def evaluate_step_kernel(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    last_action: wp.array2d[float],
    previous_action: wp.array2d[float],
    joint_f: wp.array[float],
    geo: RobotGeometry,
    terrain: TerrainSampler,
    term_cfg: TerminationConfig,
    reward_weights: wp.array[float],
    torque_limit: float,
    group_size: int,
    episode_length: wp.array[int],
    episode_terms: wp.array2d[float],
    episode_return: wp.array[float],
    spawn_x: wp.array[float],
    left_terrain: wp.array[int],
    fell: wp.array[int],
    body_up: wp.array[int],
    reward: wp.array[float],
    done: wp.array[int],
    time_out: wp.array[int],
    stats: wp.array2d[float],
    final_episode: wp.array2d[float],
    guard_mask: wp.array[wp.bool],
    any_guarded: wp.array[wp.int32],
    any_done: wp.array[wp.int32],
):
    """Reward terms, terminations and episode book-keeping after the physics of one control step.

    ``any_guarded[0]`` and ``any_done[0]`` (zeroed before the launch) become 1 if some env was guarded, or is
    done, in this step.

    ``fell[env]`` records the episode's falls as bits, whether or not they end the episode (the paper's profile ends
    episodes on neither): FALL_FLIPPED once the body tilts past a flip, FALL_TOUCHED once the body touches the ground
    after it was clear of it in the episode (``body_up[env]``: an episode that starts from a drop's rest pose, the
    body lying on the ground, counts a touch only once the robot has stood up).

    ``final_episode[env]`` receives (return, length, distance [m], end reason, fall bits) of the episode that ends;
    end reasons: 1 self-collision, 2 body contact, 3 flip, 4 time-out, 5 guarded reset, 6 off the terrain. Off the
    terrain: with ``off_terrain_no_progress`` 0 the root came within 0.5 m of a height map's edge and the episode
    ends there; with 1 the root went past the edge (``left_terrain[env]`` is set), the robot fell onto the catch plane
    below, no step earns reward from then on, and the episode runs to its step limit (no termination and no speed
    guard from then on; a state that is not finite still ends it). Time-outs and leaving the
    terrain are both truncations: their ``time_out`` flag is set, so training bootstraps them.
    """
    env = wp.tid()
    base = env * geo.bodies_per_world
    root = body_q[base]
    twist = body_qd[base]
    lin = wp.spatial_top(twist)
    ang = wp.spatial_bottom(twist)
    up = wp.quat_rotate(wp.transform_get_rotation(root), wp.vec3(0.0, 0.0, 1.0))

    # --- non-finite / non-physical guard -------------------------------------------------------------
    finite = is_finite_transform(root) and wp.isfinite(lin) and wp.isfinite(ang)
    for k in range(geo.coords_per_world):
        finite = finite and wp.isfinite(joint_q[env * geo.coords_per_world + k])
    for k in range(geo.dofs_per_world):
        finite = finite and wp.isfinite(joint_qd[env * geo.dofs_per_world + k])
    for leg in range(LEGS):
        for s in range(3):
            finite = finite and is_finite_transform(body_q[base + geo.segment_body[leg, s]])
    # a robot past a no-progress map's edge earns nothing more: how it falls onto the catch plane (how fast it
    # tumbles, what it hits) ends nothing; only the step limit or a state that is not finite ends its episode
    pos = wp.transform_get_translation(root)
    if finite and term_cfg.off_terrain_no_progress != 0:
        if not on_terrain(terrain, pos[0], pos[1], 0.0):
            left_terrain[env] = 1
    walked_off = left_terrain[env] != 0
    guard = not finite
    if finite and not walked_off:
        guard = wp.length(lin) > term_cfg.max_lin_speed or wp.length(ang) > term_cfg.max_ang_speed

    # --- terminations ----------------------------------------------------------------------------------
    collided = False
    touched = False
    flipped = False
    timed_out = False
    off_terrain = False
    if not guard:
        if not walked_off:
            collided = term_cfg.self_collision != 0 and self_collision(body_q, geo, base)
            on_ground = body_touches_ground(root, geo, terrain, term_cfg.contact_margin)
            tilted = up[2] < term_cfg.min_up_z
            touched = term_cfg.body_contact != 0 and on_ground
            flipped = term_cfg.flip != 0 and tilted
            if tilted:
                fell[env] = fell[env] | FALL_FLIPPED
            if on_ground and body_up[env] != 0:
                fell[env] = fell[env] | FALL_TOUCHED
            if not on_ground:
                body_up[env] = 1
        timed_out = episode_length[env] + 1 >= term_cfg.max_episode_length
        if term_cfg.off_terrain_no_progress == 0:
            off_terrain = not on_terrain(terrain, pos[0], pos[1], 0.5)

    # --- reward terms (weighted); zero on a guarded step or, optionally, on the step of a collision ----
    r = float(0.0)
    if not guard and not walked_off and not (collided and term_cfg.zero_reward_on_collision != 0):
        terms = reward_terms(lin, up, last_action, previous_action, joint_f, geo, env, torque_limit)
        for k in range(NUM_REWARD_TERMS):
            w = reward_weights[k]
            if w != 0.0:
                episode_terms[env, k] = episode_terms[env, k] + w * terms[k]
                r += w * terms[k]
    reward[env] = r
    episode_return[env] = episode_return[env] + r
    episode_length[env] = episode_length[env] + 1

    is_done = guard or collided or touched or flipped or timed_out or off_terrain
    done[env] = int(is_done)
    time_out[env] = int(timed_out or off_terrain or guard)  # a guarded step is bootstrapped, not punished
    off_terrain = off_terrain or walked_off  # for the record: the episode ended off the terrain
    guard_mask[env] = guard
    if guard:
        any_guarded[0] = 1  # every writer writes the same value
    if is_done:
        any_done[0] = 1
        reason = float(4.0)
        if guard:
            reason = 5.0
        elif collided:
            reason = 1.0
        elif touched:
            reason = 2.0
        elif flipped:
            reason = 3.0
        elif off_terrain and (walked_off or not timed_out):
            reason = 6.0
        distance = float(0.0)
        if not guard:
            distance = wp.transform_get_translation(root)[0] - spawn_x[env]
        final_episode[env, 0] = episode_return[env]
        final_episode[env, 1] = float(episode_length[env])
        final_episode[env, 2] = distance
        final_episode[env, 3] = reason
        final_episode[env, 4] = float(fell[env])
        g = env // group_size
        wp.atomic_add(stats, g, STAT_EPISODES, 1.0)
        wp.atomic_add(stats, g, STAT_RETURN, episode_return[env])
        wp.atomic_add(stats, g, STAT_LENGTH, float(episode_length[env]))
        wp.atomic_add(stats, g, STAT_DISTANCE, distance)
        wp.atomic_add(stats, g, STAT_SELF_COLLISION, float(int(collided)))
        wp.atomic_add(stats, g, STAT_BODY_CONTACT, float(int(touched and not collided)))
        wp.atomic_add(stats, g, STAT_FLIP, float(int(flipped and not (collided or touched))))
        ended_off = off_terrain and not (collided or touched or flipped) and (walked_off or not timed_out)
        timed_out_only = timed_out and not (collided or touched or flipped or ended_off)
        wp.atomic_add(stats, g, STAT_TIME_OUT, float(int(timed_out_only)))
        wp.atomic_add(stats, g, STAT_GUARD, float(int(guard)))
        wp.atomic_add(stats, g, STAT_OFF_TERRAIN, float(int(ended_off)))
        for k in range(NUM_REWARD_TERMS):
            wp.atomic_add(stats, g, STAT_TERMS + k, episode_terms[env, k])


@wp.kernel
def reset_envs_kernel(
    done: wp.array[int],
    geo: RobotGeometry,
    terrain: TerrainSampler,
    spawn_box: wp.vec4,
    base_height: float,
    joint_noise: float,
    restore: int,
    rest_q: wp.array[float],
    rest_qd: wp.array[float],
    env_seed: wp.array[int],
    group_size: int,
    reset_count: wp.array[int],
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    last_action: wp.array2d[float],
    previous_action: wp.array2d[float],
    joint_f: wp.array[float],
    joint_target_q: wp.array[float],
    episode_length: wp.array[int],
    episode_terms: wp.array2d[float],
    episode_return: wp.array[float],
    spawn_x: wp.array[float],
    left_terrain: wp.array[int],
    fell: wp.array[int],
    body_up: wp.array[int],
    world_mask: wp.array[wp.bool],
    articulation_mask: wp.array[wp.bool],
):
    """Start a new episode in every done env.

    ``restore`` 0: the base ``base_height`` [m] above the highest ground under the robot's footprint at a random
    point of the spawn box, level, facing +x, at rest, the joints at the default pose moved by up to ``joint_noise``
    [rad] each. ``restore`` 1: the state in ``rest_q`` / ``rest_qd`` (each env's slice), where the env's robot came
    to rest after a drop (``HexapodEnv`` with ``reset_mode=drop``)."""
    env = wp.tid()
    is_done = done[env] != 0
    world_mask[env] = is_done
    articulation_mask[env] = is_done
    if not is_done:
        return
    # one random stream per (seed, env within its group, reset): a rollout depends neither on which other
    # envs reset nor on where the group sits in a simulator shared by several learners
    rng = wp.rand_init(env_seed[env], (env % group_size) * 65537 + reset_count[env])
    reset_count[env] = reset_count[env] + 1
    qs = env * geo.coords_per_world
    episode_length[env] = 0
    episode_return[env] = 0.0
    left_terrain[env] = 0
    fell[env] = 0
    body_up[env] = 0
    for k in range(episode_terms.shape[1]):
        episode_terms[env, k] = 0.0
    for k in range(geo.dofs_per_world):
        joint_f[env * geo.dofs_per_world + k] = 0.0
    for j in range(JOINTS):
        joint_target_q[qs + geo.joint_coord[j]] = geo.default_q[j]
        last_action[env, j] = 0.0
        previous_action[env, j] = 0.0
    if restore != 0:
        for k in range(geo.coords_per_world):
            joint_q[qs + k] = rest_q[qs + k]
        for k in range(geo.dofs_per_world):
            joint_qd[env * geo.dofs_per_world + k] = rest_qd[env * geo.dofs_per_world + k]
        spawn_x[env] = rest_q[qs + 0]
        return
    x = spawn_box[0] + wp.randf(rng) * (spawn_box[1] - spawn_box[0])
    y = spawn_box[2] + wp.randf(rng) * (spawn_box[3] - spawn_box[2])
    # stand on the highest terrain point under the robot's footprint
    ground = float(-1.0e6)
    reach = 0.3
    for i in range(5):
        for j in range(5):
            dx = reach * (float(i) / 2.0 - 1.0)
            dy = reach * (float(j) / 2.0 - 1.0)
            ground = wp.max(ground, terrain_height(terrain, x + dx, y + dy))
    joint_q[qs + 0] = x
    joint_q[qs + 1] = y
    joint_q[qs + 2] = ground + base_height
    joint_q[qs + 3] = 0.0
    joint_q[qs + 4] = 0.0
    joint_q[qs + 5] = 0.0
    joint_q[qs + 6] = 1.0
    for k in range(geo.dofs_per_world):
        joint_qd[env * geo.dofs_per_world + k] = 0.0
    for j in range(JOINTS):
        noise = joint_noise * (2.0 * wp.randf(rng) - 1.0)
        q = wp.clamp(geo.default_q[j] + noise, geo.joint_lower[j], geo.joint_upper[j])
        joint_q[qs + geo.joint_coord[j]] = q
    spawn_x[env] = x


@wp.kernel
def compute_observations_kernel(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    last_action: wp.array2d[float],
    geo: RobotGeometry,
    terrain: TerrainSampler,
    world_frame: int,
    contact_margin: float,
    segment_start: int,
    contact_start: int,
    orientation_start: int,
    action_start: int,
    perturb: Perturbations,
    noisy: int,
    env_seed: wp.array[int],
    group_size: int,
    noise_count: wp.array[int],
    actor_obs: wp.array2d[float],
    privileged_obs: wp.array2d[float],
    foot_contact: wp.array2d[float],
):
    """The paper's observation (segment positions, foot contacts, 6-d orientation, last action) and the
    critic's privileged extras (body-frame velocities, height above the terrain). With ``noisy``, each actor
    observation entry i gets Gaussian noise of its group's std ``perturb.obs_noise_std[group, i]``
    (``env.perturb.obs_noise``), drawn from the
    env's seed, its index in its group and its own count of noisy observations (``noise_count``): the envs of
    several controllers' groups of one seed get the same noise."""
    env = wp.tid()
    base = env * geo.bodies_per_world
    root = body_q[base]
    root_inv = wp.transform_inverse(root)
    rot = wp.transform_get_rotation(root)
    pos = wp.transform_get_translation(root)
    for leg in range(LEGS):
        for s in range(3):
            p = wp.transform_get_translation(body_q[base + geo.segment_body[leg, s]])
            if world_frame == 0:
                p = wp.transform_point(root_inv, p)
            for k in range(3):
                actor_obs[env, segment_start + leg * 9 + s * 3 + k] = p[k]
        foot = foot_position(body_q, geo, base, leg)
        gap = foot[2] - geo.foot_radius - terrain_height(terrain, foot[0], foot[1])
        c = float(0.0)
        if gap < contact_margin:
            c = 1.0
        foot_contact[env, leg] = c
        actor_obs[env, contact_start + leg] = c
    col0 = wp.quat_rotate(rot, wp.vec3(1.0, 0.0, 0.0))
    col1 = wp.quat_rotate(rot, wp.vec3(0.0, 1.0, 0.0))
    for k in range(3):
        actor_obs[env, orientation_start + k] = col0[k]
        actor_obs[env, orientation_start + 3 + k] = col1[k]
    for j in range(JOINTS):
        actor_obs[env, action_start + j] = last_action[env, j]
    if noisy != 0:
        rng = wp.rand_init(group_rng_key(env_seed, env, group_size), noise_count[env])
        group = env // perturb.group_size
        for i in range(perturb.obs_noise_std.shape[1]):
            actor_obs[env, i] = actor_obs[env, i] + perturb.obs_noise_std[group, i] * wp.randn(rng)
        noise_count[env] = noise_count[env] + 1
    twist = body_qd[base]
    lin_b = wp.quat_rotate_inv(rot, wp.spatial_top(twist))
    ang_b = wp.quat_rotate_inv(rot, wp.spatial_bottom(twist))
    for k in range(3):
        privileged_obs[env, k] = lin_b[k]
        privileged_obs[env, 3 + k] = ang_b[k]
    privileged_obs[env, 6] = pos[2] - terrain_height(terrain, pos[0], pos[1])


@wp.kernel
def record_overflow_kernel(overflow: wp.array[int], capacity_bits: int, seen: wp.array[int]):
    """Remember whether MuJoCo Warp dropped contacts or constraints in any world (a capacity bit is set)."""
    world = wp.tid()
    if (overflow[world] & capacity_bits) != 0:
        wp.atomic_max(seen, 0, 1)


@wp.kernel
def record_count_overflow_kernel(count: wp.array[wp.int32], capacity: int, seen: wp.array[int], slot: int):
    """Remember in ``seen[slot]`` whether one of Newton's collision pipeline's counters (contacts found, height-field
    cells tested) went past its buffer's capacity (the rest were dropped)."""
    if count[0] > capacity:
        wp.atomic_max(seen, slot, 1)


@wp.kernel
def zero_masked_rows_kernel(rows: wp.array2d[float], mask: wp.array[wp.bool]):
    """rows[w, :] = 0 where mask[w]: clears one world's slice of a solver buffer."""
    world, k = wp.tid()
    if mask[world]:
        rows[world, k] = 0.0


@wp.kernel
def zero_stat_column_kernel(stats: wp.array2d[float], column: int):
    group = wp.tid()
    stats[group, column] = 0.0


@wp.kernel
def copy_actions_kernel(src: wp.array2d[float], dst: wp.array2d[float]):
    env, j = wp.tid()
    dst[env, j] = src[env, j]
