"""Warp kernels: closed-form contacts of the legs' spheres and capsules with a height field.

The height field is Newton's (:class:`newton.Heightfield`): ``heights[row, col]`` [m] at ``x = -hx + col * dx``,
``y = -hy + row * dy``, each cell split into the triangles (00, 10, 11) and (00, 11, 01). A foot sphere is tested
against the triangles under its bounding box by the closest point on each triangle to its centre; a capsule by the
closest points of its axis segment and each triangle. A point under the ground takes its depth and normal from the
triangle under it (not from a neighbouring triangle whose extended plane it may lie under). Contacts are written in
:class:`newton.Contacts`' convention for a robot shape against the ground (see ``hexnewton.sim.leg_contacts``), into
fixed slots, so their order never depends on thread timing.
"""

from __future__ import annotations

import warp as wp

from hexnewton.sim import kernels

SLOTS_PER_SHAPE = 2
"""Contact slots per leg shape: one for a sphere, up to two for a capsule (its closest point on each half)."""

SPHERE = wp.constant(0)
CAPSULE = wp.constant(1)


@wp.func
def closest_point_on_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> wp.vec3:
    """The point of triangle ``abc`` closest to ``p`` (Voronoi regions of vertices, edges and face)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return a + ab * (d1 / (d1 - d3))
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return a + ac * (d2 / (d2 - d6))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


@wp.func
def triangle_vertex(
    heights: wp.array2d[float], row: int, col: int, x0: float, y0: float, dx: float, dy: float
) -> wp.vec3:
    """The height field's grid point ``(row, col)`` [m]."""
    return wp.vec3(x0 + float(col) * dx, y0 + float(row) * dy, heights[row, col])


@wp.func
def ground_under(p: wp.vec3, heights: wp.array2d[float], hx: float, hy: float, dx: float, dy: float) -> wp.vec4:
    """The triangle under ``p``'s (x, y) (clamped to the height field): its unit normal and the signed distance [m]
    of ``p`` from its plane, negative below it (inside the ground)."""
    nrow = heights.shape[0]
    ncol = heights.shape[1]
    col_f = wp.clamp((p[0] + hx) / dx, 0.0, float(ncol - 1))
    row_f = wp.clamp((p[1] + hy) / dy, 0.0, float(nrow - 1))
    col = wp.min(int(col_f), ncol - 2)
    row = wp.min(int(row_f), nrow - 2)
    v00 = triangle_vertex(heights, row, col, -hx, -hy, dx, dy)
    v1 = triangle_vertex(heights, row, col + 1, -hx, -hy, dx, dy)
    v2 = triangle_vertex(heights, row + 1, col + 1, -hx, -hy, dx, dy)
    if col_f - float(col) < row_f - float(row):
        v1 = v2
        v2 = triangle_vertex(heights, row + 1, col, -hx, -hy, dx, dy)
    n = wp.normalize(wp.cross(v1 - v00, v2 - v00))
    return wp.vec4(n[0], n[1], n[2], wp.dot(p - v00, n))


@wp.func
def write_contact(
    slot: int,
    ground: int,
    shape: int,
    q: wp.vec3,
    p: wp.vec3,
    n: wp.vec3,
    X_bw: wp.transform,
    ground_margin: float,
    thickness: float,
    contact_shape0: wp.array[wp.int32],
    contact_shape1: wp.array[wp.int32],
    contact_point0: wp.array[wp.vec3],
    contact_point1: wp.array[wp.vec3],
    contact_offset0: wp.array[wp.vec3],
    contact_offset1: wp.array[wp.vec3],
    contact_normal_out: wp.array[wp.vec3],
    contact_margin0: wp.array[wp.float32],
    contact_margin1: wp.array[wp.float32],
    contact_tids: wp.array[wp.int32],
):
    """A contact of the static shape ``ground`` (point ``q`` in the world) with the robot shape ``shape`` (point ``p``
    on its core, the world frame; its surface ``thickness`` [m] beyond), normal ``n`` from the ground to the shape, in
    Newton's convention for a static shape 0: point0 in the world, point1 the core point in the body frame
    (``X_bw``: world to body), offsets along the normal by each side's thickness."""
    contact_shape0[slot] = ground
    contact_shape1[slot] = shape
    contact_point0[slot] = q
    contact_point1[slot] = wp.transform_point(X_bw, p)
    contact_normal_out[slot] = n
    contact_offset0[slot] = n * ground_margin
    contact_offset1[slot] = wp.transform_vector(X_bw, -thickness * n)
    contact_margin0[slot] = ground_margin
    contact_margin1[slot] = thickness
    contact_tids[slot] = 0


