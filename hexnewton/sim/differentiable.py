"""A differentiable PhantomX: the same robot (URDF, torque actions) on Newton's Featherstone solver with soft ground
contact, one control step at a time as a torch autograd function, so that a torch policy's parameters receive the
gradient of a rollout's return through the physics.

What differs from :class:`hexnewton.sim.env.HexapodEnv` (MuJoCo Warp): the contact is a penalty force (normal
stiffness ``contact_ke``, damping ``contact_kd``; friction: a slope ``contact_kf`` at low slip speed up to the Coulomb
limit ``mu``), not MuJoCo's constraint solver; joint limits are penalty springs; the control step is many small
substeps (``substep``). Ground: a plane.

Gradients. Newton's Featherstone solver keeps its mass matrix and its factorisation (``H``, ``L``) in buffers of the
solver that every substep overwrites, so a ``wp.Tape`` over several substeps replays each substep's adjoint with the
last substep's matrices (1-26 % from central finite differences over 4 substeps of 10 ms, within 0.1 % over one;
the CPU, Newton 1.8, in the air). Every substep is therefore taped and reversed on its own, recomputed from its
starting state, which the forward pass kept (``keep_substep_states``; off, the backward pass recomputes the control
step's substeps first, a third forward run instead of two).
And its ``eval_rigid_tau`` reads the external wrenches (here the contact forces) from ``body_f_ext`` and overwrites
them there with their solve-frame form, which its adjoint then re-reads: the gradients of the contact forces' torque
arms came out wrong (d(joint rates)/d(joint angles) over one 5 ms substep on the ground: +39.7 against -6.2 by
finite differences). The backward pass puts the wrenches back before reversing each substep
(:func:`public_wrench_kernel`).

Checked against central finite differences on the CPU (``tests/test_differentiable.py``): in the air, over two
control steps of 8 substeps, 0.1-0.4 % apart; one substep on the ground, d(joint rates)/d(joint angles), within 2 %;
a small torch policy's parameters over two control steps of a robot dropped onto the ground (the feet land in the
second), damping and friction on, within 0.2 % (the test allows 2 %). Measured beside the tests, same machine:
eight closed-loop control steps (0.32 s) from that drop, 0.0-2.9 %; the frictionless, undamped drop over 120 ms,
0.2-0.9 %. Finite differences themselves need care here: the rollout is float32, and at steps below about 0.01 in
the actions their noise reaches the derivative's size over 100 substeps; and where the random actions make feet
slip and stick, or contacts start and end, the rollout is not smooth at the step's scale (finite differences then
vary by 10-30 % between steps of 0.005 and 0.04, and the gradient agrees with those of the smallest steps).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import newton
import torch
import warp as wp

from hexnewton.config import EnvCfg, PerturbCfg
from hexnewton.errors import ConfigError
from hexnewton.layout import ACTOR_TERMS, PRIVILEGED_TERMS, ObservationLayout
from hexnewton.robot import JOINT_NAMES, joint_command_signs
from hexnewton.sim import perturbations
from hexnewton.sim.geometry import reward_weights, robot_index, terrain_sampler
from hexnewton.sim.kernels import (
    NUM_REWARD_TERMS,
    RobotGeometry,
    commanded_torque,
    compute_observations_kernel,
    reward_terms,
)
from hexnewton.sim.scene import build_robot_builder

STATE_ARRAYS = ("joint_q", "joint_qd", "body_q", "body_qd")  # the state arrays whose adjoints a step hands on


@dataclass
class DifferentiableCfg:
    """The soft contact and the substeps of the differentiable robot (``hexnewton.sim.differentiable``)."""

    substep: float = 0.00025  # [s] Featherstone substep; the control step (env.physics_dt x env.decimation) is cut
    # into round(control step / substep) of them. At 0.5 ms the backward pass diverged within six control steps
    # from states of a walking controller (gradient norms to 1e18, with contact_kf and contact_kd 30 or 100 alike);
    # at 0.25 ms it stayed below 0.13 over sixteen (the CPU, a study controller's states on flat ground)
    contact_ke: float = 2.5e3  # [N/m] normal stiffness of a shape's contact with the ground (Newton's default)
    contact_kd: float = 100.0  # [N·s/m] normal damping (Newton's default)
    contact_kf: float = 100.0  # [N·s/m] friction force per slip speed below the Coulomb limit. Newton's default,
    # 1000, made the tape's gradient of the base's position non-finite within about 8 control steps of a robot
    # standing on the ground (0.5 ms substeps, CPU); at 100 it stayed bounded over 32
    mu: float = 1.0  # Coulomb friction coefficient of every contact
    start_height: float | None = None  # [m] of the base above the ground at the start, in the default pose; None:
    # standing, as HexapodEnv resets (its stand height + 5 mm)
    tile_gemm: bool = True  # Featherstone's joint-space inertia (J^T M J) and its Cholesky factor by Warp's tile
    # operations, as Newton's SolverFeatherstone(use_tile_gemm=True) offers; off, one thread per robot multiplies the
    # dense 114 x 114 body inertia by the 114 x 24 Jacobian, which took most of the time (CPU, 3 envs, 3 control
    # steps of 40 substeps: 0.47 s forward and 2.97 s backward against 0.02 and 0.24 s; states within 2e-7,
    # gradients 4e-6 relative) and on a GPU runs as a single thread per robot
    keep_substep_states: bool = True  # the forward pass of a control step that a gradient will flow through keeps
    # every substep's starting state (joint coordinates and rates, body poses and twists: about 190 KiB per env and
    # control step at 160 substeps, saved with the autograd graph), from which the backward pass tapes each substep;
    # off, the backward pass first recomputes the control step's substeps from its start (about 3 KiB per env and
    # control step, one forward run more)
    use_graph: bool = True  # record a control step's forward and backward launches once and replay them (a CUDA
    # graph on CUDA, Warp's launch recording on the CPU): a control step is about 13,000 kernel launches forward
    # and backward (160 substeps), each costing Python time when launched one by one


def _assign(dst: wp.array, src: torch.Tensor) -> None:
    """Copy the values of ``src`` (float32, detached) into ``dst``, in its shape and dtype: (n, 7) floats into n
    transforms, (n, 6) into n spatial vectors, (n, k) into an (n * k) array of floats."""
    components = wp.types.type_size_in_bytes(dst.dtype) // 4  # every dtype here is made of float32s
    shape = (*dst.shape, components) if components > 1 else dst.shape
    dst.assign(wp.from_torch(src.detach().float().reshape(shape).contiguous(), dtype=dst.dtype))


@wp.kernel
def torques_kernel(
    actions: wp.array2d[float],
    joint_dof: wp.array[int],
    command_sign: wp.array[float],
    dofs_per_world: int,
    action_clip: float,
    torque_limit: float,
    joint_f: wp.array[float],
):
    """Joint torques [N·m] of the actions, as ``HexapodEnv``'s torque mode writes them: clipped, signed (left coxa
    mirrored), times ``torque_limit`` and clipped to it (``kernels.commanded_torque``)."""
    env, j = wp.tid()
    a = wp.clamp(actions[env, j], -action_clip, action_clip)
    joint_f[env * dofs_per_world + joint_dof[j]] = commanded_torque(command_sign[j] * a, torque_limit)


@wp.kernel
def public_wrench_kernel(
    body_q_com: wp.array[wp.transform],
    body_solve_origin: wp.array[wp.vec3],
    body_f_ext: wp.array[wp.spatial_vector],
):
    """Put back, before a substep's tape is reversed, the external wrenches (contact forces [N] and torques [N·m]
    about each body's centre of mass, world frame) that Featherstone's ``eval_rigid_tau`` reads from ``body_f_ext``
    and then overwrites there with their solve-frame form: its adjoint re-reads the array, and found the overwritten
    values (the gradients of a wrench's torque arm were then wrong: a constant 5 N on each tibia, in the air, gave
    d(velocities)/d(joint angles) of the wrong sign)."""
    b = wp.tid()
    f = body_f_ext[b]
    force = -wp.spatial_top(f)
    arm = wp.transform_get_translation(body_q_com[b]) - body_solve_origin[b]
    body_f_ext[b] = wp.spatial_vector(force, -wp.spatial_bottom(f) - wp.cross(arm, force))


@wp.kernel
def reward_kernel(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    last_action: wp.array2d[float],
    previous_action: wp.array2d[float],
    joint_f: wp.array[float],
    geo: RobotGeometry,
    weights: wp.array[float],
    torque_limit: float,
    reward: wp.array[float],
):
    """Each env's reward after a control step: the task's weighted reward terms, by HexapodEnv's own
    ``kernels.reward_terms`` (the body's COM velocity and up axis, the action change, the commanded torques)."""
    env = wp.tid()
    base = env * geo.bodies_per_world
    lin = wp.spatial_top(body_qd[base])
    up = wp.quat_rotate(wp.transform_get_rotation(body_q[base]), wp.vec3(0.0, 0.0, 1.0))
    terms = reward_terms(lin, up, last_action, previous_action, joint_f, geo, env, torque_limit)
    r = float(0.0)
    for k in range(NUM_REWARD_TERMS):
        r += weights[k] * terms[k]
    reward[env] = r


class DifferentiableHexapod:
    """``num_envs`` PhantomX robots, each in its own world on a ground plane, stepped by Featherstone's solver.

    The state is (joint_q, joint_qd): per env, the floating base's position [m] and quaternion (x, y, z, w), then the
    18 joint angles [rad] in Newton's order (``joint_coords``: those of JOINT_NAMES); and the base's twist, then the
    joint rates [rad/s]. :meth:`step` is differentiable in the state and the actions."""

    def __init__(
        self, env_cfg: EnvCfg, num_envs: int, device: str = "cpu", cfg: DifferentiableCfg | None = None
    ) -> None:
        if env_cfg.action_mode != "torque":
            raise ConfigError("the differentiable robot takes torque actions: env.action_mode=torque")
        self.cfg = cfg = cfg or DifferentiableCfg()
        control_dt = env_cfg.physics_dt * env_cfg.decimation
        self.substeps = round(control_dt / cfg.substep)
        if self.substeps < 1 or abs(self.substeps * cfg.substep - control_dt) > 1e-9:
            raise ConfigError(
                f"the substep {cfg.substep} s does not divide the control step {control_dt} s into whole substeps"
            )
        self.num_envs, self.device, self.control_dt = num_envs, device, control_dt
        self.action_clip, self.torque_limit = float(env_cfg.action_clip), float(env_cfg.torque_limit)
        with wp.ScopedDevice(device):
            self.index = robot_index(build_robot_builder(env_cfg), env_cfg.urdf)
        height = self.index.stand_height + 0.005 if cfg.start_height is None else cfg.start_height
        robot = build_robot_builder(env_cfg, height=height)
        robot.shape_material_ke = [cfg.contact_ke] * robot.shape_count
        robot.shape_material_kd = [cfg.contact_kd] * robot.shape_count
        robot.shape_material_kf = [cfg.contact_kf] * robot.shape_count
        robot.shape_material_mu = [cfg.mu] * robot.shape_count
        self.coords_per_world, self.dofs_per_world = robot.joint_coord_count, robot.joint_dof_count
        self.bodies_per_world = robot.body_count
        self.joint_coords, self.joint_dofs = self.index.joint_coords, self.index.joint_dofs
        scene = newton.ModelBuilder()
        newton.solvers.SolverMuJoCo.register_custom_attributes(scene)
        scene.replicate(robot, num_envs)
        ground = newton.ModelBuilder.ShapeConfig(ke=cfg.contact_ke, kd=cfg.contact_kd, kf=cfg.contact_kf, mu=cfg.mu)
        scene.add_ground_plane(cfg=ground)
        with wp.ScopedDevice(device):
            self.model = scene.finalize(device=device, requires_grad=True)
            self.solver = newton.solvers.SolverFeatherstone(
                self.model, use_tile_gemm=cfg.tile_gemm, fuse_cholesky=cfg.tile_gemm
            )
            self.pipeline = newton.CollisionPipeline(self.model)
            self.contacts = self.pipeline.contacts()
            self.states = [self.model.state(requires_grad=True) for _ in range(self.substeps + 1)]
            self.control = self.model.control(requires_grad=True)
            self.joint_dof = wp.array(self.joint_dofs, dtype=int)
            self.command_sign = wp.array(joint_command_signs(), dtype=float)
            self.actions = wp.zeros((num_envs, len(JOINT_NAMES)), dtype=float, requires_grad=True)
            first = self.states[0]
            # what the backward pass keeps across a substep's tape.zero(), and the adjoints it hands back
            self.kept_grads = {name: wp.zeros_like(getattr(first, name)) for name in STATE_ARRAYS}
            # substeps 1 .. substeps - 1's starting states, one after the other, as the forward pass kept them
            kept = max(self.substeps - 1, 0) if cfg.keep_substep_states else 0
            self.kept_states = {
                name: wp.zeros(kept * len(getattr(first, name)), dtype=getattr(first, name).dtype)
                for name in STATE_ARRAYS
            }
            self.joint_f_grad_sum = wp.zeros_like(self.control.joint_f)
            self.grad_joint_q_in = wp.zeros_like(first.joint_q)
            self.grad_joint_qd_in = wp.zeros_like(first.joint_qd)
            self.grad_actions_in = wp.zeros_like(self.actions)
            self._observation_buffers(env_cfg)
            self._reward_buffers(env_cfg)
        self.graphs: dict[str, object] = {}  # "forward", "backward": the recorded passes (cfg.use_graph)
        self.passes_run = {"forward": 0, "forward_keep": 0, "backward": 0}
        self.nonfinite_envs = torch.zeros(num_envs, dtype=torch.bool, device=wp.device_to_torch(device))
        """Envs whose gradients came out non-finite in a backward pass since :meth:`take_nonfinite_envs` (their rows
        were zeroed: they contribute nothing to the parameters' gradients)."""

    def _observation_buffers(self, env_cfg: EnvCfg) -> None:
        """What HexapodEnv's observation kernel reads and writes, for the plane and no perturbation."""
        n = self.num_envs
        self.layout = ObservationLayout(ACTOR_TERMS)
        self.segment_world_frame = int(env_cfg.segment_frame == "world")
        self.contact_margin = float(env_cfg.contact_margin)
        self.terrain = terrain_sampler(None)
        self.perturb = perturbations.build([PerturbCfg()], n, self.layout.slices, self.layout.dim, self.control_dt)
        self.obs_body_q = wp.zeros(n * self.bodies_per_world, dtype=wp.transform, requires_grad=True)
        self.obs_body_qd = wp.zeros(n * self.bodies_per_world, dtype=wp.spatial_vector)  # the critic's extras only
        self.obs_last_action = wp.zeros((n, len(JOINT_NAMES)), dtype=float, requires_grad=True)
        self.actor_obs = wp.zeros((n, self.layout.dim), dtype=float, requires_grad=True)
        self.privileged_obs = wp.zeros((n, ObservationLayout(PRIVILEGED_TERMS).dim), dtype=float)
        self.foot_contact = wp.zeros((n, 6), dtype=float)
        self.env_seed = wp.zeros(n, dtype=int)
        self.noise_count = wp.zeros(n, dtype=int)

    def _reward_buffers(self, env_cfg: EnvCfg) -> None:
        """What the reward kernel reads and writes: the task's weights, a step's body poses, twists and actions."""
        n, bodies, actions = self.num_envs, self.num_envs * self.bodies_per_world, (self.num_envs, len(JOINT_NAMES))
        self.reward_weights = wp.array(reward_weights(env_cfg.rewards), dtype=float)
        self.reward_body_q = wp.zeros(bodies, dtype=wp.transform, requires_grad=True)
        self.reward_body_qd = wp.zeros(bodies, dtype=wp.spatial_vector, requires_grad=True)
        self.reward_actions = wp.zeros(actions, dtype=float, requires_grad=True)
        self.reward_previous = wp.zeros(actions, dtype=float, requires_grad=True)
        self.reward_joint_f = wp.zeros(n * self.dofs_per_world, dtype=float, requires_grad=True)
        self.rewards = wp.zeros(n, dtype=float, requires_grad=True)

    def initial_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Every env standing in the default pose, ``start_height`` above the ground, at rest."""
        q = wp.to_torch(self.model.joint_q).detach().clone().view(self.num_envs, -1)
        return q, torch.zeros(self.num_envs, self.dofs_per_world, device=q.device)

    def body_poses(self, joint_q: torch.Tensor) -> torch.Tensor:
        """(num_envs, bodies, 7) body poses of ``joint_q`` (forward kinematics; not differentiable: for a rollout's
        start)."""
        with wp.ScopedDevice(self.device):
            s = self.states[0]
            _assign(s.joint_q, joint_q)
            newton.eval_fk(self.model, s.joint_q, s.joint_qd, s)
            return wp.to_torch(s.body_q).clone().view(self.num_envs, -1, 7)

    def observe(self, body_q: torch.Tensor, last_action: torch.Tensor) -> torch.Tensor:
        """(num_envs, obs dim) the actor's observation, by HexapodEnv's observation kernel (segment positions, foot
        contacts, orientation, last action; ObservationLayout(ACTOR_TERMS)), differentiable in ``body_q``
        (num_envs x bodies x 7) and ``last_action`` (the foot contacts, 0 or 1, carry no gradient)."""
        return Observation.apply(self, body_q, last_action)

    def step(self, joint_q: torch.Tensor, joint_qd: torch.Tensor, actions: torch.Tensor):
        """One control step from (joint_q, joint_qd) under ``actions`` (num_envs x 18, in [-1, 1]): the next
        (joint_q, joint_qd), the body poses (num_envs x bodies x 7: position [m], quaternion) and the bodies' twists
        (num_envs x bodies x 6: COM velocity [m/s], angular velocity [rad/s], world frame), differentiable."""
        keep = torch.is_grad_enabled() and any(t.requires_grad for t in (joint_q, joint_qd, actions))
        return ControlStep.apply(self, joint_q, joint_qd, actions, keep)

    # --- what ControlStep runs ----------------------------------------------------------------------------
    def _load(self, joint_q: torch.Tensor, joint_qd: torch.Tensor, actions: torch.Tensor) -> None:
        s = self.states[0]
        _assign(s.joint_q, joint_q)
        _assign(s.joint_qd, joint_qd)
        _assign(self.actions, actions)

    def _torques(self, actions: wp.array | None = None, joint_f: wp.array | None = None) -> None:
        """The commanded joint torques of ``actions`` (default: the control step's) into ``joint_f`` (its control)."""
        actions = self.actions if actions is None else actions
        wp.launch(
            torques_kernel,
            dim=actions.shape,
            inputs=[
                actions,
                self.joint_dof,
                self.command_sign,
                self.dofs_per_world,
                self.action_clip,
                self.torque_limit,
            ],
            outputs=[self.control.joint_f if joint_f is None else joint_f],
        )

    def _substep(self, i: int) -> None:
        """Substep i from states[i] to states[i + 1]; its first also finds states[0]'s body poses."""
        s, nxt = self.states[i], self.states[i + 1]
        if i == 0:
            newton.eval_fk(self.model, s.joint_q, s.joint_qd, s)
        s.clear_forces()
        self.pipeline.collide(s, self.contacts)
        self.solver.step(s, nxt, self.control, self.contacts, self.cfg.substep)

    def _forward_pass(self, keep: bool = False) -> None:
        """The control step's substeps from states[0] (loaded) under ``actions``, untaped: states[0 .. substeps];
        ``keep``: each later substep's starting state copied into ``kept_states``."""
        self._torques()
        for i in range(self.substeps):
            self._substep(i)
            if keep and i + 1 < self.substeps:
                self._copy_state(i + 1, to_kept=True)

    def _copy_state(self, i: int, to_kept: bool) -> None:
        """states[i]'s STATE_ARRAYS into their slot of ``kept_states`` (``to_kept``), or back from there."""
        for name, store in self.kept_states.items():
            state = getattr(self.states[i], name)
            n = len(state)
            if to_kept:
                wp.copy(store, state, dest_offset=(i - 1) * n, count=n)
            else:
                wp.copy(state, store, src_offset=(i - 1) * n, count=n)

    def _kept_tensors(self) -> list[torch.Tensor]:
        """``kept_states`` as torch tensors of their own (the autograd graph keeps them until the backward pass)."""
        return [wp.to_torch(store).clone() for store in self.kept_states.values()]

    def _restore_kept(self, kept: list[torch.Tensor]) -> None:
        for store, tensor in zip(self.kept_states.values(), kept, strict=True):
            wp.to_torch(store).copy_(tensor)

    def _backward_pass(self) -> None:
        """With states[0] and the actions loaded and the last state's adjoints set: each substep reversed on a tape of
        its own, last first, from its starting state (restored from ``kept_states``, or the substeps recomputed
        first); the adjoints of states[0] and the actions left in ``grad_*_in``, every other adjoint zeroed. Only
        launches and copies between fixed arrays: recordable."""
        keep = self.cfg.keep_substep_states
        if keep:
            self._torques()
        else:
            self._forward_pass()
        self.joint_f_grad_sum.zero_()
        for i in reversed(range(self.substeps)):
            s = self.states[i]
            if keep and i > 0:
                self._copy_state(i, to_kept=False)
            tape = wp.Tape()
            with tape:
                self._substep(i)
            aux = self.states[i + 1]  # where Featherstone keeps substep i's intermediate arrays
            wp.launch(
                public_wrench_kernel,
                dim=self.model.body_count,
                inputs=[aux.body_q_com, aux.body_solve_origin],
                outputs=[aux.body_f_ext],
            )
            tape.backward()
            for name, kept in self.kept_grads.items():
                wp.copy(kept, getattr(s, name).grad)
            wp.map(wp.add, self.joint_f_grad_sum, self.control.joint_f.grad, out=self.joint_f_grad_sum)
            tape.zero()  # the solver's and the contacts' buffers are shared by all substeps
            for name, kept in self.kept_grads.items():
                wp.copy(getattr(s, name).grad, kept)
        first = self.states[0]
        wp.copy(self.grad_joint_q_in, first.joint_q.grad)
        wp.copy(self.grad_joint_qd_in, first.joint_qd.grad)
        tape = wp.Tape()
        with tape:
            self._torques()
        wp.copy(self.control.joint_f.grad, self.joint_f_grad_sum)
        tape.backward()
        wp.copy(self.grad_actions_in, self.actions.grad)
        tape.zero()
        for s in self.states:
            for name in STATE_ARRAYS:
                getattr(s, name).grad.zero_()

    def _run(self, name: str, launches: Callable[[], None]) -> None:
        """Run a pass: its first run launch by launch (it also loads the kernels and the solver's lazy buffers),
        later ones as one recorded graph (``cfg.use_graph``), recorded on the second."""
        if self.cfg.use_graph and self.passes_run[name] > 0 and name not in self.graphs:
            try:
                with wp.ScopedCapture(device=self.device) as capture:
                    launches()  # recorded, not run
                self.graphs[name] = capture.graph
            except Exception as error:  # a launch that cannot be recorded: on launch by launch, said once
                warnings.warn(f"the differentiable robot's {name} pass runs unrecorded: {error}", stacklevel=2)
                self.cfg.use_graph = False
        if self.cfg.use_graph and name in self.graphs:
            wp.capture_launch(self.graphs[name])
        else:
            launches()
        self.passes_run[name] += 1

    def forward(self, joint_q, joint_qd, actions, keep: bool = False) -> tuple[tuple[torch.Tensor, ...], list]:
        """The control step's last state (joint_q, joint_qd, body_q, body_qd) and, with ``keep`` (a gradient will
        flow back through it) and ``cfg.keep_substep_states``, the substeps' starting states for :meth:`backward`."""
        keep = keep and self.cfg.keep_substep_states
        with wp.ScopedDevice(self.device):
            self._load(joint_q, joint_qd, actions)
            if keep:
                self._run("forward_keep", lambda: self._forward_pass(keep=True))
            else:
                self._run("forward", self._forward_pass)
            kept = self._kept_tensors() if keep else []
        last = self.states[-1]
        n = self.num_envs
        return (
            wp.to_torch(last.joint_q).clone().view(n, -1),
            wp.to_torch(last.joint_qd).clone().view(n, -1),
            wp.to_torch(last.body_q).clone().view(n, -1, 7),
            wp.to_torch(last.body_qd).clone().view(n, -1, 6),
        ), kept

    def backward(self, joint_q, joint_qd, actions, grad_q, grad_qd, grad_body_q, grad_body_qd, kept=()):
        """The adjoints of (joint_q, joint_qd, actions) given those of the outputs (:meth:`_backward_pass`); ``kept``:
        what :meth:`forward` kept for this control step (needed with ``cfg.keep_substep_states``)."""
        n = self.num_envs
        if self.cfg.keep_substep_states and self.substeps > 1 and not kept:
            raise ValueError("the backward pass needs the substep states its forward pass kept (forward(keep=True))")
        with wp.ScopedDevice(self.device):
            self._load(joint_q, joint_qd, actions)
            if self.cfg.keep_substep_states:
                self._restore_kept(list(kept))
            last = self.states[-1]
            _assign(last.joint_q.grad, grad_q)
            _assign(last.joint_qd.grad, grad_qd)
            _assign(last.body_q.grad, grad_body_q)
            _assign(last.body_qd.grad, grad_body_qd)
            self._run("backward", self._backward_pass)
            return (
                wp.to_torch(self.grad_joint_q_in).clone().view(n, -1),
                wp.to_torch(self.grad_joint_qd_in).clone().view(n, -1),
                wp.to_torch(self.grad_actions_in).clone(),
            )

    def reward(
        self, body_q: torch.Tensor, body_qd: torch.Tensor, actions: torch.Tensor, previous_actions: torch.Tensor
    ) -> torch.Tensor:
        """(num_envs,) the task's reward (``env.rewards``, HexapodEnv's reward terms) after a control step: from the
        step's body poses and twists (:meth:`step`'s outputs), its actions and the previous step's, differentiable in
        all four. HexapodEnv's zero reward on a guarded or collided step has no counterpart here."""
        return Reward.apply(self, body_q, body_qd, actions, previous_actions)

    def _reward(self, body_q, body_qd, actions, previous_actions) -> None:
        _assign(self.reward_body_q, body_q)
        _assign(self.reward_body_qd, body_qd)
        _assign(self.reward_actions, actions)
        _assign(self.reward_previous, previous_actions)
        self._torques(self.reward_actions, self.reward_joint_f)
        wp.launch(
            reward_kernel,
            dim=self.num_envs,
            inputs=[
                self.reward_body_q,
                self.reward_body_qd,
                self.reward_actions,
                self.reward_previous,
                self.reward_joint_f,
                self.index.geometry,
                self.reward_weights,
                self.torque_limit,
            ],
            outputs=[self.rewards],
        )

    def reward_forward(self, body_q, body_qd, actions, previous_actions) -> torch.Tensor:
        with wp.ScopedDevice(self.device):
            self._reward(body_q, body_qd, actions, previous_actions)
        return wp.to_torch(self.rewards).clone()

    def reward_backward(self, body_q, body_qd, actions, previous_actions, grad_reward) -> tuple[torch.Tensor, ...]:
        with wp.ScopedDevice(self.device):
            tape = wp.Tape()
            with tape:
                self._reward(body_q, body_qd, actions, previous_actions)
            _assign(self.rewards.grad, grad_reward)
            tape.backward()
            grads = (
                wp.to_torch(self.reward_body_q.grad).clone().view(body_q.shape),
                wp.to_torch(self.reward_body_qd.grad).clone().view(body_qd.shape),
                wp.to_torch(self.reward_actions.grad).clone(),
                wp.to_torch(self.reward_previous.grad).clone(),
            )
            tape.zero()
        return grads

    def finite_rows(self, grads: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...]:
        """``grads`` (each num_envs x ...) with the rows of every env that is non-finite in any of them set to 0, and
        those envs marked in ``nonfinite_envs``: one env whose state diverged does not spoil the others' gradient."""
        bad = torch.zeros_like(self.nonfinite_envs)
        for g in grads:
            bad |= ~torch.isfinite(g.reshape(self.num_envs, -1)).all(dim=1)
        if not bool(bad.any()):
            return grads
        self.nonfinite_envs |= bad
        return tuple(torch.where(bad.view(-1, *[1] * (g.dim() - 1)), torch.zeros_like(g), g) for g in grads)

    def take_nonfinite_envs(self) -> list[int]:
        """The envs marked in ``nonfinite_envs`` (ascending), and the marks cleared."""
        envs = torch.nonzero(self.nonfinite_envs).flatten().tolist()
        self.nonfinite_envs.zero_()
        return envs

    def _observe(self, body_q: torch.Tensor, last_action: torch.Tensor) -> None:
        _assign(self.obs_body_q, body_q)
        _assign(self.obs_last_action, last_action)
        sl = self.layout.slices
        wp.launch(
            compute_observations_kernel,
            dim=self.num_envs,
            inputs=[
                self.obs_body_q,
                self.obs_body_qd,
                self.obs_last_action,
                self.index.geometry,
                self.terrain,
                self.segment_world_frame,
                self.contact_margin,
                sl["segment_positions"].start,
                sl["foot_contacts"].start,
                sl["orientation"].start,
                sl["last_action"].start,
                self.perturb,
                0,  # no observation noise
                self.env_seed,
                self.num_envs,
                self.noise_count,
            ],
            outputs=[self.actor_obs, self.privileged_obs, self.foot_contact],
        )

    def observation_forward(self, body_q: torch.Tensor, last_action: torch.Tensor) -> torch.Tensor:
        with wp.ScopedDevice(self.device):
            self._observe(body_q, last_action)
        return wp.to_torch(self.actor_obs).clone()

    def observation_backward(self, body_q, last_action, grad_obs) -> tuple[torch.Tensor, torch.Tensor]:
        with wp.ScopedDevice(self.device):
            tape = wp.Tape()
            with tape:
                self._observe(body_q, last_action)
            _assign(self.actor_obs.grad, grad_obs)
            tape.backward()
            grad_body_q = wp.to_torch(self.obs_body_q.grad).clone().view(body_q.shape)
            grad_action = wp.to_torch(self.obs_last_action.grad).clone()
            tape.zero()
        return grad_body_q, grad_action


class Observation(torch.autograd.Function):
    """HexapodEnv's actor observation of a :class:`DifferentiableHexapod`'s body poses, as a torch function."""

    @staticmethod
    def forward(ctx, sim: DifferentiableHexapod, body_q, last_action):
        ctx.sim = sim
        ctx.save_for_backward(body_q, last_action)
        return sim.observation_forward(body_q, last_action)

    @staticmethod
    def backward(ctx, grad_obs):
        body_q, last_action = ctx.saved_tensors
        return None, *ctx.sim.finite_rows(ctx.sim.observation_backward(body_q, last_action, grad_obs))


class Reward(torch.autograd.Function):
    """The task's reward of a :class:`DifferentiableHexapod`'s control step, as a torch function."""

    @staticmethod
    def forward(ctx, sim: DifferentiableHexapod, body_q, body_qd, actions, previous_actions):
        ctx.sim = sim
        ctx.save_for_backward(body_q, body_qd, actions, previous_actions)
        return sim.reward_forward(body_q, body_qd, actions, previous_actions)

    @staticmethod
    def backward(ctx, grad_reward):
        return None, *ctx.sim.finite_rows(ctx.sim.reward_backward(*ctx.saved_tensors, grad_reward))


class ControlStep(torch.autograd.Function):
    """One control step of a :class:`DifferentiableHexapod` as a torch function of (joint_q, joint_qd, actions)."""

    @staticmethod
    def forward(ctx, sim: DifferentiableHexapod, joint_q, joint_qd, actions, keep: bool):
        ctx.sim = sim
        outputs, kept = sim.forward(joint_q, joint_qd, actions, keep=keep)
        ctx.save_for_backward(joint_q, joint_qd, actions, *kept)
        return outputs

    @staticmethod
    def backward(ctx, grad_q, grad_qd, grad_body_q, grad_body_qd):
        joint_q, joint_qd, actions, *kept = ctx.saved_tensors
        grads = ctx.sim.backward(joint_q, joint_qd, actions, grad_q, grad_qd, grad_body_q, grad_body_qd, kept)
        return None, *ctx.sim.finite_rows(grads), None


def base_progress(joint_q_before: torch.Tensor, joint_q_after: torch.Tensor) -> torch.Tensor:
    """[m] how far each env's base moved along +x (the paper's reward is its speed)."""
    return joint_q_after[:, 0] - joint_q_before[:, 0]


def rollout_progress(
    sim: DifferentiableHexapod,
    policy: Callable[[torch.Tensor], torch.Tensor],
    joint_q: torch.Tensor,
    joint_qd: torch.Tensor,
    horizon: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``horizon`` control steps of ``policy`` (actor observation -> actions in [-1, 1], a torch function) from
    (joint_q, joint_qd), the observation and the actions as HexapodEnv makes them (the last action starts at 0):
    each env's forward progress of the base [m] (the paper's velocity reward times the control step, summed),
    differentiable in the policy's parameters; and the last (joint_q, joint_qd)."""
    body_q = sim.body_poses(joint_q)
    last_action = torch.zeros(sim.num_envs, len(JOINT_NAMES), device=joint_q.device)
    progress = torch.zeros(sim.num_envs, device=joint_q.device)
    for _ in range(horizon):
        actions = policy(sim.observe(body_q, last_action))
        q_next, joint_qd, body_q, _ = sim.step(joint_q, joint_qd, actions)
        progress = progress + base_progress(joint_q, q_next)
        joint_q, last_action = q_next, actions
    return progress, joint_q, joint_qd
