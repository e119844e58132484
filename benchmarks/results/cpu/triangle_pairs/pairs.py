"""Which robot shapes make Newton's height-field triangle pairs and contacts under a walking controller.

    python benchmarks/results/cpu/triangle_pairs/pairs.py <checkpoint> <terrain> [key=value ...]

16 envs from the evaluation's starts; from control step 50 to 200, every 5th step, the last physics step's triangle
pairs (Newton's narrow phase: one GJK/MPR test each) and contacts, counted per shape kind and averaged per env.
"""

import collections
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
import newton  # noqa: E402

from hexnewton.evaluation import evaluation_config, load_policy, run_episodes  # noqa: E402

checkpoint, terrain, *overrides = sys.argv[1:]
cfg = evaluation_config(checkpoint, terrain, 16, "cpu", overrides=dict(o.split("=", 1) for o in overrides))
env, _runner, policy = load_policy(checkpoint, cfg)
model = env.model
body_labels = [label.split("/")[-1] for label in model.body_label]
kind_names = {
    int(newton.GeoType.SPHERE): "sphere",
    int(newton.GeoType.CAPSULE): "capsule",
    int(newton.GeoType.BOX): "box",
}
kinds = [
    ("ground" if b < 0 else body_labels[b].split("_", 1)[-1] + " " + kind_names.get(int(t), str(int(t))))
    for b, t in zip(model.shape_body.numpy(), model.shape_type.numpy())
]
pairs, contacts, samples, step = collections.Counter(), collections.Counter(), 0, 0


def on_step(_env):
    global samples, step
    step += 1
    if step < 50 or step % 5:
        return
    narrow = env.collision_pipeline.narrow_phase
    count = int(narrow.triangle_pairs_count.numpy()[0])
    pairs.update(kinds[s] for s in narrow.triangle_pairs.numpy()[:count, 1])
    n = int(env.newton_contacts.rigid_contact_count.numpy()[0])
    for shapes in (env.newton_contacts.rigid_contact_shape0, env.newton_contacts.rigid_contact_shape1):
        contacts.update(kinds[s] for s in shapes.numpy()[:n] if kinds[s] != "ground")
    samples += 1


run_episodes(env, policy, on_step=on_step, max_steps=200)
per = samples * env.num_envs
print(f"{checkpoint} on {terrain} {' '.join(overrides)}: {samples} samples x {env.num_envs} envs")
print("shape kind | triangle pairs per env | contacts per env")
for kind in sorted(set(pairs) | set(contacts), key=lambda k: -pairs[k]):
    print(f"{kind} | {pairs[kind] / per:.2f} | {contacts[kind] / per:.2f}")
print(f"all | {sum(pairs.values()) / per:.2f} | {sum(contacts.values()) / per:.2f}")
