"""Closed-form contacts of the robot with a height field (``env.solver.leg_contacts=closed_form``,
``env.solver.box_contacts=closed_form``).

Newton's collision pipeline tests every robot shape against each height-field triangle under its bounding box with a
generic convex test (GJK/MPR); on rough ground that is most of a training iteration's GPU time (docs/CONTACTS.md).
The legs' shapes are spheres and capsules, whose distance to a triangle has a closed form
(``hexnewton.sim.leg_contact_kernels``); a box's corners and the grid points inside it give its contacts
(``hexnewton.sim.box_contact_kernels``). Shapes found in closed form leave Newton's pipeline, and one thread per shape
writes its contacts into the same :class:`newton.Contacts` after the pipeline has run, in the pipeline's convention,
for SolverMuJoCo to take as it takes Newton's.
"""

from __future__ import annotations

import newton
import numpy as np
import warp as wp

from hexnewton.errors import ConfigError
from hexnewton.sim import box_contact_kernels as bk
from hexnewton.sim import leg_contact_kernels as lk

KIND_OF_GEO = {int(newton.GeoType.SPHERE): lk.SPHERE, int(newton.GeoType.CAPSULE): lk.CAPSULE}


def take_shapes(robot: newton.ModelBuilder, geo_types) -> list[int]:
    """Take the robot's colliding shapes of ``geo_types`` (``newton.GeoType`` values) out of Newton's pipeline;
    returns their shape indices in the robot.

    They keep their collision flag (SolverMuJoCo leaves shapes without it out of its MuJoCo model, and would drop
    their contacts) and get collision group 0, which Newton's broad phase pairs with nothing."""
    collide = int(newton.ShapeFlags.COLLIDE_SHAPES)
    wanted = {int(geo) for geo in geo_types}
    shapes = []
    for shape, geo in enumerate(robot.shape_type):
        if int(geo) in wanted and robot.shape_flags[shape] & collide:
            robot.shape_collision_group[shape] = 0
            shapes.append(shape)
    return shapes


def take_leg_shapes(robot: newton.ModelBuilder) -> tuple[list[int], list[int]]:
    """Take the robot's colliding spheres and capsules out of Newton's pipeline (:func:`take_shapes`); returns their
    shape indices in the robot and their kinds (``leg_contact_kernels.SPHERE`` or ``CAPSULE``)."""
    shapes = take_shapes(robot, KIND_OF_GEO)
    return shapes, [int(KIND_OF_GEO[int(robot.shape_type[shape])]) for shape in shapes]


def take_box_shapes(robot: newton.ModelBuilder) -> list[int]:
    """Take the robot's colliding boxes out of Newton's pipeline (:func:`take_shapes`); returns their shape indices
    in the robot."""
    return take_shapes(robot, [newton.GeoType.BOX])