@wp.kernel
def leg_height_field_contacts_kernel(
    body_q: wp.array[wp.transform],
    shape_body: wp.array[int],
    shape_transform: wp.array[wp.transform],
    shape_scale: wp.array[wp.vec3],
    shape_margin: wp.array[float],
    leg_shapes: wp.array[int],
    leg_shape_kind: wp.array[int],
    ground_shape: int,
    contact_range: float,
    heights: wp.array2d[float],
    hx: float,
    hy: float,
    first_slot: wp.array[int],
    # newton.Contacts
    contact_shape0: wp.array[wp.int32],
    contact_shape1: wp.array[wp.int32],
    contact_point0: wp.array[wp.vec3],
    contact_point1: wp.array[wp.vec3],
    contact_offset0: wp.array[wp.vec3],
    contact_offset1: wp.array[wp.vec3],
    contact_normal_out: wp.array[wp.vec3],
    contact_margin0: wp.array[wp.float32],
    contact_margin1: wp.array[wp.float32],
    contact_tids: wp.array[wp.int32],
    contact_max: int,
):
    """One thread per leg shape: its contacts with the height field, in slots ``first_slot[0] + SLOTS_PER_SHAPE *
    thread + k``; a slot left empty gets shape -1, which the solver skips."""
    tid = wp.tid()
    shape = leg_shapes[tid]
    body = shape_body[shape]
    X_ws = wp.transform_multiply(body_q[body], shape_transform[shape])
    radius = shape_scale[shape][0]
    half_height = float(0.0)
    if leg_shape_kind[tid] == CAPSULE:
        half_height = shape_scale[shape][1]
    # the capsule's axis is its local z; a sphere is a capsule of no length
    a = wp.transform_point(X_ws, wp.vec3(0.0, 0.0, -half_height))
    b = wp.transform_point(X_ws, wp.vec3(0.0, 0.0, half_height))
    surfaces = radius + shape_margin[shape] + shape_margin[ground_shape]  # core point to the ground's surface [m]
    reach = surfaces + contact_range  # contact_range: the widest separation of the surfaces reported [m]

    nrow = heights.shape[0]
    ncol = heights.shape[1]
    dx = 2.0 * hx / float(ncol - 1)
    dy = 2.0 * hy / float(nrow - 1)
    col_begin = wp.max(int(wp.floor((wp.min(a[0], b[0]) - reach + hx) / dx)), 0)
    col_end = wp.min(int(wp.floor((wp.max(a[0], b[0]) + reach + hx) / dx)), ncol - 2)
    row_begin = wp.max(int(wp.floor((wp.min(a[1], b[1]) - reach + hy) / dy)), 0)
    row_end = wp.min(int(wp.floor((wp.max(a[1], b[1]) + reach + hy) / dy)), nrow - 2)

    # the closest contact on each half of the axis (a sphere has only the first): separation of the surfaces [m]
    best_sep = wp.vec2(1.0e10, 1.0e10)
    best_p0 = wp.vec3(0.0)
    best_q0 = wp.vec3(0.0)
    best_n0 = wp.vec3(0.0, 0.0, 1.0)
    best_p1 = wp.vec3(0.0)
    best_q1 = wp.vec3(0.0)
    best_n1 = wp.vec3(0.0, 0.0, 1.0)
    lowest = wp.min(a[2], b[2]) - reach
    # the ends' ground below them does not depend on the triangle tested
    under_a = ground_under(a, heights, hx, hy, dx, dy)
    under_b = ground_under(b, heights, hx, hy, dx, dy)
    for row in range(row_begin, row_end + 1):
        for col in range(col_begin, col_end + 1):
            v00 = triangle_vertex(heights, row, col, -hx, -hy, dx, dy)
            v10 = triangle_vertex(heights, row, col + 1, -hx, -hy, dx, dy)
            v11 = triangle_vertex(heights, row + 1, col + 1, -hx, -hy, dx, dy)
            v01 = triangle_vertex(heights, row + 1, col, -hx, -hy, dx, dy)
            if lowest > wp.max(wp.max(v00[2], v10[2]), wp.max(v11[2], v01[2])):
                continue  # the shape is higher above every point of this cell than it can reach
            for sub in range(2):
                v1 = v10
                v2 = v11
                if sub == 1:
                    v1 = v11
                    v2 = v01
                # candidate pairs of the axis and the triangle: each end and its closest point on the triangle, and the
                # axis against each edge; a sphere has one, its centre
                candidates = 5
                if half_height == 0.0:
                    candidates = 1
                for c in range(candidates):
                    s = float(0.0)
                    p = a
                    under = under_a
                    q = wp.vec3(0.0)
                    if c < 2:
                        if c == 1:
                            s = 1.0
                            p = b
                            under = under_b
                        q = closest_point_on_triangle(p, v00, v1, v2)
                    else:
                        e0 = v00
                        e1 = v1
                        if c == 3:
                            e0 = v1
                            e1 = v2
                        elif c == 4:
                            e0 = v2
                            e1 = v00
                        st = kernels.closest_segment_parameters(a, b, e0, e1)
                        s = st[0]
                        q = e0 + (e1 - e0) * st[1]
                        p = a + (b - a) * s
                        under = ground_under(p, heights, hx, hy, dx, dy)
                    # outside the ground the distance to this triangle's closest point; inside it (under the surface
                    # within the map's extent) the depth below the triangle under p, whose plane is then the nearest
                    # surface (gentle slopes). Beyond the edge nothing is under the surface: a leg falling past the
                    # edge, below its height, only touches the edge itself
                    n = wp.vec3(under[0], under[1], under[2])
                    separation = under[3] - surfaces
                    # how far inside the map's side walls p is (negative: beyond them)
                    wall_x = hx - wp.abs(p[0])
                    wall_y = hy - wp.abs(p[1])
                    if under[3] < 0.0 and wall_x >= 0.0 and wall_y >= 0.0:
                        q = p - n * under[3]
                        if wp.min(wall_x, wall_y) < -under[3]:
                            # nearer a side wall than the surface (a leg pushed into the map's side from beside it):
                            # out through the wall, horizontally
                            if wall_x <= wall_y:
                                n = wp.vec3(wp.sign(p[0]), 0.0, 0.0)
                                q = wp.vec3(wp.sign(p[0]) * hx, p[1], p[2])
                            else:
                                n = wp.vec3(0.0, wp.sign(p[1]), 0.0)
                                q = wp.vec3(p[0], wp.sign(p[1]) * hy, p[2])
                            separation = -wp.min(wall_x, wall_y) - surfaces
                    else:
                        gap = wp.length(p - q)
                        separation = gap - surfaces
                        if gap > 1.0e-7:
                            n = (p - q) / gap
                    if s <= 0.5:
                        if separation < best_sep[0]:
                            best_sep[0] = separation
                            best_p0 = p
                            best_q0 = q
                            best_n0 = n
                    elif separation < best_sep[1]:
                        best_sep[1] = separation
                        best_p1 = p
                        best_q1 = q
                        best_n1 = n
    X_bw = wp.transform_inverse(body_q[body])
    thickness = radius + shape_margin[shape]
    for k in range(SLOTS_PER_SHAPE):
        slot = first_slot[0] + SLOTS_PER_SHAPE * tid + k
        if slot >= contact_max:
            return
        sep = best_sep[k]
        p = best_p0
        q = best_q0
        n = best_n0
        if k == 1:
            p = best_p1
            q = best_q1
            n = best_n1
        if sep > contact_range or (k == 1 and half_height == 0.0):
            contact_shape0[slot] = -1
            contact_shape1[slot] = -1
            continue
        write_contact(
            slot, ground_shape, shape, q, p, n, X_bw, shape_margin[ground_shape], thickness,
            contact_shape0, contact_shape1, contact_point0, contact_point1, contact_offset0, contact_offset1,
            contact_normal_out, contact_margin0, contact_margin1, contact_tids,
        )  # fmt: skip


@wp.kernel
def reserve_contact_slots_kernel(contact_count: wp.array[wp.int32], slots: int, first_slot: wp.array[int]):
    """Reserve ``slots`` contact slots after the ones the collision pipeline wrote (one thread)."""
    first_slot[0] = contact_count[0]
    contact_count[0] = contact_count[0] + slots
