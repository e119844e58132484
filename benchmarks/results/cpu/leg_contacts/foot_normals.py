"""2026-12-22, the CPU: the normals of Newton's foot contacts on rough_010 against the map's own slopes.

    python benchmarks/results/cpu/leg_contacts/foot_normals.py

A rough-trained controller (results/study/train/rough_010/centralized_s0) walks 8 envs for 200 steps with only the feet
and body colliding (env.solver.height_field_colliders=feet_and_body); every 10th step counts Newton's contacts per
touching foot and the tilt of their normals from vertical; then the tilt of every triangle of the map.
"""

import newton
import numpy as np
import warp as wp
from hexnewton.terrains import make_terrain

from hexnewton.config import load_config
from hexnewton.evaluation import evaluation_config, load_policy, run_episodes

wp.config.quiet = True
checkpoint = "results/study/train/rough_010/centralized_s0/model_157.pt"
cfg = evaluation_config(
    checkpoint, "rough_010", 8, "cpu", overrides={"env.solver.height_field_colliders": "feet_and_body"}
)
env, _, policy = load_policy(checkpoint, cfg)
sphere = int(newton.GeoType.SPHERE)
per_foot, tilt, steps = [], [], [0]


def count(_env):
    steps[0] += 1
    if steps[0] % 10:
        return
    found = env.newton_contacts
    n = int(found.rigid_contact_count.numpy()[0])
    shapes, normals = found.rigid_contact_shape1.numpy()[:n], found.rigid_contact_normal.numpy()[:n]
    feet = env.model.shape_type.numpy()[shapes] == sphere
    per_foot.extend(np.unique(shapes[feet], return_counts=True)[1])
    tilt.extend(np.degrees(np.arccos(np.clip(normals[feet, 2], -1, 1))))


run_episodes(env, policy, max_steps=200, on_step=count, progress_every=10**9)
per_foot, tilt = np.array(per_foot), np.array(tilt)
print(
    f"Newton's contacts per touching foot: mean {per_foot.mean():.2f}, how many feet had 1, 2, ... : "
    f"{np.bincount(per_foot)[1:]}"
)
print(
    "their normals' tilt from vertical [deg], percentiles 50/75/90/99: "
    f"{np.percentile(tilt, [50, 75, 90, 99]).round(1)}, "
    f"share above 10 deg: {(tilt > 10).mean():.2f}"
)
terrain_cfg = load_config(["task=hexapod_rough"]).env.terrain
terrain = make_terrain(terrain_cfg.name, dict(terrain_cfg.params), 0)
h, d = terrain.heights, terrain.cell_size
slope = np.hypot((h[:-1, 1:] - h[:-1, :-1]) / d, (h[1:, 1:] - h[:-1, 1:]) / d)
print(
    f"the map's triangles (00-10-11): tilt [deg] percentiles 50/90/99/max: "
    f"{np.percentile(np.degrees(np.arctan(slope)), [50, 90, 99, 100]).round(1)}"
)
