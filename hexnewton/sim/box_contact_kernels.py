"""Warp kernel: closed-form contacts of the robot's boxes (the body) with a height field.

A box touches a piecewise-planar ground where one of its corners goes below the ground's surface, or where a grid
point of the height field (a peak) comes into the box. So each of its 8 corners is tested against the triangle under
it (depth and normal from that triangle, as a leg point under the ground is in ``leg_contact_kernels``), and each
grid point under the box against the box (depth to the box's nearest face, normal along that face's normal); the
corners each have a slot of their own, the grid points the VERTEX_SLOTS deepest. A box edge across a ridge between
two grid points, touching neither a corner nor a point, is not found. Beyond the map's edge the corners meet the
catch plane, if there is one. Contacts are written in :class:`newton.Contacts`' convention for a robot shape against
the ground, into fixed slots, as the legs' are.
"""

from __future__ import annotations

import warp as wp

from hexnewton.sim.leg_contact_kernels import ground_under, triangle_vertex, write_contact

CORNER_SLOTS = 8
VERTEX_SLOTS = 4
SLOTS_PER_BOX = CORNER_SLOTS + VERTEX_SLOTS
"""Contact slots per box: one per corner, then the deepest grid points inside it."""


@wp.kernel
def box_height_field_contacts_kernel(
    body_q: wp.array[wp.transform],
    shape_body: wp.array[int],
    shape_transform: wp.array[wp.transform],
    shape_scale: wp.array[wp.vec3],
    shape_margin: wp.array[float],
    box_shapes: wp.array[int],
    ground_shape: int,
    catch_shape: int,
    catch_height: float,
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
    """One thread per box: its contacts with the height field (and the catch plane, ``catch_shape`` >= 0, at
    ``catch_height`` [m]) in slots ``first_slot[0] + SLOTS_PER_BOX * thread + k``; an empty slot gets shape -1."""
    tid = wp.tid()
    shape = box_shapes[tid]
    body = shape_body[shape]
    X_ws = wp.transform_multiply(body_q[body], shape_transform[shape])
    X_sw = wp.transform_inverse(X_ws)
    X_bw = wp.transform_inverse(body_q[body])
    half = shape_scale[shape]  # [m] half extents
    box_margin = shape_margin[shape]
    ground_margin = shape_margin[ground_shape]
    surfaces = box_margin + ground_margin  # [m] the surfaces' thickness beyond the box's core and the ground's
    reach = surfaces + contact_range
    base = first_slot[0] + SLOTS_PER_BOX * tid
    nrow = heights.shape[0]
    ncol = heights.shape[1]
    dx = 2.0 * hx / float(ncol - 1)
    dy = 2.0 * hy / float(nrow - 1)

    # the corners: each against the triangle under it, or the catch plane beyond the map's edge
    lo = wp.vec3(1.0e10)
    hi = wp.vec3(-1.0e10)
    for k in range(CORNER_SLOTS):
        slot = base + k
        sx = float(2 * (k % 2) - 1)
        sy = float(2 * ((k // 2) % 2) - 1)
        sz = float(2 * (k // 4) - 1)
        p = wp.transform_point(X_ws, wp.vec3(sx * half[0], sy * half[1], sz * half[2]))
        lo = wp.min(lo, p)
        hi = wp.max(hi, p)
        if slot >= contact_max:
            continue
        contact_shape0[slot] = -1
        contact_shape1[slot] = -1
        if wp.abs(p[0]) <= hx and wp.abs(p[1]) <= hy:
            under = ground_under(p, heights, hx, hy, dx, dy)
            if under[3] - surfaces < contact_range:
                n = wp.vec3(under[0], under[1], under[2])
                write_contact(
                    slot, ground_shape, shape, p - n * under[3], p, n, X_bw, ground_margin, box_margin,
                    contact_shape0, contact_shape1, contact_point0, contact_point1, contact_offset0, contact_offset1,
                    contact_normal_out, contact_margin0, contact_margin1, contact_tids,
                )  # fmt: skip
        elif catch_shape >= 0:
            catch_margin = shape_margin[catch_shape]
            if p[2] - catch_height - box_margin - catch_margin < contact_range:
                up = wp.vec3(0.0, 0.0, 1.0)
                write_contact(
                    slot, catch_shape, shape, wp.vec3(p[0], p[1], catch_height), p, up, X_bw, catch_margin,
                    box_margin, contact_shape0, contact_shape1, contact_point0, contact_point1, contact_offset0,
                    contact_offset1, contact_normal_out, contact_margin0, contact_margin1, contact_tids,
                )  # fmt: skip

    # the grid points under the box that come within reach of it: the deepest VERTEX_SLOTS
    best_sep = wp.vec4(1.0e10)
    best_row = wp.vec4i(-1)
    best_col = wp.vec4i(-1)
    col_begin = wp.max(int(wp.ceil((lo[0] - reach + hx) / dx)), 0)
    col_end = wp.min(int(wp.floor((hi[0] + reach + hx) / dx)), ncol - 1)
    row_begin = wp.max(int(wp.ceil((lo[1] - reach + hy) / dy)), 0)
    row_end = wp.min(int(wp.floor((hi[1] + reach + hy) / dy)), nrow - 1)
    for row in range(row_begin, row_end + 1):
        for col in range(col_begin, col_end + 1):
            if heights[row, col] < lo[2] - reach:
                continue  # below every point of the box
            v = wp.transform_point(X_sw, triangle_vertex(heights, row, col, -hx, -hy, dx, dy))
            # the point's depth inside the box through each face [m]; the shallowest face is the way out
            depth = wp.vec3(half[0] - wp.abs(v[0]), half[1] - wp.abs(v[1]), half[2] - wp.abs(v[2]))
            shallowest = wp.min(wp.min(depth[0], depth[1]), depth[2])
            outside = int(depth[0] < 0.0) + int(depth[1] < 0.0) + int(depth[2] < 0.0)
            if outside > 1 or shallowest < -reach:
                continue  # beside an edge or corner of the box (its corners find that), or out of reach of a face
            separation = -shallowest - surfaces
            if separation >= best_sep[VERTEX_SLOTS - 1]:
                continue
            # insert, keeping the deepest first
            j = VERTEX_SLOTS - 1
            while j > 0 and separation < best_sep[j - 1]:
                best_sep[j] = best_sep[j - 1]
                best_row[j] = best_row[j - 1]
                best_col[j] = best_col[j - 1]
                j -= 1
            best_sep[j] = separation
            best_row[j] = row
            best_col[j] = col
    for k in range(VERTEX_SLOTS):
        slot = base + CORNER_SLOTS + k
        if slot >= contact_max:
            return
        contact_shape0[slot] = -1
        contact_shape1[slot] = -1
        if best_row[k] < 0:
            continue
        q = triangle_vertex(heights, best_row[k], best_col[k], -hx, -hy, dx, dy)
        v = wp.transform_point(X_sw, q)
        depth = wp.vec3(half[0] - wp.abs(v[0]), half[1] - wp.abs(v[1]), half[2] - wp.abs(v[2]))
        axis = 2
        if depth[0] <= depth[1] and depth[0] <= depth[2]:
            axis = 0
        elif depth[1] <= depth[2]:
            axis = 1
        face = wp.vec3(v[0], v[1], v[2])
        face[axis] = wp.sign(v[axis]) * half[axis]  # the point on the nearest face, the box's frame
        out = wp.vec3(0.0, 0.0, 0.0)
        out[axis] = wp.sign(v[axis])
        n = -wp.transform_vector(X_ws, out)  # from the ground into the box, against that face's outward normal
        write_contact(
            slot, ground_shape, shape, q, wp.transform_point(X_ws, face), n, X_bw, ground_margin, box_margin,
            contact_shape0, contact_shape1, contact_point0, contact_point1, contact_offset0, contact_offset1,
            contact_normal_out, contact_margin0, contact_margin1, contact_tids,
        )  # fmt: skip
