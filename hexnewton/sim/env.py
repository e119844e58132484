"""The batched hexapod environment: Newton + MuJoCo Warp physics, Warp kernels for everything per env.

``HexapodEnv`` implements rsl-rl's :class:`~rsl_rl.env.VecEnv`. One control step (25 Hz by default) is:
clip and apply the actions -> ``decimation`` physics substeps -> rewards, terminations, episode
statistics -> reset of the envs that are done -> observations. On CUDA all of it is captured once as a
CUDA graph and replayed, so a step makes no host round-trip. Torch sees the Warp buffers through
``wp.to_torch`` (shared memory, no copies).
"""

from __future__ import annotations

import contextlib
import math
import time

import newton
import numpy as np
import torch
import warp as wp
from omegaconf import DictConfig, OmegaConf
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from hexnewton.config import MAX_ACTION_DELAY, EnvCfg, validate_env
from hexnewton.errors import ConfigError
from hexnewton.layout import ACTOR_TERMS, PRIVILEGED_TERMS, ObservationLayout
from hexnewton.robot import (
    JOINT_NAMES,
    LEG_NAMES,
)
from hexnewton.sim import kernels, perturbations
from hexnewton.sim.geometry import reward_weights, robot_index, terrain_sampler, transform_point
from hexnewton.sim.scene import (
    CAPACITY_OVERFLOW_BITS,
    NEWTON_TRIANGLE_PAIRS_PER_WORLD,
    SORTED_CONTACTS_MAX_ENVS,
    SORTED_CONTACTS_MAX_TRIANGLE_PAIRS,
    SORTED_CONTACTS_MIN_TRIANGLE_PAIRS_PER_WORLD,
    build_scene,
    contact_pipeline,
)
from hexnewton.sim.terrains import make_terrain

# no per-module "load on device" lines (warp >= 1.19 has log levels; older versions a quiet flag)
if hasattr(wp, "LOG_WARNING"):
    wp.config.log_level = wp.LOG_WARNING
else:
    wp.config.quiet = True

MAX_TERRAIN_CELL = 0.15
"""[m] Coarsest height-field spacing accepted: finer than the spacing of neighbouring feet."""

END_REASONS: dict[int, str] = {
    1: "self_collision",
    2: "body_contact",
    3: "flip",
    4: "time_out",
    5: "guarded_reset",
    6: "off_terrain",
}
"""Codes of ``HexapodEnv.final_episode_buf[:, 3]`` (column 4: 1 if the body touched the ground or flipped)."""


def resolve_device(device: str) -> str:
    """Check that ``device`` exists here; return it in Warp's spelling."""
    if device.startswith("cuda"):
        if not torch.cuda.is_available() or wp.get_cuda_device_count() == 0:
            raise ConfigError(f"device '{device}' was asked for but no CUDA GPU is available here; use device=cpu")
        index = int(device.split(":")[1]) if ":" in device else 0
        if index >= wp.get_cuda_device_count():
            raise ConfigError(
                f"device '{device}' does not exist; this machine has cuda:0..cuda:{wp.get_cuda_device_count() - 1}"
            )
        return f"cuda:{index}"
    if device != "cpu":
        raise ConfigError(f"unknown device '{device}'; accepted: cpu, cuda, cuda:N")
    return "cpu"


DROP_DIVERGED_MARGIN = 2.0
"""[m] How much farther than ``drop_height`` a base may move from where it was dropped while it settles: a robot
falls about that height and comes to rest near its spawn point; beyond this its physics diverged."""


