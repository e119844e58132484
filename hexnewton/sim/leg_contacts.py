"""Closed-form contacts of the legs with a height field (``env.solver.leg_contacts=closed_form``).

Newton's collision pipeline tests every robot shape against each height-field triangle under its bounding box with a
generic convex test (GJK/MPR); on rough ground that is most of a training iteration's GPU time (docs/CONTACTS.md).
The legs' shapes are spheres and capsules, whose distance to a triangle has a closed form
(``hexnewton.sim.leg_contact_kernels``). With ``closed_form`` those shapes leave Newton's pipeline, which keeps the
boxes
(body and coxa links), and one thread per leg shape writes its contacts into the same :class:`newton.Contacts` after
the pipeline has run, in the pipeline's convention, for SolverMuJoCo to take as it takes Newton's.
"""

from __future__ import annotations

import newton
import numpy as np
import warp as wp

from hexnewton.errors import ConfigError
from hexnewton.sim import leg_contact_kernels as lk

KIND_OF_GEO = {int(newton.GeoType.SPHERE): lk.SPHERE, int(newton.GeoType.CAPSULE): lk.CAPSULE}


def take_leg_shapes(robot: newton.ModelBuilder) -> tuple[list[int], list[int]]:
    """Take the robot's colliding spheres and capsules out of Newton's pipeline; returns their shape indices in the
    robot and their kinds (``leg_contact_kernels.SPHERE`` or ``CAPSULE``).

    They keep their collision flag (SolverMuJoCo leaves shapes without it out of its MuJoCo model, and would drop
    their contacts) and get collision group 0, which Newton's broad phase pairs with nothing."""
    collide = int(newton.ShapeFlags.COLLIDE_SHAPES)
    shapes, kinds = [], []
    for shape, geo in enumerate(robot.shape_type):
        if int(geo) in KIND_OF_GEO and robot.shape_flags[shape] & collide:
            robot.shape_collision_group[shape] = 0
            shapes.append(shape)
            kinds.append(int(KIND_OF_GEO[int(geo)]))
    return shapes, kinds


class LegHeightFieldContacts:
    """Writes the leg shapes' height-field contacts of every world after Newton's pipeline has written the rest.

    Args:
        model: the finalized model: ``worlds`` copies of a robot of ``shapes_per_robot`` shapes, then other static
            shapes (a catch plane), then the height field.
        robot_shapes, robot_kinds: what :func:`take_leg_shapes` returned for one robot.
        heights: the height field's elevations [m], ``(rows, cols)``; columns along x, rows along y.
        size_x, size_y: its extent [m], centred on the origin.
    """

    def __init__(
        self,
        model: newton.Model,
        worlds: int,
        shapes_per_robot: int,
        robot_shapes: list[int],
        robot_kinds: list[int],
        heights: np.ndarray,
        size_x: float,
        size_y: float,
    ):
        self.ground_shape = model.shape_count - 1  # after the robots' shapes (and a catch plane, if any)
        last_is_height_field = int(model.shape_type.numpy()[-1]) == int(newton.GeoType.HFIELD)
        if self.ground_shape < worlds * shapes_per_robot or not last_is_height_field:
            raise ConfigError("env.solver.leg_contacts=closed_form needs the height field as the model's last shape")
        if not np.allclose(model.shape_transform.numpy()[-1], [0, 0, 0, 0, 0, 0, 1]):
            raise ConfigError(
                "env.solver.leg_contacts=closed_form takes a height field centred on the origin, unrotated"
            )
        device = model.device
        offsets = np.arange(worlds)[:, None] * shapes_per_robot
        shapes = (offsets + np.asarray(robot_shapes)[None]).ravel().astype(np.int32)
        self.leg_shapes = wp.array(shapes, dtype=int, device=device)
        self.leg_kinds = wp.array(np.tile(np.asarray(robot_kinds, dtype=np.int32), worlds), dtype=int, device=device)
        self.heights = wp.array(np.ascontiguousarray(heights, dtype=np.float32), dtype=float, device=device)
        self.hx, self.hy = size_x / 2, size_y / 2
        self.slots = lk.SLOTS_PER_SHAPE * self.leg_shapes.shape[0]
        self.first_slot = wp.zeros(1, dtype=int, device=device)
        self.model = model
        gaps = model.shape_gap.numpy()  # Newton's rule: a contact once the surfaces are closer than the sum of the gaps
        self.contact_range = float(gaps[self.leg_shapes.numpy()].max() + gaps[self.ground_shape])

    def write(self, state: newton.State, contacts: newton.Contacts) -> None:
        """Append this step's leg contacts to ``contacts`` (after ``CollisionPipeline.collide``)."""
        m = self.model
        wp.launch(
            lk.reserve_contact_slots_kernel,
            dim=1,
            inputs=[contacts.rigid_contact_count, self.slots, self.first_slot],
            device=m.device,
        )
        wp.launch(
            lk.leg_height_field_contacts_kernel,
            dim=self.leg_shapes.shape[0],
            inputs=[
                state.body_q,
                m.shape_body,
                m.shape_transform,
                m.shape_scale,
                m.shape_margin,
                self.leg_shapes,
                self.leg_kinds,
                self.ground_shape,
                self.contact_range,
                self.heights,
                self.hx,
                self.hy,
                self.first_slot,
                contacts.rigid_contact_shape0,
                contacts.rigid_contact_shape1,
                contacts.rigid_contact_point0,
                contacts.rigid_contact_point1,
                contacts.rigid_contact_offset0,
                contacts.rigid_contact_offset1,
                contacts.rigid_contact_normal,
                contacts.rigid_contact_margin0,
                contacts.rigid_contact_margin1,
                contacts.rigid_contact_tids,
                contacts.rigid_contact_max,
            ],
            device=m.device,
        )