class ClosedFormGroundContacts:
    """Some robot shapes' height-field contacts, in every world, written after Newton's pipeline has written the
    rest, into ``slots_per_shape`` fixed slots per shape.

    Args:
        model: the finalized model: ``worlds`` copies of a robot of ``shapes_per_robot`` shapes, then other static
            shapes (a catch plane), then the height field.
        robot_shapes: the shapes' indices in one robot.
        heights: the height field's elevations [m], ``(rows, cols)``; columns along x, rows along y.
        size_x, size_y: its extent [m], centred on the origin.
        setting: the setting that asked for them (for errors).
    """

    def __init__(
        self,
        model: newton.Model,
        worlds: int,
        shapes_per_robot: int,
        robot_shapes: list[int],
        heights: np.ndarray,
        size_x: float,
        size_y: float,
        slots_per_shape: int,
        setting: str,
    ):
        self.ground_shape = model.shape_count - 1  # after the robots' shapes (and a catch plane, if any)
        types = model.shape_type.numpy()
        if self.ground_shape < worlds * shapes_per_robot or int(types[-1]) != int(newton.GeoType.HFIELD):
            raise ConfigError(f"{setting}=closed_form needs the height field as the model's last shape")
        if not np.allclose(model.shape_transform.numpy()[-1], [0, 0, 0, 0, 0, 0, 1]):
            raise ConfigError(f"{setting}=closed_form takes a height field centred on the origin, unrotated")
        catch = self.ground_shape - 1
        has_catch = catch >= worlds * shapes_per_robot and int(types[catch]) == int(newton.GeoType.PLANE)
        self.catch_shape = catch if has_catch else -1
        self.catch_height = float(model.shape_transform.numpy()[catch][2]) if has_catch else 0.0
        device = model.device
        offsets = np.arange(worlds)[:, None] * shapes_per_robot
        shapes = (offsets + np.asarray(robot_shapes, dtype=np.int32)[None]).ravel().astype(np.int32)
        self.shapes = wp.array(shapes, dtype=int, device=device)
        self.heights = wp.array(np.ascontiguousarray(heights, dtype=np.float32), dtype=float, device=device)
        self.hx, self.hy = size_x / 2, size_y / 2
        self.slots = slots_per_shape * len(shapes)
        self.first_slot = wp.zeros(1, dtype=int, device=device)
        self.model = model
        gaps = model.shape_gap.numpy()  # Newton's rule: a contact once the surfaces are closer than the sum of the gaps
        self.contact_range = float(gaps[shapes].max() + gaps[self.ground_shape]) if len(shapes) else 0.0

    def launch(self, kernel, state: newton.State, contacts: newton.Contacts, *inputs) -> None:
        """Reserve this step's slots and launch ``kernel``, a thread per shape, on (the bodies' poses, the shapes'
        bodies, frames, sizes and margins, the shapes, ``inputs``, the height field and its half extents [m], then
        the slots and ``contacts``' arrays)."""
        m = self.model
        self.reserve(contacts)
        shapes = [state.body_q, m.shape_body, m.shape_transform, m.shape_scale, m.shape_margin, self.shapes]
        wp.launch(
            kernel,
            dim=self.shapes.shape[0],
            inputs=[*shapes, *inputs, self.heights, self.hx, self.hy, *self.slot_outputs(contacts)],
            device=m.device,
        )

    def slot_outputs(self, contacts: newton.Contacts) -> list:
        """What a closed-form kernel writes its contacts through: the first reserved slot, ``contacts``' arrays and
        its capacity."""
        return [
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
        ]

    def reserve(self, contacts: newton.Contacts) -> None:
        """Reserve this step's slots after the contacts already in ``contacts``."""
        wp.launch(
            lk.reserve_contact_slots_kernel,
            dim=1,
            inputs=[contacts.rigid_contact_count, self.slots, self.first_slot],
            device=self.model.device,
        )


class LegHeightFieldContacts(ClosedFormGroundContacts):
    """The leg shapes' height-field contacts (``robot_kinds``: what :func:`take_leg_shapes` returned beside the
    shapes); the other arguments those of :class:`ClosedFormGroundContacts`."""

    def __init__(self, model, worlds, shapes_per_robot, robot_shapes, robot_kinds, heights, size_x, size_y):
        super().__init__(
            model, worlds, shapes_per_robot, robot_shapes, heights, size_x, size_y, lk.SLOTS_PER_SHAPE,
            "env.solver.leg_contacts",
        )  # fmt: skip
        self.leg_shapes = self.shapes
        kinds = np.tile(np.asarray(robot_kinds, dtype=np.int32), worlds)
        self.leg_kinds = wp.array(kinds, dtype=int, device=model.device)

    def write(self, state: newton.State, contacts: newton.Contacts) -> None:
        """Append this step's leg contacts to ``contacts`` (after ``CollisionPipeline.collide``)."""
        self.launch(
            lk.leg_height_field_contacts_kernel, state, contacts, self.leg_kinds, self.ground_shape, self.contact_range
        )


class BoxHeightFieldContacts(ClosedFormGroundContacts):
    """The boxes' (the body's) height-field contacts (``hexnewton.sim.box_contact_kernels``), and the catch plane's
    beyond the map's edge; the arguments those of :class:`ClosedFormGroundContacts`."""

    def __init__(self, model, worlds, shapes_per_robot, robot_shapes, heights, size_x, size_y):
        super().__init__(
            model, worlds, shapes_per_robot, robot_shapes, heights, size_x, size_y, bk.SLOTS_PER_BOX,
            "env.solver.box_contacts",
        )  # fmt: skip

    def write(self, state: newton.State, contacts: newton.Contacts) -> None:
        """Append this step's box contacts to ``contacts`` (after ``CollisionPipeline.collide``)."""
        self.launch(
            bk.box_height_field_contacts_kernel, state, contacts, self.ground_shape, self.catch_shape,
            self.catch_height, self.contact_range,
        )  # fmt: skip