class HexapodEnv(VecEnv):
    """``num_envs`` PhantomX hexapods, each in its own Newton world, on one shared terrain.

    Args:
        cfg: an :class:`~hexnewton.config.EnvCfg` (dataclass or DictConfig).
        num_envs: number of robots.
        device: ``cpu``, ``cuda`` or ``cuda:N``.
        seed: seeds the reset perturbations and spawn positions; a list gives one seed per group.
        group_size: envs per group (several learners sharing one simulator each own a group of envs, with
            its own seed and its own episode statistics).
        group_perturb: one setting of ``env.perturb`` per group (``PerturbCfg`` field -> value, changing
            ``cfg.perturb``), so that the groups of one simulator meet perturbations of their own (the levels of a
            robustness grid, side by side); None: ``cfg.perturb`` for every group.
    """

    def __init__(
        self,
        cfg: EnvCfg | DictConfig,
        num_envs: int,
        device: str = "cpu",
        seed: int | list[int] = 0,
        group_size: int | None = None,
        group_perturb: list[dict] | None = None,
    ):
        if not isinstance(num_envs, int) or num_envs <= 0:
            raise ConfigError(f"num_envs must be a positive integer, got {num_envs!r}")
        if isinstance(cfg, DictConfig):
            cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(EnvCfg), cfg))
        validate_env(cfg)
        self._reward_weights = reward_weights(cfg.rewards)  # refuses an unknown term before anything is built
        self.cfg = cfg
        self.num_envs = num_envs
        self.num_actions = len(JOINT_NAMES)
        self.max_episode_length = cfg.episode_length
        self.wp_device = resolve_device(device)
        self.device = torch.device(self.wp_device)
        self.group_size = group_size or num_envs
        if num_envs % self.group_size:
            raise ConfigError(f"num_envs {num_envs} is not a multiple of group_size {self.group_size}")
        self.num_groups = num_envs // self.group_size
        self.group_seeds = list(seed) if isinstance(seed, (list, tuple)) else [int(seed)] * self.num_groups
        if len(self.group_seeds) != self.num_groups:
            raise ConfigError(f"{len(self.group_seeds)} seeds given for {self.num_groups} groups of envs")
        self.group_perturb = perturbations.group_settings(cfg.perturb, group_perturb, self.num_groups, cfg.action_mode)
        self.control_dt = cfg.physics_dt * cfg.decimation
        self.layout = ObservationLayout(ACTOR_TERMS)
        self.privileged_layout = ObservationLayout(PRIVILEGED_TERMS)

        self.terrain = make_terrain(
            cfg.terrain.name, cfg.terrain.params, seed=cfg.terrain.seed, module=cfg.terrain.module
        )
        if self.terrain.cell_size > MAX_TERRAIN_CELL:
            raise ConfigError(
                f"terrain '{cfg.terrain.name}' has a cell size of {self.terrain.cell_size:.3f} m, coarser than "
                f"{MAX_TERRAIN_CELL} m: "
                "the robot's feet (about 0.2 m apart) would stand on one facet; raise the terrain's resolution"
            )
        self.spawn_box = self._spawn_box()
        self.contact_pipeline = contact_pipeline(cfg.solver.contacts, self.terrain)
        if cfg.solver.sorted_contacts and self.contact_pipeline == "newton" and num_envs > SORTED_CONTACTS_MAX_ENVS:
            raise ConfigError(
                f"env.solver.sorted_contacts=true takes at most {SORTED_CONTACTS_MAX_ENVS} envs on a height field "
                "(Newton sorts at "
                f"most {SORTED_CONTACTS_MAX_TRIANGLE_PAIRS} triangle pairs, and each world needs "
                f"{SORTED_CONTACTS_MIN_TRIANGLE_PAIRS_PER_WORLD}); got num_envs={num_envs}: use fewer envs or "
                "env.solver.sorted_contacts=false"
            )
        # [s] of each part of the construction, the device synchronized after each (what a build spends where)
        self.build_seconds: dict[str, float] = {}
        with wp.ScopedDevice(self.wp_device):
            try:
                with self._timed("model"):  # the scene: robots, terrain, solver, contact pipeline
                    self._build_model()
                with self._timed("buffers"):
                    self._build_buffers()
                if cfg.reset_mode == "drop":
                    with self._timed("settle"):
                        self._settle_after_drop()
                with self._timed("capture"):
                    self._capture()  # on CUDA this compiles and runs the whole control step once
            except wp.WarpDeterminismError as err:
                first = str(err).strip().splitlines()[0]
                raise ConfigError(
                    "env.solver.deterministic=true: Warp's deterministic mode cannot compile a kernel of the installed "
                    f"newton/MuJoCo Warp ({first}); run with env.solver.deterministic=false"
                ) from None
            self.reset()

    # --- construction ---------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _timed(self, part: str):
        """Time a part of the construction into ``build_seconds[part]``, until the device has done its work."""
        started = time.perf_counter()
        yield
        wp.synchronize_device(self.wp_device)
        self.build_seconds[part] = time.perf_counter() - started

    def _spawn_box(self) -> wp.vec4:
        """(x_min, x_max, y_min, y_max) [m] of the spawn: the terrain's, or ``spawn_point`` alone."""
        point = self.cfg.spawn_point
        if point is None:
            return wp.vec4(*self.terrain.spawn_box)
        if len(point) != 2:
            raise ConfigError(f"env.spawn_point must be [x, y] in metres, got {list(point)}")
        x, y = (float(v) for v in point)
        t = self.terrain
        if not t.is_plane and not (abs(x) <= t.size_x / 2 - 0.5 and abs(y) <= t.size_y / 2 - 0.5):
            raise ConfigError(
                f"env.spawn_point {[x, y]} is not on the terrain: its height map spans "
                f"|x| <= {t.size_x / 2} m, |y| <= {t.size_y / 2} m; a spawn point lies at least 0.5 m "
                "inside its edge"
            )
        return wp.vec4(x, x, y, y)

    def _build_model(self) -> None:
        scene = build_scene(self.cfg, self.terrain, self.num_envs, self.wp_device, self.contact_pipeline)
        self.model, self.solver = scene.model, scene.solver
        self.collision_pipeline, self.newton_contacts = scene.collision_pipeline, scene.newton_contacts
        self.leg_contacts = scene.leg_contacts
        self.box_contacts = scene.box_contacts
        robot = scene.robot
        self._draw_body_mass_and_friction(robot)
        self.state_0 = self.model.state()
        self.state_1 = self.model.state()
        self.control = self.model.control()
        self.geometry = self._robot_geometry(robot)

    def per_env_draws(self, ranges: list, stream: int) -> np.ndarray:
        """One value per env drawn uniformly from its group's entry of ``ranges`` ([low, high] per group), from the
        group's seed and ``stream``, so that the envs of groups of one seed and range draw alike (controllers
        evaluated side by side meet the same conditions)."""
        draws = [
            np.random.default_rng((int(seed), stream)).uniform(float(low), float(high), self.group_size)
            for seed, (low, high) in zip(self.group_seeds, ranges)
        ]
        return np.concatenate(draws).astype(np.float32)

    def _draw_body_mass_and_friction(self, robot: newton.ModelBuilder) -> None:
        """``env.perturb.body_mass_scale`` and ``friction``: each env's body mass factor and contact friction, written
        into the model (once; the solver is told). MuJoCo takes the larger of two touching geoms' friction
        coefficients, so with a drawn friction the ground's is set to 0 and every robot shape of world w gets
        world w's: every contact of that robot, with the ground or with itself, then has it (in the worlds of groups
        without a drawn friction: the larger of its own and the ground's, what MuJoCo would have taken)."""
        settings, model, n = self.group_perturb, self.model, self.num_envs
        self.body_mass_scale = self.per_env_draws([p.body_mass_scale for p in settings], stream=1)
        drawn = [bool(list(p.friction)) for p in settings]
        self.friction = None
        if any(drawn):
            mu, world = model.shape_material_mu.numpy(), model.shape_world.numpy()
            robot_shapes = world >= 0
            ground = float(mu[~robot_shapes].max()) if np.any(~robot_shapes) else 0.0
            # a group without a drawn friction: [0, 0], replaced below per shape by max(own, ground)
            self.friction = self.per_env_draws([p.friction if list(p.friction) else [0, 0] for p in settings], 2)
            env_drawn = np.repeat(np.array(drawn), self.group_size)
            shape_drawn = env_drawn[world[robot_shapes]]
            own = np.maximum(mu[robot_shapes], ground)
            mu[robot_shapes] = np.where(shape_drawn, self.friction[world[robot_shapes]], own)
            mu[~robot_shapes] = 0.0
            model.shape_material_mu.assign(mu)
        flags = newton.ModelFlags.SHAPE_PROPERTIES if self.friction is not None else 0
        if np.any(self.body_mass_scale != 1.0):
            base = [label.split("/")[-1] for label in robot.body_label].index("base_link")
            bodies = np.arange(n) * robot.body_count + base
            if not np.array_equal(model.body_world.numpy()[bodies], np.arange(n)):
                raise RuntimeError("env.perturb.body_mass_scale expects the worlds' bodies one world after another")
            scale = self.body_mass_scale.astype(np.float64)
            for name, power in (("body_mass", 1), ("body_inertia", 1), ("body_inv_mass", -1), ("body_inv_inertia", -1)):
                values = getattr(model, name).numpy()
                values[bodies] *= (scale**power).reshape((n,) + (1,) * (values.ndim - 1))
                getattr(model, name).assign(values)
            flags |= newton.ModelFlags.BODY_INERTIAL_PROPERTIES
        if flags:
            self.solver.notify_model_changed(flags)

    def _robot_geoms(self) -> wp.array:
        """The robot's geoms in MuJoCo's model (those of world 0's row; every world's are laid out alike)."""
        shapes = self.solver.mjc_geom_to_newton_shape.numpy()[0]
        world = self.model.shape_world.numpy()
        return wp.array([g for g, shape in enumerate(shapes) if shape >= 0 and world[shape] >= 0], dtype=int)

    def _mujoco_joints(self) -> tuple[wp.array, wp.array]:
        """The joints of JOINT_NAMES in MuJoCo's model, and their own ranges [rad] (a locked leg's are collapsed)."""
        newton_to_mjc = {int(j): k for k, j in enumerate(self.solver.mjc_jnt_to_newton_jnt.numpy()[0])}
        mjc = [newton_to_mjc[j] for j in self.joint_ids]
        free = self.solver.mjw_model.jnt_range.numpy()[0][mjc]
        return wp.array(mjc, dtype=int), wp.array(free, dtype=wp.vec2)

    def _robot_geometry(self, robot: newton.ModelBuilder) -> kernels.RobotGeometry:
        index = robot_index(robot, self.cfg.urdf)
        self.joint_ids, self.joint_coords = index.joint_ids, index.joint_coords
        self._np_geometry = {
            "segment_body": index.segment_body,
            "foot_offset": index.foot_offset,
            "foot_radius": index.foot_radius,
        }
        self.joint_lower, self.joint_upper, self.default_q = index.joint_lower, index.joint_upper, index.default_q
        self.stand_height = index.stand_height
        return index.geometry

    def _build_buffers(self) -> None:
        n, cfg = self.num_envs, self.cfg
        self.terrain_sampler = terrain_sampler(self.terrain)
        tc = kernels.TerminationConfig()
        tc.max_episode_length = cfg.episode_length
        tc.self_collision = int(cfg.terminate_on_self_collision)
        tc.body_contact = int(cfg.terminate_on_body_contact)
        tc.flip = int(cfg.terminate_on_flip)
        tc.min_up_z = math.cos(cfg.max_tilt)
        tc.max_lin_speed = cfg.max_lin_speed
        tc.max_ang_speed = cfg.max_ang_speed
        tc.contact_margin = cfg.contact_margin
        tc.zero_reward_on_collision = int(cfg.zero_reward_on_collision)
        tc.off_terrain_no_progress = int(cfg.off_terrain == "no_progress")
        self.termination_cfg = tc
        self.reward_weights = wp.array(self._reward_weights, dtype=float)

        def zeros(*shape, dtype=float):
            return wp.zeros(shape, dtype=dtype)

        self.actions_wp = zeros(n, self.num_actions)
        self.last_action = zeros(n, self.num_actions)
        self.previous_action = zeros(n, self.num_actions)
        self.actor_obs = zeros(n, self.layout.dim)
        self.privileged_obs = zeros(n, self.privileged_layout.dim)
        self.foot_contact = zeros(n, len(LEG_NAMES))
        self.reward_wp = zeros(n)
        self.done_wp = zeros(n, dtype=int)
        self.time_out_wp = zeros(n, dtype=int)
        self.episode_length_wp = zeros(n, dtype=int)
        self.episode_terms = zeros(n, kernels.NUM_REWARD_TERMS)
        self.episode_return = zeros(n)
        self.spawn_x = zeros(n)
        self.left_terrain = zeros(n, dtype=int)
        self.fell = zeros(n, dtype=int)  # fall bits (kernels.FALL_TOUCHED, FALL_FLIPPED) of the episode so far
        self.body_up = zeros(n, dtype=int)  # 1 once the body was clear of the ground in this episode
        self.perturb = perturbations.build(
            self.group_perturb, self.group_size, self.layout.slices, self.layout.dim, self.control_dt
        )
        self.noisy = int(perturbations.any_noise(self.group_perturb))
        self.pushed = perturbations.any_push(self.group_perturb)
        self.locked_joints = self._mujoco_joints() if perturbations.any_locked(self.group_perturb) else None
        self.robot_geoms = self._robot_geoms() if perturbations.any_friction_redraw(self.group_perturb) else None
        self.action_history = wp.zeros((n, max(1, MAX_ACTION_DELAY), self.num_actions), dtype=float)
        self.noise_count = zeros(n, dtype=int)
        self.rest_q = wp.clone(self.state_0.joint_q)  # reset_mode=drop: each env's state after the drop
        self.rest_qd = wp.clone(self.state_0.joint_qd)
        self.restore_rest = 0  # 1 once _settle_after_drop has filled rest_q / rest_qd
        self.reset_count = zeros(n, dtype=int)
        self.overflow_seen = zeros(2, dtype=int)  # [contacts or constraint rows, height-field cells (triangle pairs)]
        self._overflow_warned = False
        self.final_episode = zeros(n, 5)  # return, length, distance, end reason, fall bits
        self.stats = zeros(n // self.group_size, kernels.NUM_STATS)
        self.world_mask = zeros(n + 1, dtype=wp.bool)
        self.articulation_mask = zeros(n, dtype=wp.bool)
        self.guard_mask = zeros(n, dtype=wp.bool)
        self.any_guarded = zeros(1, dtype=wp.int32)
        self.any_done = zeros(1, dtype=wp.int32)
        self.env_seed = wp.array(np.repeat(np.array(self.group_seeds, dtype=np.int32), self.group_size), dtype=int)
        self._solver_world_rows = per_world_float_rows(self.solver.mjw_data, n)
        # torch views (shared memory)
        self.actions = wp.to_torch(self.actions_wp)
        self.obs_buf = wp.to_torch(self.actor_obs)
        self.privileged_buf = wp.to_torch(self.privileged_obs)
        self.rew_buf = wp.to_torch(self.reward_wp)
        self.done_buf = wp.to_torch(self.done_wp)
        self.time_out_buf = wp.to_torch(self.time_out_wp)
        self.episode_length_buf = wp.to_torch(self.episode_length_wp)
        self.final_episode_buf = wp.to_torch(self.final_episode)
        self.fell_buf = wp.to_torch(self.fell)

    # --- the step -------------------------------------------------------------------------------------
    def _launch(self, kernel, inputs) -> None:
        wp.launch(kernel, dim=self.num_envs, inputs=inputs, device=self.wp_device)

    def _physics(self) -> None:
        for i in range(self.cfg.decimation):
            if self.collision_pipeline is not None:
                found = self.newton_contacts
                self.collision_pipeline.collide(self.state_0, found)
                if self.leg_contacts is not None:
                    self.leg_contacts.write(self.state_0, found)
                if self.box_contacts is not None:
                    self.box_contacts.write(self.state_0, found)
                wp.launch(
                    kernels.record_count_overflow_kernel,
                    dim=1,
                    inputs=[found.rigid_contact_count, found.rigid_contact_max, self.overflow_seen, 0],
                )
                narrow = self.collision_pipeline.narrow_phase
                if narrow.triangle_pairs_count is not None:  # None where no shape meets the height field in it
                    wp.launch(
                        kernels.record_count_overflow_kernel,
                        dim=1,
                        inputs=[narrow.triangle_pairs_count, narrow.max_triangle_pairs, self.overflow_seen, 1],
                    )
            self.solver.step(self.state_0, self.state_1, self.control, self.newton_contacts, self.cfg.physics_dt)
            if i == self.cfg.decimation - 1 and self.cfg.decimation % 2 == 1:
                self.state_0.assign(self.state_1)  # keep state_0 the same buffer for the captured graph
            else:
                self.state_0, self.state_1 = self.state_1, self.state_0
        overflow = self.solver.mjw_data.overflow
        wp.launch(
            kernels.record_overflow_kernel,
            dim=overflow.shape[0],
            inputs=[overflow, CAPACITY_OVERFLOW_BITS, self.overflow_seen],
        )

    def _reset_done(self, base_height: float | None = None) -> None:
        """Reset the envs whose done flag is set (in-kernel mask; no host round-trip): to their rest state after the
        drop once it is known, else standing (or ``base_height`` [m] above the ground)."""
        s = self.state_0
        height = self.stand_height + 0.005 if base_height is None else base_height
        if self.robot_geoms is not None:  # before the reset kernel counts this reset
            wp.launch(
                kernels.redraw_friction_kernel,
                dim=(self.num_envs, self.robot_geoms.shape[0]),
                inputs=[
                    self.done_wp,
                    self.perturb,
                    self.env_seed,
                    int(self.group_size),
                    self.reset_count,
                    self.robot_geoms,
                    self.solver.mjw_model.geom_friction,
                ],
            )
        self._launch(
            kernels.reset_envs_kernel,
            [
                self.done_wp,
                self.geometry,
                self.terrain_sampler,
                self.spawn_box,
                float(height),
                float(self.cfg.init_joint_noise),
                int(self.restore_rest),
                self.rest_q,
                self.rest_qd,
                self.env_seed,
                int(self.group_size),
                self.reset_count,
                s.joint_q,
                s.joint_qd,
                self.last_action,
                self.previous_action,
                self.control.joint_f,
                self.control.joint_target_q,
                self.episode_length_wp,
                self.episode_terms,
                self.episode_return,
                self.spawn_x,
                self.left_terrain,
                self.fell,
                self.body_up,
                self.world_mask,
                self.articulation_mask,
            ],
        )
        self.solver.reset(s, world_mask=self.world_mask, flags=int(newton.StateFlags.NONE))
        newton.eval_fk(self.model, s.joint_q, s.joint_qd, s, mask=self.articulation_mask)

    def _settle_after_drop(self) -> None:
        """``reset_mode=drop``: every env's robot is dropped once, its base ``drop_height`` above the ground at its
        spawn point, in the default pose (moved by up to ``init_joint_noise`` per joint, from the env's seed), and
        simulated with zero commands for ``settle_time``; where it comes to rest is the start of each of its episodes.
        The first episode's random stream is kept, so this costs no randomness of the episodes."""
        self.done_wp.fill_(1)
        self._reset_done(base_height=float(self.cfg.drop_height))
        # [m] each base's start (copied: on the CPU numpy() is a view of the state the physics goes on to change)
        dropped = self.state_0.joint_q.numpy().reshape(self.num_envs, -1)[:, :3].copy()
        self._repeat_physics(math.ceil(self.cfg.settle_time / self.control_dt))
        self.rest_q.assign(self.state_0.joint_q)
        self.rest_qd.assign(self.state_0.joint_qd)
        rest = self.rest_q.numpy().reshape(self.num_envs, -1)
        with np.errstate(invalid="ignore"):
            moved = np.linalg.norm(rest[:, :3] - dropped, axis=1)
        c = self.cfg
        limit = float(c.drop_height) + DROP_DIVERGED_MARGIN
        diverged = ~np.isfinite(rest).all(axis=1) | ~(moved < limit)
        if diverged.any():  # every episode would start from this state
            raise ConfigError(
                f"the drop (env.reset_mode=drop) diverged: {int(diverged.sum())} of {self.num_envs} robots' state is "
                f"not finite or {limit:g} m away after env.settle_time={c.settle_time} s at "
                f"env.physics_dt={c.physics_dt} s, env.armature={c.armature}; the paper tasks settle at "
                f"env.physics_dt=0.005 with env.armature=0.01"
            )
        self.restore_rest = 1
        self.reset_count.zero_()

    def _repeat_physics(self, control_steps: int) -> None:
        """``control_steps`` control steps of physics alone (the commands as they are): the first launch by launch (it
        also initialises the solver's lazy buffers), the others, with ``solver.use_cuda_graph``, replayed from one
        recording of it (a CUDA graph; on the CPU Warp's recorded launches): the same kernels without the host's cost of
        launching each (on the CPU the same numbers bit for bit; on CUDA up to the order of float atomics)."""
        if control_steps <= 0:
            return
        self._physics()
        if control_steps == 1:
            return
        if not self.cfg.solver.use_cuda_graph:
            for _ in range(control_steps - 1):
                self._physics()
            return
        with wp.ScopedCapture(device=wp.get_device(self.wp_device)) as capture:
            self._physics()  # recorded, not run
        for _ in range(control_steps - 1):
            wp.capture_launch(capture.graph)

    def _observe(self) -> None:
        sl = self.layout.slices
        self._launch(
            kernels.compute_observations_kernel,
            [
                self.state_0.body_q,
                self.state_0.body_qd,
                self.last_action,
                self.geometry,
                self.terrain_sampler,
                int(self.cfg.segment_frame == "world"),
                float(self.cfg.contact_margin),
                sl["segment_positions"].start,
                sl["foot_contacts"].start,
                sl["orientation"].start,
                sl["last_action"].start,
                self.perturb,
                self.noisy,
                self.env_seed,
                int(self.group_size),
                self.noise_count,
                self.actor_obs,
                self.privileged_obs,
                self.foot_contact,
            ],
        )

    def _step_device(self) -> None:
        """Everything one control step does on the device (captured as a graph on CUDA)."""
        s = self.state_0
        wp.launch(
            kernels.copy_actions_kernel,
            dim=(self.num_envs, self.num_actions),
            inputs=[self.last_action, self.previous_action],
        )
        self._launch(
            kernels.apply_actions_kernel,
            [
                self.actions_wp,
                self.geometry,
                int(self.cfg.action_mode == "position"),
                float(self.cfg.action_clip),
                float(self.cfg.torque_limit),
                float(self.cfg.position_scale),
                self.last_action,
                self.left_terrain,
                self.episode_length_wp,
                self.perturb,
                self.action_history,
                self.control.joint_f,
                self.control.joint_target_q,
            ],
        )
        if self.locked_joints is not None:
            wp.launch(
                kernels.lock_leg_kernel,
                dim=(self.num_envs, 3),
                inputs=[
                    self.episode_length_wp,
                    self.perturb,
                    self.geometry,
                    *self.locked_joints,
                    self.state_0.joint_q,
                    self.solver.mjw_model.jnt_range,
                ],
            )
        if self.pushed:
            wp.launch(
                kernels.push_kernel,
                dim=self.num_envs,
                inputs=[
                    self.episode_length_wp,
                    self.env_seed,
                    int(self.group_size),
                    self.geometry.bodies_per_world,
                    self.perturb,
                    self.state_0.body_f,
                    self.state_1.body_f,
                ],
            )
        self._physics()
        s = self.state_0
        self.any_guarded.zero_()
        self.any_done.zero_()
        self._launch(
            kernels.evaluate_step_kernel,
            [
                s.body_q,
                s.body_qd,
                s.joint_q,
                s.joint_qd,
                self.last_action,
                self.previous_action,
                self.control.joint_f,
                self.geometry,
                self.terrain_sampler,
                self.termination_cfg,
                self.reward_weights,
                float(self.cfg.torque_limit),
                int(self.group_size),
                self.episode_length_wp,
                self.episode_terms,
                self.episode_return,
                self.spawn_x,
                self.left_terrain,
                self.fell,
                self.body_up,
                self.reward_wp,
                self.done_wp,
                self.time_out_wp,
                self.stats,
                self.final_episode,
                self.guard_mask,
                self.any_guarded,
                self.any_done,
            ],
        )
        # only in a step where some world was guarded / some env is done (in the recording: conditional nodes)
        wp.capture_if(self.any_guarded, on_true=self._clear_guarded_worlds)
        wp.capture_if(self.any_done, on_true=self._reset_done)
        self._observe()

    def _clear_guarded_worlds(self) -> None:
        """A non-finite world leaves NaN in MuJoCo Warp's padded buffers (e.g. unused constraint-Jacobian rows,
        which dense kernels still multiply by zero): clear the guarded worlds' slice of every per-world buffer."""
        for rows in self._solver_world_rows:
            wp.launch(kernels.zero_masked_rows_kernel, dim=rows.shape, inputs=[rows, self.guard_mask])

    def _capture(self) -> None:
        """Record the whole control step once; ``step`` replays it. On CUDA a CUDA graph; on the CPU Warp's
        launch recording (APIC), replayed in C++ without Python's per-launch cost (same results, bit for bit)."""
        self.graph = None
        if not self.cfg.solver.use_cuda_graph:
            return
        device = wp.get_device(self.wp_device)
        # one eager step initialises the solver's lazy buffers; reset() afterwards restores the state
        self.done_wp.fill_(1)
        self._reset_done()
        self._step_device()
        with wp.ScopedCapture(device=device) as capture:
            self._step_device()
        self.graph = capture.graph

    # --- VecEnv ---------------------------------------------------------------------------------------
    def reset(self) -> TensorDict:
        """Reset every env (new spawn, zero episode counters) and return the observations."""
        with wp.ScopedDevice(self.wp_device):
            self.reset_count.zero_()  # a full reset restarts every env's random stream
            self.done_wp.fill_(1)
            self._reset_done()
            self.done_wp.zero_()
            self.stats.zero_()
            self._observe()
        return self.get_observations()

    def get_observations(self) -> TensorDict:
        return TensorDict(
            {"policy": self.obs_buf, "privileged": self.privileged_buf}, batch_size=[self.num_envs], device=self.device
        )

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        self.actions.copy_(actions)
        # within a capture of its own (a captured rollout) the step's kernels go into that graph: a graph cannot be
        # launched on a stream that is being captured
        if self.graph is not None and not (
            self.wp_device.startswith("cuda") and torch.cuda.is_current_stream_capturing()
        ):
            wp.capture_launch(self.graph)
        else:
            with wp.ScopedDevice(self.wp_device):
                self._step_device()
        extras = {"time_outs": self.time_out_buf.clone()}
        return self.get_observations().clone(), self.rew_buf.clone(), self.done_buf.clone(), extras

    # --- statistics -----------------------------------------------------------------------------------
    def pop_episode_stats(self) -> np.ndarray:
        """Sums over the episodes finished since the last call, per group: (groups, len(STAT_NAMES)).

        One device-to-host copy; call it once per training iteration, not per step.
        """
        stats = self.stats.numpy().copy()
        self.stats.zero_()
        return stats

    def contacts_overflowed(self) -> bool:
        """True if MuJoCo Warp, or Newton's collision pipeline, ran out of contact, constraint or height-field cell
        (triangle pair) capacity in any step so far."""
        return bool(self.overflow_seen.numpy().any())

    def warn_if_overflowed(self) -> bool:
        """Print one warning (the first time) if contacts, constraints or height-field cells were dropped, saying
        which and what to change; a host read."""
        seen = self.overflow_seen.numpy()
        if not seen.any():
            return False
        if not self._overflow_warned:
            self._overflow_warned = True
            d = self.solver.mjw_data
            if seen[0]:
                print(
                    f"WARNING: the simulation ran out of contact or constraint capacity ({self.contact_pipeline} "
                    f"contacts, {d.naconmax} for "
                    f"{self.num_envs} worlds, {d.njmax} constraint rows per world) and dropped some: the physics of "
                    f"this run is not the intended one. Raise env.solver.nconmax (contacts per world) or "
                    f"env.solver.njmax.",
                    flush=True,
                )
            if seen[1]:
                narrow = self.collision_pipeline.narrow_phase
                advice = (
                    "use fewer envs in one simulator or env.solver.sorted_contacts=false (then "
                    f"{NEWTON_TRIANGLE_PAIRS_PER_WORLD} per world)"
                    if self.cfg.solver.sorted_contacts
                    else "raise hexnewton.sim.scene.NEWTON_TRIANGLE_PAIRS_PER_WORLD"
                )
                print(
                    f"WARNING: Newton's collision pipeline tested more height-field cells than its buffer holds "
                    f"({narrow.max_triangle_pairs} triangle pairs for {self.num_envs} worlds) and dropped some "
                    "contacts: "
                    f"the physics of this run is not the intended one; {advice}.",
                    flush=True,
                )
        return True

    def pop_guard_count(self) -> int:
        """Guarded (non-finite or over-speed) resets since the last call, from the episode statistics
        (every guarded reset ends an episode); clears only that column."""
        column = self.stats.numpy()[:, kernels.STAT_GUARD]
        count = int(column.sum())
        wp.launch(
            kernels.zero_stat_column_kernel,
            dim=self.num_groups,
            inputs=[self.stats, int(kernels.STAT_GUARD)],
            device=self.wp_device,
        )
        return count

    # --- helpers for tests, play and evaluation -------------------------------------------------------
    def refresh(self) -> None:
        """Recompute body poses from the joint state and the observations, after editing the state by hand."""
        with wp.ScopedDevice(self.wp_device):
            s = self.state_0
            newton.eval_fk(self.model, s.joint_q, s.joint_qd, s)
            self._observe()

    def root_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Writable torch views of the free joints: (num_envs, 7) pose and (num_envs, 6) velocity."""
        q = wp.to_torch(self.state_0.joint_q).view(self.num_envs, -1)
        qd = wp.to_torch(self.state_0.joint_qd).view(self.num_envs, -1)
        return q[:, :7], qd[:, :6]

    def joint_positions(self) -> torch.Tensor:
        """(num_envs, 18) joint angles [rad] in action order."""
        q = wp.to_torch(self.state_0.joint_q).view(self.num_envs, -1)
        return q[:, wp.to_torch(self.geometry.joint_coord).long()]

    def joint_velocities(self) -> torch.Tensor:
        qd = wp.to_torch(self.state_0.joint_qd).view(self.num_envs, -1)
        return qd[:, wp.to_torch(self.geometry.joint_dof).long()]

    def body_poses(self) -> torch.Tensor:
        """(num_envs, bodies, 7) world poses (x, y, z, qx, qy, qz, qw)."""
        return wp.to_torch(self.state_0.body_q).view(self.num_envs, -1, 7)

    def base_velocity(self) -> torch.Tensor:
        """(num_envs, 6) base COM linear [m/s] and angular [rad/s] velocity, world frame."""
        return wp.to_torch(self.state_0.body_qd).view(self.num_envs, -1, 6)[:, 0]

    def body_names(self) -> list[str]:
        return [label.split("/")[-1] for label in self.model.body_label[: self.geometry.bodies_per_world]]

    def foot_positions(self) -> np.ndarray:
        """(num_envs, 6, 3) foot sphere centres [m, world]."""
        poses = self.state_0.body_q.numpy().reshape(self.num_envs, -1, 7)
        seg = self._np_geometry["segment_body"]
        return np.stack(
            [
                [transform_point(poses[e, seg[leg, 2]], self._np_geometry["foot_offset"]) for leg in range(6)]
                for e in range(self.num_envs)
            ]
        )

    def terrain_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Terrain height [m] under points, by the same bilinear rule the kernels use (:meth:`Terrain.height_at`)."""
        return self.terrain.height_at(x, y)


def per_world_float_rows(data, num_worlds: int) -> list[wp.array]:
    """(num_worlds, k) float32 views of every float buffer of MuJoCo Warp data (and its ``efc`` part) whose
    first axis is the world."""
    views = []
    for holder in (data, getattr(data, "efc", None)):
        if holder is None:
            continue
        for name in vars(holder):
            a = getattr(holder, name)
            if not isinstance(a, wp.array) or a.ndim < 2 or a.shape[0] != num_worlds or not a.is_contiguous:
                continue
            scalar = getattr(a.dtype, "_wp_scalar_type_", a.dtype)
            if scalar is not wp.float32:
                continue
            width = a.size * wp.types.type_size_in_bytes(a.dtype) // 4 // num_worlds
            views.append(wp.array(ptr=a.ptr, dtype=wp.float32, shape=(num_worlds, width), device=a.device, copy=False))
    return views
