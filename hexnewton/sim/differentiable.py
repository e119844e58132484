"""A differentiable PhantomX: the same robot (URDF, torque actions) on Newton's Featherstone solver with soft ground
contact, one control step at a time as a torch autograd function, so that a torch policy's parameters receive the
gradient of a rollout's return through the physics.

What differs from :class:`hexnewton.sim.env.HexapodEnv` (MuJoCo Warp): the contact is a penalty force (normal
stiffness ``contact_ke``, damping ``contact_kd``; friction: a slope ``contact_kf`` at low slip speed up to the Coulomb
limit ``mu``), not MuJoCo's constraint solver; joint limits are penalty springs; the control step is many small
substeps (``substep``). Ground: a plane.

Gradients. Newton's Featherstone solver keeps its mass matrix and its factorisation (``H``, ``L``) in buffers of the
solver that every substep overwrites, so a ``wp.Tape`` over several substeps replays each substep's adjoint with the
last substep's matrices: the tape's directional derivatives were 1-26 % from central finite differences over 4
substeps of 10 ms and 7-48 % over 160 of 0.5 ms, within 0.1 % over one substep (measured on the CPU, Newton 1.8,
the robot in the air). Here every substep
is therefore taped and reversed on its own, recomputed from its starting state in the backward pass (the forward
pass runs twice, its states are kept for one control step only).

Checked against central finite differences on the CPU (``tests/test_differentiable.py``): in the air, over two
control steps of 8 substeps, 0.1-0.4 % apart (the test allows 2 %). On the ground (one robot standing, random
actions of one seed, d(base x + base z)/d(actions)): over one control step at 1 ms substeps 1-2 % apart; at 0.5 ms
substeps the finite differences grew as 1/eps along one direction (0.0015 at eps 0.03, 0.028 at eps 0.001, the
gradient 0.00063 at both substeps): there the rollout itself jumps, by about 5e-5 m, where a contact appears or
changes between substeps (Newton's collision kernels have no adjoint: each substep's contact points are constants of
its tape), and no derivative describes the jump. Over three control steps at 1 ms, with finite differences steady
across eps, the gradient was 19-41 % off, which is not understood yet: gradients through ground contact over more than
one control step are not to be trusted.
"""

from __future__ import annotations

from dataclasses import dataclass

import newton
import torch
import warp as wp

from hexnewton.config import EnvCfg
from hexnewton.errors import ConfigError
from hexnewton.robot import JOINT_NAMES, joint_command_signs
from hexnewton.sim.kernels import commanded_torque
from hexnewton.sim.scene import build_robot_builder


@dataclass
class DifferentiableCfg:
    """The soft contact and the substeps of the differentiable robot (``hexnewton.sim.differentiable``)."""

    substep: float = 0.0005  # [s] Featherstone substep; the control step (env.physics_dt x env.decimation) is cut
    # into round(control step / substep) of them
    contact_ke: float = 2.5e3  # [N/m] normal stiffness of a shape's contact with the ground (Newton's default)
    contact_kd: float = 100.0  # [N·s/m] normal damping (Newton's default)
    contact_kf: float = 100.0  # [N·s/m] friction force per slip speed below the Coulomb limit. Newton's default,
    # 1000, made the tape's gradient of the base's position non-finite within about 8 control steps of a robot
    # standing on the ground (0.5 ms substeps, CPU); at 100 it stayed bounded over 32
    mu: float = 1.0  # Coulomb friction coefficient of every contact
    start_height: float = 0.15  # [m] of the base above the ground at the start, in the default pose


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
        robot = build_robot_builder(env_cfg, height=cfg.start_height)
        robot.shape_material_ke = [cfg.contact_ke] * robot.shape_count
        robot.shape_material_kd = [cfg.contact_kd] * robot.shape_count
        robot.shape_material_kf = [cfg.contact_kf] * robot.shape_count
        robot.shape_material_mu = [cfg.mu] * robot.shape_count
        labels = [label.split("/")[-1] for label in robot.joint_label]
        joint_ids = [labels.index(name) for name in JOINT_NAMES]
        self.coords_per_world, self.dofs_per_world = robot.joint_coord_count, robot.joint_dof_count
        self.joint_coords = [robot.joint_q_start[j] for j in joint_ids]  # in one world's joint_q
        self.joint_dofs = [robot.joint_qd_start[j] for j in joint_ids]  # in one world's joint_qd
        scene = newton.ModelBuilder()
        newton.solvers.SolverMuJoCo.register_custom_attributes(scene)
        scene.replicate(robot, num_envs)
        ground = newton.ModelBuilder.ShapeConfig(ke=cfg.contact_ke, kd=cfg.contact_kd, kf=cfg.contact_kf, mu=cfg.mu)
        scene.add_ground_plane(cfg=ground)
        with wp.ScopedDevice(device):
            self.model = scene.finalize(device=device, requires_grad=True)
            self.solver = newton.solvers.SolverFeatherstone(self.model)
            self.pipeline = newton.CollisionPipeline(self.model)
            self.contacts = self.pipeline.contacts()
            self.states = [self.model.state(requires_grad=True) for _ in range(self.substeps + 1)]
            self.control = self.model.control(requires_grad=True)
            self.joint_dof = wp.array(self.joint_dofs, dtype=int)
            self.command_sign = wp.array(joint_command_signs(), dtype=float)
            self.actions = wp.zeros((num_envs, len(JOINT_NAMES)), dtype=float, requires_grad=True)

    def initial_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Every env standing in the default pose, ``start_height`` above the ground, at rest."""
        q = wp.to_torch(self.model.joint_q).detach().clone().view(self.num_envs, -1)
        return q, torch.zeros(self.num_envs, self.dofs_per_world, device=q.device)

    def step(self, joint_q: torch.Tensor, joint_qd: torch.Tensor, actions: torch.Tensor):
        """One control step from (joint_q, joint_qd) under ``actions`` (num_envs x 18, in [-1, 1]): the next
        (joint_q, joint_qd) and the body poses (num_envs x bodies x 7: position [m], quaternion), differentiable."""
        return ControlStep.apply(self, joint_q, joint_qd, actions)

    # --- what ControlStep runs ----------------------------------------------------------------------------
    def _load(self, joint_q: torch.Tensor, joint_qd: torch.Tensor, actions: torch.Tensor) -> None:
        s = self.states[0]
        s.joint_q.assign(wp.from_torch(joint_q.detach().reshape(-1).contiguous()))
        s.joint_qd.assign(wp.from_torch(joint_qd.detach().reshape(-1).contiguous()))
        self.actions.assign(wp.from_torch(actions.detach().contiguous().float()))

    def _torques(self) -> None:
        wp.launch(
            torques_kernel,
            dim=self.actions.shape,
            inputs=[
                self.actions,
                self.joint_dof,
                self.command_sign,
                self.dofs_per_world,
                self.action_clip,
                self.torque_limit,
            ],
            outputs=[self.control.joint_f],
        )

    def _substep(self, i: int) -> None:
        """Substep i from states[i] to states[i + 1]; its first also finds states[0]'s body poses."""
        s, nxt = self.states[i], self.states[i + 1]
        if i == 0:
            newton.eval_fk(self.model, s.joint_q, s.joint_qd, s)
        s.clear_forces()
        self.pipeline.collide(s, self.contacts)
        self.solver.step(s, nxt, self.control, self.contacts, self.cfg.substep)

    def _rollout(self, joint_q, joint_qd, actions) -> None:
        """The control step's substeps from (joint_q, joint_qd) under ``actions``, untaped: states[0 .. substeps]."""
        self._load(joint_q, joint_qd, actions)
        self._torques()
        for i in range(self.substeps):
            self._substep(i)

    def forward(self, joint_q, joint_qd, actions) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        with wp.ScopedDevice(self.device):
            self._rollout(joint_q, joint_qd, actions)
        last = self.states[-1]
        n = self.num_envs
        return (
            wp.to_torch(last.joint_q).clone().view(n, -1),
            wp.to_torch(last.joint_qd).clone().view(n, -1),
            wp.to_torch(last.body_q).clone().view(n, -1, 7),
        )

    def backward(self, joint_q, joint_qd, actions, grad_q, grad_qd, grad_body_q):
        """The adjoints of (joint_q, joint_qd, actions) given those of the outputs: the substeps recomputed, then
        each reversed on a tape of its own, last first."""
        n = self.num_envs
        with wp.ScopedDevice(self.device):
            self._rollout(joint_q, joint_qd, actions)
            last = self.states[-1]
            last.joint_q.grad.assign(wp.from_torch(grad_q.detach().reshape(-1).contiguous()))
            last.joint_qd.grad.assign(wp.from_torch(grad_qd.detach().reshape(-1).contiguous()))
            last.body_q.grad.assign(wp.from_torch(grad_body_q.detach().reshape(-1, 7).contiguous(), dtype=wp.transform))
            joint_f_grad = torch.zeros(self.control.joint_f.shape[0], device=grad_q.device)
            for i in reversed(range(self.substeps)):
                s = self.states[i]
                tape = wp.Tape()
                with tape:
                    self._substep(i)
                tape.backward()
                kept = {name: wp.clone(getattr(s, name).grad) for name in ("joint_q", "joint_qd", "body_q", "body_qd")}
                joint_f_grad += wp.to_torch(self.control.joint_f.grad)
                tape.zero()  # the solver's and the contacts' buffers are shared by all substeps
                for name, grad in kept.items():
                    getattr(s, name).grad.assign(grad)
            first = self.states[0]
            grad_q_in = wp.to_torch(first.joint_q.grad).clone().view(n, -1)
            grad_qd_in = wp.to_torch(first.joint_qd.grad).clone().view(n, -1)
            tape = wp.Tape()
            with tape:
                self._torques()
            self.control.joint_f.grad.assign(wp.from_torch(joint_f_grad))
            tape.backward()
            grad_actions = wp.to_torch(self.actions.grad).clone()
            tape.zero()
            for s in self.states:
                for name in ("joint_q", "joint_qd", "body_q", "body_qd"):
                    getattr(s, name).grad.zero_()
        return grad_q_in, grad_qd_in, grad_actions


class ControlStep(torch.autograd.Function):
    """One control step of a :class:`DifferentiableHexapod` as a torch function of (joint_q, joint_qd, actions)."""

    @staticmethod
    def forward(ctx, sim: DifferentiableHexapod, joint_q, joint_qd, actions):
        ctx.sim = sim
        ctx.save_for_backward(joint_q, joint_qd, actions)
        return sim.forward(joint_q, joint_qd, actions)

    @staticmethod
    def backward(ctx, grad_q, grad_qd, grad_body_q):
        joint_q, joint_qd, actions = ctx.saved_tensors
        return None, *ctx.sim.backward(joint_q, joint_qd, actions, grad_q, grad_qd, grad_body_q)


def base_progress(joint_q_before: torch.Tensor, joint_q_after: torch.Tensor) -> torch.Tensor:
    """[m] how far each env's base moved along +x (the paper's reward is its speed)."""
    return joint_q_after[:, 0] - joint_q_before[:, 0]
