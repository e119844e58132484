"""The benchmarks behind docs/PERFORMANCE.md: simulation, training, many learners, the study's layout, the PPO
update, the policy, leg layers, determinism and profiles, each a JSON record (``scripts/benchmark.py`` is its
command line)."""

from __future__ import annotations

import collections
import gzip
import json
import math
import re
import shutil
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import torch

from hexnewton.cli import package_versions, parse_options
from hexnewton.config import CONFIG_KEYS, device_name, load_config, resolve_device
from hexnewton.errors import ConfigError
from hexnewton.study.options import BENCHMARK_OPTIONS


def synchronize(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def seconds_per_call(fn, repeats: int, device: str, warm_up: int) -> float:
    """Wall-clock seconds per call of ``fn`` over ``repeats`` calls after ``warm_up`` untimed ones, the device's
    queued work included."""
    for _ in range(warm_up):
        fn()
    synchronize(device)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    synchronize(device)
    return (time.perf_counter() - start) / repeats


def device_memory_used(device: str) -> int:
    """Bytes in use on the whole GPU (Warp's and torch's allocations alike); 0 on the CPU."""
    if not device.startswith("cuda"):
        return 0
    torch.cuda.synchronize()
    free, total = torch.cuda.mem_get_info(torch.device(device))
    return total - free


def bench_sim(cfg, num_envs: int, steps: int, device: str) -> dict:
    import warp as wp

    from hexnewton.sim.env import HexapodEnv

    baseline = device_memory_used(device)
    start = time.perf_counter()
    env = HexapodEnv(cfg.env, num_envs, device=device, seed=0)
    record = measure_sim(env, cfg, steps, device, start, baseline)
    del env
    wp.synchronize()
    return record


def step_random_torques(env, actions: torch.Tensor, steps: int) -> None:
    """``steps`` control steps of ``env`` with actions drawn uniformly in [-1, 1] into ``actions`` (the same draws
    each call: a generator seeded 0)."""
    generator = torch.Generator(device=env.device).manual_seed(0)
    for _ in range(steps):
        actions.uniform_(-1.0, 1.0, generator=generator)
        env.step(actions)


def measure_sim(env, cfg, steps: int, device: str, built_from: float, baseline: int) -> dict:
    """Simulation alone on ``env`` (random actions); ``built_from`` (perf_counter) and ``baseline`` (device
    memory) were read before the environment was built, so compile and memory include the build."""
    num_envs = env.num_envs
    actions = torch.zeros(num_envs, env.num_actions, device=env.device)
    env.step(actions)
    synchronize(device)
    compile_s = time.perf_counter() - built_from
    start = time.perf_counter()
    step_random_torques(env, actions, steps)
    synchronize(device)
    elapsed = time.perf_counter() - start
    guarded = env.pop_guard_count()
    stats = env.pop_episode_stats().sum(0)
    contacts = cell_pairs = None  # Newton's pipeline on a height field: what its last physics step found, per env
    if env.collision_pipeline is not None:
        written = int(env.newton_contacts.rigid_contact_count.numpy()[0])  # closed-form leg contacts leave empty slots
        contacts = int((env.newton_contacts.rigid_contact_shape0.numpy()[:written] >= 0).sum()) / num_envs
        pairs = env.collision_pipeline.narrow_phase.triangle_pairs_count  # None: no shape meets the map in it
        cell_pairs = (int(pairs.numpy()[0]) if pairs is not None else 0) / num_envs
    return {
        "mode": "sim",
        "num_envs": num_envs,
        "substeps": cfg.env.decimation,
        "physics_dt": cfg.env.physics_dt,
        "action_mode": cfg.env.action_mode,
        "terrain": cfg.env.terrain.name,
        "steps": steps,
        "env_steps_per_s": num_envs * steps / elapsed,
        "physics_steps_per_s": num_envs * steps * cfg.env.decimation / elapsed,
        "compile_s": compile_s,
        "build_parts_s": env.build_seconds,  # of the build: scene, buffers, the drop's settling, the capture
        "cuda_graph": env.graph is not None,
        "episodes_ended": float(stats[0]),
        "guarded_resets": guarded,
        "contacts_overflowed": env.contacts_overflowed(),
        "newton_contacts_per_env_last_step": contacts,
        "height_field_cell_pairs_per_env_last_step": cell_pairs,
        "gpu_memory_bytes_per_env": (device_memory_used(device) - baseline) / num_envs
        if device.startswith("cuda")
        else None,
    }


class LaunchCounter:
    """Counts Warp's launches while active (a context manager): kernels (``wp.launch``), tiled kernels
    (``wp.launch_tiled``), copies (``wp.copy``) and memsets (``array.zero_``, ``array.fill_``), each kernel by name
    and the kernels by the package that defines them (``mujoco_warp``, ``newton``, ``hexnewton``). Run eagerly (no
    graph capture), they are the nodes a captured step holds, its solver loops unrolled to the iterations they ran.
    A launch over no threads, or a copy or memset of no elements, launches nothing (Warp returns
    at once): those are counted apart, as ``empty``."""

    KINDS = {"launch": "kernel", "launch_tiled": "tiled_kernel", "copy": "copy"}

    def __init__(self):
        self.kinds = collections.Counter()
        self.kernels = collections.Counter()
        self.packages = collections.Counter()
        self._saved: list[tuple[object, str, object]] = []

    @staticmethod
    def _threads(args: tuple, kwargs: dict) -> int:
        """The threads a ``wp.launch``/``wp.launch_tiled`` call asks for: the product of its ``dim``."""
        dim = kwargs["dim"] if "dim" in kwargs else args[1]
        return math.prod(dim) if isinstance(dim, (tuple, list)) else int(dim)

    def _counting(self, function, kind: str):
        def counted(*args, **kwargs):
            if kind == "copy":
                dest = args[0] if args else kwargs["dest"]
                src = args[1] if len(args) > 1 else kwargs["src"]
                empty = dest.size == 0 or src.size == 0
            else:
                empty = self._threads(args, kwargs) == 0
            self.kinds["empty" if empty else kind] += 1
            if kind != "copy" and not empty:
                kernel = args[0] if args else kwargs.get("kernel")
                self.kernels[getattr(kernel, "key", str(kernel))] += 1
                self.packages[getattr(getattr(kernel, "func", None), "__module__", "?").split(".")[0]] += 1
            return function(*args, **kwargs)

        return counted

    def __enter__(self):
        import warp as wp

        for name, kind in self.KINDS.items():
            self._saved.append((wp, name, getattr(wp, name)))
            setattr(wp, name, self._counting(getattr(wp, name), kind))
        for name in ("zero_", "fill_"):
            method = getattr(wp.array, name)
            self._saved.append((wp.array, name, method))

            def counted(array, *args, _method=method, **kwargs):
                self.kinds["memset" if array.size else "empty"] += 1
                return _method(array, *args, **kwargs)

            setattr(wp.array, name, counted)
        return self

    def __exit__(self, *exc):
        for owner, name, original in reversed(self._saved):
            setattr(owner, name, original)
        self._saved.clear()


def bench_launches(cfg, num_envs: int, steps: int, device: str, top: int = 15) -> dict:
    """Warp launches per control step of ``cfg``'s simulation (random actions, the step run eagerly:
    :class:`LaunchCounter`), by kind and the ``top`` kernels by count. On a GPU a captured control step replays
    these as dependent graph nodes, so at few worlds their count, not the worlds' arithmetic, sets its time."""
    from hexnewton.sim.env import HexapodEnv

    if cfg.env.solver.use_cuda_graph:
        raise ConfigError("mode=launches counts an eager step: add env.solver.use_cuda_graph=false")
    env = HexapodEnv(cfg.env, num_envs, device=device, seed=0)
    actions = torch.zeros(num_envs, env.num_actions, device=env.device)
    for _ in range(3):  # lazy buffers, first-step branches
        env.step(actions)
    with LaunchCounter() as counter:
        step_random_torques(env, actions, steps)
    per_step = {kind: counter.kinds[kind] / steps for kind in ("kernel", "tiled_kernel", "memset", "copy")}
    total = sum(per_step.values())
    empty = counter.kinds["empty"] / steps
    return {
        "mode": "launches",
        "num_envs": num_envs,
        "substeps": cfg.env.decimation,
        "steps": steps,
        "solver": cfg.env.solver.solver,
        "solver_iterations_cap": cfg.env.solver.iterations,
        "launches_per_control_step": total,
        "launches_per_physics_step": total / cfg.env.decimation,
        "by_kind_per_control_step": per_step,
        "empty_calls_per_control_step": empty,
        "kernels_per_control_step": {name: n / steps for name, n in counter.kernels.most_common(top)},
        "kernels_per_control_step_by_package": {name: n / steps for name, n in counter.packages.most_common()},
    }


PERTURBATIONS_MEASURED = {
    "off": [],
    "push": ["env.perturb.push_impulse=1.0"],
    "locked_leg": ["env.perturb.failed_leg=0", "env.perturb.failed_leg_mode=locked"],
    "weakness_and_delay": ["env.perturb.leg_torque_scale=[0.5,1,1,1,1,1]", "env.perturb.action_delay=2"],
    "obs_noise": ["env.perturb.obs_noise.segment_positions=0.01", "env.perturb.obs_noise.orientation=0.01"],
    "mass_and_friction": ["env.perturb.body_mass_scale=[1,2]", "env.perturb.friction=[0.2,1.5]"],
}
"""``mode=perturbations``: what each record turns on (config overrides); then all of them at once."""


def bench_perturbations(base: list[str], task: str, num_envs: int, steps: int, device: str) -> list[dict]:
    """The simulation alone (:func:`bench_sim`) with the perturbations off, each set of them on, and all on; each
    record with its cost per control step relative to all off (``cost_vs_off``: 0.05 is 5 % slower)."""
    variants = {**PERTURBATIONS_MEASURED, "all": [o for group in PERTURBATIONS_MEASURED.values() for o in group]}
    records, off = [], None
    for name, overrides in variants.items():
        record = bench_sim(load_config([*base, *overrides], task=task), num_envs, steps, device)
        off = off or record["env_steps_per_s"]
        records.append(
            {
                **record,
                "mode": "perturbations",
                "perturbations": name,
                "cost_vs_off": off / record["env_steps_per_s"] - 1,
            }
        )
    return records


def bench_robustness(study: str, perturbations: str | None, episodes: int, steps: int | None, device: str) -> dict:
    """The robustness grid of a study's controllers (``scripts/robustness.py``) from nothing evaluated, in a
    temporary directory: its wall time, kernel compilation included, and its size."""
    import csv
    import tempfile

    from hexnewton.study import robustness

    with tempfile.TemporaryDirectory() as tmp:
        argv = [f"study={study}", f"out={tmp}", f"episodes={episodes}", f"device={device}"]
        argv += [f"perturbations={perturbations}"] if perturbations else []
        argv += [f"steps={steps}"] if steps else []
        args = robustness.grid_args(argv)
        started = time.perf_counter()
        summary = robustness.run_grid(args)
        seconds = time.perf_counter() - started
        with open(summary) as f:
            rows = list(csv.DictReader(f))
    levels = {(r["perturbation"], r["level"]) for r in rows}
    return {
        "mode": "robustness",
        "study": study,
        "perturbations": args["perturbations"],
        "levels": len(levels),
        "controllers": len({r["controller"] for r in rows}),
        "episodes_per_cell": episodes,
        "episodes": sum(int(r["episodes"]) for r in rows),
        "envs_per_simulator": args["envs_per_simulator"],
        "seconds": seconds,
        "episodes_per_s": sum(int(r["episodes"]) for r in rows) / seconds,
    }


def bench_evaluation(study: str, terrain: str, episodes: int, steps: int, device: str) -> dict:
    """The study's evaluation on ``terrain`` as ``scripts/study.py`` runs it: every controller of ``study`` x
    ``episodes`` episodes in one simulator, on the study profile's ground for that terrain, actions sampled where the
    study samples them. ``steps`` control steps of the whole loop (:func:`~hexnewton.evaluation.episodes.run_episodes`)
    timed after as many untimed ones (compilation and capture), then the controllers' actions alone and the
    simulation step alone, each per control step; and the torch operations of one policy call."""
    from torch.profiler import profile

    from hexnewton.evaluation.episodes import run_episodes, side_by_side
    from hexnewton.study.protocol import evaluation_ground
    from hexnewton.study.robustness import study_controllers

    settings = json.loads((Path(study) / "study.json").read_text())["settings"]
    controllers = study_controllers(Path(study), None)
    ground = evaluation_ground(
        settings.get("profile", "scaled"), terrain, settings.get("swap", []), settings.get("overrides")
    )
    stochastic = bool(settings.get("stochastic_evaluation", False))
    started = time.perf_counter()
    env, policy = side_by_side(
        [c["checkpoint"] for c in controllers], terrain, episodes, device, settings["eval_joint_noise"], ground
    )
    build_s = time.perf_counter() - started
    timings = []
    for _ in range(2):  # the first compiles and captures
        synchronize(device)
        started = time.perf_counter()
        run_episodes(env, policy, stochastic=stochastic, max_steps=steps, progress_every=0)
        synchronize(device)
        timings.append((time.perf_counter() - started) / steps)
    obs = env.get_observations()

    def act():
        return policy(obs, stochastic_output=True) if stochastic else policy(obs)

    with torch.inference_mode():
        policy_s = seconds_per_call(act, steps, device, warm_up=2)
        actions = act()
        sim_s = seconds_per_call(lambda: env.step(actions), steps, device, warm_up=1)
        with profile() as prof:
            act()
    ops = [e for e in prof.events() if e.name.startswith("aten::")]
    return {
        "mode": "evaluation",
        "study": str(study),
        "eval_terrain": terrain,
        "controllers": len(controllers),
        "episodes_per_controller": episodes,
        "worlds": env.num_envs,
        "stochastic": stochastic,
        "steps": steps,
        "build_s": build_s,  # the simulator and the controllers
        "build_parts_s": env.build_seconds,  # the simulator's: scene, buffers, the drop's settling, the capture
        "first_loop_s_per_step": timings[0],
        "loop_s_per_step": timings[1],
        "policy_s_per_step": policy_s,
        "sim_s_per_step": sim_s,
        # the whole terrain at this pace: every episode runs to its end (the loop stops when all have ended)
        "episode_length_s": timings[1] * env.max_episode_length,
        "policy_torch_ops": len(ops),
        "policy_torch_ops_top_level": sum(1 for e in ops if e.cpu_parent is None),
    }


def bench_differentiable(
    cfg, num_envs: int, horizon: int, device: str, recorded: bool = True, keep_states: bool = True
) -> dict:
    """The differentiable robot (``hexnewton.sim.differentiable``) standing on the ground under random torques:
    ``horizon`` control steps forward alone, then forward and backward (the gradient of the base's progress with
    respect to every action), and the memory the backward pass keeps per env and control step: on CUDA the device's
    memory in use while the graph is held, on any device the bytes of the tensors torch saves for it. ``recorded``:
    each control step's passes replayed from one recording (``DifferentiableCfg.use_graph``), else launched kernel
    by kernel; ``keep_states``: ``DifferentiableCfg.keep_substep_states``."""
    from hexnewton.rl.shac import saved_bytes
    from hexnewton.sim.differentiable import DifferentiableCfg, DifferentiableHexapod, base_progress

    sim = DifferentiableHexapod(
        cfg.env, num_envs, device=device, cfg=DifferentiableCfg(use_graph=recorded, keep_substep_states=keep_states)
    )
    q0, qd0 = sim.initial_state()
    generator = torch.Generator(device=q0.device).manual_seed(0)
    actions = (torch.rand(horizon, num_envs, 18, generator=generator, device=q0.device) * 2 - 1) * 0.5

    def rollout(a: torch.Tensor, steps: int = horizon) -> torch.Tensor:
        q, qd = q0, qd0
        for t in range(steps):
            q, qd, _, _ = sim.step(q, qd, a[t])
        return base_progress(q0, q).sum()

    def timed(fn):
        """(seconds, what ``fn`` returned), the device's queue drained before and after."""
        synchronize(device)
        start = time.perf_counter()
        value = fn()
        synchronize(device)
        return time.perf_counter() - start, value

    def forward_and_backward() -> int:
        loss = rollout(leaf)
        kept = device_memory_used(device) - before  # what the graph keeps until backward
        loss.backward()
        return kept

    def counted_forward_and_backward() -> int:
        loss, saved = saved_bytes(lambda: rollout(leaf))  # the tensors torch keeps for the backward pass
        loss.backward()
        return saved

    leaf = actions.clone().requires_grad_(True)
    compile_s, saved = timed(counted_forward_and_backward)  # kernels compiled, both ways; untimed otherwise
    with torch.no_grad():
        rollout(actions, steps=min(horizon, 2))  # the forward pass without kept states: its first run and recording
        forward_s, _ = timed(lambda: rollout(actions))
    before = device_memory_used(device)
    leaf.grad = None
    both_s, graph_bytes = timed(forward_and_backward)
    env_steps = num_envs * horizon
    kernels = kernel_times(lambda: rollout(actions[:1].clone().requires_grad_(True), steps=1).backward(), device)
    return {
        "mode": "differentiable",
        "num_envs": num_envs,
        "horizon": horizon,
        "substeps_per_control_step": sim.substeps,
        "recorded": sim.cfg.use_graph,  # false also where recording was asked for and failed (a warning says why)
        "keep_substep_states": keep_states,
        "compile_s": compile_s,
        "forward_s": forward_s,
        "forward_backward_s": both_s,
        "backward_over_forward": both_s / forward_s,
        "forward_env_steps_per_s": env_steps / forward_s,
        "forward_backward_env_steps_per_s": env_steps / both_s,
        "graph_bytes_per_env_step": graph_bytes / env_steps if device.startswith("cuda") else None,
        "autograd_saved_bytes_per_env_step": saved / env_steps,
        "gradient_finite": bool(torch.isfinite(leaf.grad).all()),
        **kernels,
    }


def kernel_times(fn, device: str, top: int = 8) -> dict:
    """On CUDA: ``fn`` once under Warp's activity timing, the wall-clock seconds against the seconds the GPU spent
    in kernels (much less: the launches are the cost; about equal: the kernels are) and the ``top`` kernels by their
    time (a recorded graph counts as one activity). Elsewhere nothing."""
    if not device.startswith("cuda"):
        return {}
    import warp as wp

    synchronize(device)
    try:
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_GRAPH)
        start = time.perf_counter()
        fn()
        results = wp.timing_end()
        wall = time.perf_counter() - start
    except RuntimeError as error:  # the timing is an addition to the record: its failure is noted, not raised
        return {"one_step_timing_error": str(error)}
    totals: dict[str, list[float]] = {}
    for r in results:
        entry = totals.setdefault(r.name, [0, 0.0])
        entry[0] += 1
        entry[1] += r.elapsed / 1000.0  # ms -> s
    ranked = sorted(totals.items(), key=lambda item: -item[1][1])[:top]
    return {
        "one_step_wall_s": wall,
        "one_step_gpu_kernel_s": sum(t for _, t in totals.values()),
        "one_step_launches": sum(n for n, _ in totals.values()),
        "one_step_top_kernels": [{"name": name, "launches": n, "s": t} for name, (n, t) in ranked],
    }


def bench_walking_gap(checkpoint: str, steps: int, device: str) -> dict:
    """A trained controller's deterministic walk on flat ground, ``steps`` control steps from standing, in the
    MuJoCo Warp environment and on the differentiable robot: how far each base went [m] along +x."""
    from tensordict import TensorDict

    from hexnewton.evaluation.episodes import config_from_checkpoint, load_actor
    from hexnewton.sim.differentiable import DifferentiableHexapod, rollout_progress
    from hexnewton.sim.env import HexapodEnv

    cfg = config_from_checkpoint(
        checkpoint, {"terrain": "flat", "env.init_joint_noise": 0.0, "num_envs": 1, "device": device}
    )
    env = HexapodEnv(cfg.env, 1, device=device, seed=0)
    obs = env.get_observations()
    actor = load_actor(checkpoint, obs, device)
    x0 = float(env.state_0.body_q.numpy()[0][0])  # the base's pose comes first
    ended = None
    with torch.no_grad():
        for t in range(steps):
            obs, _, dones, _ = env.step(actor(obs))
            if bool(dones[0]):
                ended = t + 1
                break
    x1 = float(env.state_0.body_q.numpy()[0][0]) if ended is None else float("nan")
    sim = DifferentiableHexapod(cfg.env, 1, device=device)
    q0, qd0 = sim.initial_state()

    def policy(o: torch.Tensor) -> torch.Tensor:
        return actor(TensorDict({"policy": o}, batch_size=[o.shape[0]]))

    with torch.no_grad():
        progress, q, _ = rollout_progress(sim, policy, q0, qd0, steps)
    return {
        "mode": "differentiable_walk",
        "controller": str(checkpoint),
        "steps": steps,
        "seconds": steps * sim.control_dt,
        "mujoco_warp_m": x1 - x0,
        "mujoco_warp_episode_ended_at": ended,
        "differentiable_m": float(progress[0]),
        "differentiable_final_height_m": float(q[0, 2]),
        "substep_s": sim.cfg.substep,
    }


def bench_train(cfg, num_envs: int, iterations: int, device: str) -> dict:
    from hexnewton.rl.training import build_training

    baseline = device_memory_used(device)
    start = time.perf_counter()
    runner, env = build_training(cfg, log_dir=None)
    return measure_train(runner, cfg, iterations, device, start, baseline)


def measure_train(runner, cfg, iterations: int, device: str, built_from: float, baseline: int) -> dict:
    """Full PPO training with ``runner``: one warm-up iteration (compile, capture), then ``iterations`` timed."""
    from hexnewton.rl.training import wants_graph_update

    runner.learn(1)  # compile + first iteration
    synchronize(device)
    compile_s = time.perf_counter() - built_from
    warm_up = dict(runner.timing)
    start = time.perf_counter()
    runner.learn(iterations)
    synchronize(device)
    elapsed = time.perf_counter() - start
    num_envs = runner.env.num_envs
    steps = iterations * cfg.ppo.num_steps_per_env * num_envs
    measured = {key: (runner.timing[key] - warm_up[key]) / iterations for key in ("collect", "update")}
    return {
        "mode": "train",
        "arch": cfg.arch,
        "train_mode": cfg.mode,
        "num_envs": num_envs,
        "substeps": cfg.env.decimation,
        "num_steps_per_env": cfg.ppo.num_steps_per_env,
        "cuda_graph_update": wants_graph_update(runner),  # the update as one CUDA graph (the default on CUDA)
        "iterations": iterations,
        "env_steps_per_s": steps / elapsed,
        "physics_steps_per_s": steps * cfg.env.decimation / elapsed,
        "compile_s": compile_s,
        # collect_s / update_s: totals including the warm-up iteration (as in the earliest records, of 2026-12-12);
        # the *_per_iteration fields are means over the measured iterations only, as in mode=learners
        "collect_s": runner.timing["collect"],
        "update_s": runner.timing["update"],
        "collect_s_per_iteration": measured["collect"],
        "update_s_per_iteration": measured["update"],
        "gpu_memory_bytes_per_env": (device_memory_used(device) - baseline) / num_envs
        if device.startswith("cuda")
        else None,
    }


def bench_one_simulator(cfg, archs: list[str], steps: int, iterations: int, device: str, arch_cfg) -> list[dict]:
    """The simulation alone and then full training of each architecture on one simulator (one build, the same
    worlds, reset between runs): a sim record and one train record per architecture, each train record with its fraction
    of that simulator's own env-steps/s. One process and one build per env count instead of one per record; a second
    simulator in one process is what this avoids (a second architecture's run in one process was seen slower on an
    H100). Memory: each train record counts the simulator and its own runner (the runner before it is freed first)."""
    import gc

    from hexnewton.rl.training import HexRunner, seed_everything
    from hexnewton.sim.env import HexapodEnv

    baseline = device_memory_used(device)
    start = time.perf_counter()
    env = HexapodEnv(cfg.env, cfg.num_envs, device=device, seed=0)
    sim = measure_sim(env, cfg, steps, device, start, baseline)
    records = [{**sim, "shared_simulator": True}]
    for arch in archs:
        train_cfg = arch_cfg(arch)
        env.reset()
        seed_everything(train_cfg.seed)
        start = time.perf_counter()
        runner = HexRunner(env, train_cfg, None)
        record = measure_train(runner, train_cfg, iterations, device, start, baseline)
        records.append(
            {
                **record,
                "shared_simulator": True,
                "sim_alone_env_steps_per_s": sim["env_steps_per_s"],
                "fraction_of_sim_alone": record["env_steps_per_s"] / sim["env_steps_per_s"],
            }
        )
        del runner
        gc.collect()
        if device.startswith("cuda"):
            torch.cuda.empty_cache()
    return records


def bench_update(cfg, repeats: int, device: str) -> list[dict]:
    """The PPO update alone, three ways, on one rollout of ``cfg``'s training: rsl-rl's (or IPPO's) ``update``,
    the vmapped update run eagerly, and the same captured as a CUDA graph (``ppo.cuda_graph_update``; on CUDA
    only). Storage keeps its data after an update (``clear`` only rewinds), so every repeat updates on the same
    rollout; parameters move on, which does not change the work."""
    from hexnewton.rl.batched_update import BatchedUpdate
    from hexnewton.rl.training import build_training

    runner, env = build_training(cfg, log_dir=None)
    runner.learn(1)  # one real rollout (and the kernels' compilation)
    alg = runner.alg
    variants = {"rsl_rl": alg.update, "vmapped": BatchedUpdate([alg])}
    if device.startswith("cuda"):
        variants["cuda_graph"] = BatchedUpdate([alg], cuda_graph=True)
    minibatches = cfg.ppo.num_learning_epochs * cfg.ppo.num_mini_batches
    records = []
    for name, update in variants.items():
        seconds = seconds_per_call(update, repeats, device, warm_up=2)  # for the graph: the eager call, the capture
        records.append(
            {
                "mode": "update",
                "arch": cfg.arch,
                "train_mode": cfg.mode,
                "num_envs": cfg.num_envs,
                "num_mini_batches": cfg.ppo.num_mini_batches,
                "num_learning_epochs": cfg.ppo.num_learning_epochs,
                "samples_per_minibatch": cfg.num_envs * cfg.ppo.num_steps_per_env // cfg.ppo.num_mini_batches,
                "variant": name,
                "repeats": repeats,
                "s_per_update": seconds,
                "ms_per_minibatch": 1e3 * seconds / minibatches,
            }
        )
    del env
    return records


def bench_learners(cfg, learners: int, num_envs: int, iterations: int, device: str) -> dict:
    """K learners (half centralized, half decentralized) of ``num_envs`` envs each on one simulator, as the study
    runs them: seconds per iteration of collection and of batched updates, and of the simulation alone for the
    same worlds (so collection minus simulation is the learners' own cost)."""
    from omegaconf import OmegaConf

    from hexnewton.rl.multi import build_learners
    from hexnewton.rl.training import train_learners

    cfgs = [
        OmegaConf.merge(cfg, {"arch": "centralized" if k < learners // 2 else "decentralized", "seed": k})
        for k in range(learners)
    ]
    env, runners = build_learners(cfgs, [None] * learners)
    train_learners(runners, env, 1, batched_updates=True)  # warm-up: compile and capture
    for runner in runners:
        runner.timing = {"collect": 0.0, "update": 0.0}
    train_learners(runners, env, iterations, batched_updates=True)
    collect_s, update_s = runners[0].timing["collect"] / iterations, runners[0].timing["update"] / iterations
    actions = torch.zeros(env.num_envs, env.num_actions, device=env.device)
    synchronize(device)
    start = time.perf_counter()
    for _ in range(cfg.ppo.num_steps_per_env):
        env.step(actions)
    synchronize(device)
    sim_s = time.perf_counter() - start
    steps = env.num_envs * cfg.ppo.num_steps_per_env
    return {
        "mode": "learners",
        "learners": learners,
        "num_envs_per_learner": num_envs,
        "worlds": env.num_envs,
        "iterations": iterations,
        "collect_s_per_iteration": collect_s,
        "update_s_per_iteration": update_s,
        "sim_alone_s_per_iteration": sim_s,
        "env_steps_per_s": steps / (collect_s + update_s),
        "sim_alone_env_steps_per_s": steps / sim_s,
    }


def bench_study_layout(
    cfgs_by_task: dict,
    learners: int,
    iterations: int,
    trace_out: Path | None = None,
    layout: str = "per_terrain_and_arch",
    study_logs: bool = False,
    host_profile_out: Path | None = None,
) -> dict:
    """The study's training layout: per task (training terrain) and architecture one simulator of ``learners // 2``
    learners (``layout="per_terrain"``: one simulator per task holding both architectures' learners), all trained at
    once (hexnewton.rl.training.train_simulators: on CUDA each simulator on its own stream, the updates of all
    launched together): seconds per iteration of collection and of the updates, for every simulator's learners at
    once, and whether the updates were captured as CUDA graphs and compiled. With ``trace_out`` one more iteration
    runs under torch.profiler, its trace is
    saved there (gzipped) and the record says what the GPU and the host did in its collection and its updates
    (:func:`stream_occupancy`). With ``study_logs`` every learner writes what a study's learner writes (TensorBoard
    events, progress.csv) into a temporary folder, and after the timed iterations each learner saves one checkpoint:
    the record adds the host time of an iteration's book-keeping (``bookkeeping_s_per_iteration``: every learner's
    logs, checks and counters) and the time of one checkpoint of every learner (``checkpoint_all_learners_s``). An
    iteration's book-keeping runs within the next iteration's collection, while its rollout runs on the GPU: what the
    GPU does not hide of it is in the collection's time (on the CPU, all of it), so what the logs cost the study is
    the collection with ``study_logs`` against the collection without. With
    ``host_profile_out`` the timed iterations run under cProfile and the host's time by function (its waits for the
    GPU among them) is written there as text: the costliest calls with what they call, then the costliest functions
    by their own time."""
    import cProfile
    import io
    import pstats
    import tempfile

    from omegaconf import OmegaConf

    from hexnewton.rl.multi import build_learners, simulator_to
    from hexnewton.rl.training import COLLECT_SPAN, UPDATE_SPAN, train_simulators

    archs = ("centralized", "decentralized")
    groups = []  # the learners' configs of each simulator
    for cfg in cfgs_by_task.values():
        per_arch = [[OmegaConf.merge(cfg, {"arch": arch, "seed": k}) for k in range(learners // 2)] for arch in archs]
        groups.extend([per_arch[0] + per_arch[1]] if layout == "per_terrain" else per_arch)
    logs = tempfile.TemporaryDirectory(prefix="hexnewton-bench-logs-") if study_logs else None
    sims = []
    for index, cfgs in enumerate(groups):
        dirs = [Path(logs.name) / f"simulator_{index}" / f"learner_{k}" for k in range(len(cfgs))] if logs else None
        env, runners = build_learners(cfgs, dirs or [None] * len(cfgs))
        sims.append(simulator_to(env, runners, 0, rng_seed=index))
    for sim in sims:
        sim.iterations = [1] * len(sim.runners)
    train_simulators(sims, batched_updates=True)  # warm-up: compile and capture
    # a captured rollout (ppo.cuda_graph_rollout) belongs to the call that trains: its first rollout runs eagerly
    # and its second is captured, both left out of the timing
    rollout_captured = all(r.run_cfg.ppo.get("cuda_graph_rollout", False) for sim in sims for r in sim.runners)
    untimed = 2 if rollout_captured else 0
    for sim in sims:
        sim.iterations = [iterations + untimed] * len(sim.runners)
    book_keeping = []  # each iteration's book-keeping, host time [s]
    profiler = cProfile.Profile() if host_profile_out is not None else None
    started = time.perf_counter()
    if profiler is not None:
        profiler.enable()
    train_simulators(sims, batched_updates=True, book_keeping_s=book_keeping)
    if profiler is not None:
        profiler.disable()
    wall_s = (time.perf_counter() - started) / (iterations + untimed)
    if profiler is not None:
        text = io.StringIO()
        stats = pstats.Stats(profiler, stream=text)
        stats.sort_stats("cumulative").print_stats(80)  # where the iterations' time goes, call by call
        stats.sort_stats("tottime").print_stats(80)  # which functions themselves take it
        host_profile_out.write_text(text.getvalue())
    first = sims[0].runners[0]
    timed = first.history[-iterations:]
    collect_s = sum(r["collect_s"] for r in timed) / iterations
    update_s = sum(r["update_s"] for r in timed) / iterations
    worlds = sum(sim.env.num_envs for sim in sims)
    steps = worlds * first.cfg["num_steps_per_env"]
    updates = [update for sim in sims for runner in sim.runners for update in runner.updates.values()]
    bookkeeping = {}
    if logs is not None:
        between = book_keeping[-iterations:-1]  # the last iteration's is done after the loop, not in a collection
        started = time.perf_counter()
        for sim in sims:
            for runner in sim.runners:
                runner.save(runner.log_dir / "model_timed.pt")
        bookkeeping = {
            "bookkeeping_s_per_iteration": sum(between) / len(between) if between else None,
            "checkpoint_all_learners_s": time.perf_counter() - started,
        }
    profiled = {}
    if trace_out is not None:
        profiled = profiled_layout_iteration(sims, trace_out, {"collection": COLLECT_SPAN, "updates": UPDATE_SPAN})
    if logs is not None:
        logs.cleanup()
    return {
        "mode": "study",
        "layout": layout,
        "tasks": list(cfgs_by_task),
        "simulators": len(sims),
        "learners": learners * len(cfgs_by_task),
        "num_envs_per_learner": first.env.num_envs,
        "worlds": worlds,
        "iterations": iterations,
        "collect_s_per_iteration": collect_s,
        "update_s_per_iteration": update_s,
        "env_steps_per_s": steps / (collect_s + update_s),
        "wall_s_per_iteration": wall_s,  # the timed call's wall-clock per iteration, its logging included
        # how the updates ran, as resolved from ppo.cuda_graph_update / ppo.compile_update (a compile that fails
        # warns in the log and runs uncompiled)
        "update_captured": all(update.graph is not None for update in updates),
        "update_compiled": all(update.compile_loss for update in updates),
        "rollout_captured": rollout_captured and str(first.env.device).startswith("cuda"),
        **bookkeeping,
        **profiled,
    }


def profiled_layout_iteration(sims: list, trace_out: Path, spans: dict[str, str]) -> dict:
    """One more iteration of ``sims`` under torch.profiler: the trace gzipped to ``trace_out`` and, per entry of
    ``spans`` (a name in the record: the span's name), :func:`stream_occupancy` of that span."""
    from torch.profiler import ProfilerActivity, profile

    from hexnewton.rl.training import train_simulators

    cuda = any(str(sim.env.device).startswith("cuda") for sim in sims)
    for sim in sims:
        sim.iterations = [1] * len(sim.runners)
    with profile(activities=[ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])) as prof:
        train_simulators(sims, batched_updates=True)
    raw = trace_out.with_suffix("")  # export_chrome_trace writes plain JSON
    prof.export_chrome_trace(str(raw))
    trace = json.loads(raw.read_text())
    with open(raw, "rb") as src, gzip.open(trace_out, "wb") as dst:
        shutil.copyfileobj(src, dst)
    raw.unlink()
    record = {f"{name}_occupancy": stream_occupancy(trace, span) for name, span in spans.items()}
    return {**record, "trace": trace_out.name}


GPU_ACTIVITY = ("kernel", "gpu_memcpy", "gpu_memset")
# the host calls that issue GPU work: torch's (runtime API) and Warp's (driver API) kernel and graph launches, copies
# and memsets
LAUNCH_CALL = re.compile(r"(cuda|cu)(LaunchKernel|GraphLaunch|Memcpy\w*Async|Memset\w*Async)\w*")


TOP_ACTIVITIES = 12
"""How many of a span's GPU activities (kernels, copies, memsets by name) its occupancy lists, longest first."""


def merged_length(intervals: list[tuple[float, float]]) -> float:
    """Length of the union of ``intervals`` ((start, end) pairs)."""
    total, end = 0.0, float("-inf")
    for a, b in sorted(intervals):
        if b > end:
            total += b - max(a, end)
            end = b
    return total


def stream_occupancy(trace: dict, span: str) -> dict:
    """What the GPU and the host did within the host spans named ``span`` (a ``torch.profiler.record_function``) of a
    Chrome trace from torch.profiler, summed over the spans [ms]: the spans' length; the GPU's busy time (the union of
    kernel, copy and memset intervals over all streams) and each stream's; and ``host_launch_ms``, from each span's
    start to the end of its last launch call (a kernel, graph, copy or memset issued by the host). A span whose
    ``host_launch_ms`` is close to its length is bound by the host's launching; one whose busy time is close to it,
    by the GPU's work; one far from both, by waiting (dependencies, a stream's work that cannot overlap). Also the
    number of GPU activities in the spans and the longest by name (``top_activities``: time, count); on the host, the
    launch calls' number and summed time (``host_launch_calls``, ``host_in_launch_calls_ms``), the number of torch
    operations (``host_ops``, nested ones counted too) and the longest by name (``host_top_ops``: time including the
    operations they call, count)."""
    events = [e for e in trace.get("traceEvents", []) if e.get("ph") == "X"]
    spans = [
        (e["ts"], e["ts"] + e["dur"]) for e in events if e.get("name") == span and e.get("cat") == "user_annotation"
    ]
    gpu = [
        (e["ts"], e["ts"] + e["dur"], e.get("args", {}).get("stream"), e.get("name", ""))
        for e in events
        if e.get("cat") in GPU_ACTIVITY
    ]
    launch_calls = [(e["ts"], e["ts"] + e["dur"]) for e in events if LAUNCH_CALL.fullmatch(e.get("name", ""))]
    launches = [end for _, end in launch_calls]
    ops = [(e["ts"], e["ts"] + e["dur"], e.get("name", "")) for e in events if e.get("cat") == "cpu_op"]
    length = busy = host = in_launches = 0.0
    calls = 0
    per_op: dict[str, list] = {}  # name: [time, count]
    per_stream: dict[str, float] = {}
    per_name: dict[str, list] = {}  # name: [time, count]
    for lo, hi in spans:
        inside = [(max(a, lo), min(b, hi), s, name) for a, b, s, name in gpu if b > lo and a < hi]
        length += hi - lo
        busy += merged_length([(a, b) for a, b, _, _ in inside])
        for stream in {s for _, _, s, _ in inside}:
            in_stream = [(a, b) for a, b, s, _ in inside if s == stream]
            per_stream[str(stream)] = per_stream.get(str(stream), 0.0) + merged_length(in_stream)
        for a, b, _, name in inside:
            _tally(per_name, name, b - a)
        last = max((t for t in launches if lo <= t <= hi), default=lo)
        host += last - lo
        inside_calls = [(a, b) for a, b in launch_calls if lo <= a and b <= hi]
        calls += len(inside_calls)
        in_launches += sum(b - a for a, b in inside_calls)
        for a, b, name in ops:
            if lo <= a and b <= hi:
                _tally(per_op, name, b - a)
    ms = 1e-3  # the trace's times are in microseconds

    def longest(table: dict[str, list]) -> list[dict]:
        ranked = sorted(table.items(), key=lambda kv: -kv[1][0])[:TOP_ACTIVITIES]
        return [{"name": name, "ms": t * ms, "count": count} for name, (t, count) in ranked]

    return {
        "spans": len(spans),
        "span_ms": length * ms,
        "gpu_busy_ms": busy * ms,
        "host_launch_ms": host * ms,
        "host_launch_calls": calls,
        "host_in_launch_calls_ms": in_launches * ms,
        "host_ops": sum(count for _, count in per_op.values()),
        "host_top_ops": longest(per_op),
        "stream_busy_ms": {k: v * ms for k, v in sorted(per_stream.items(), key=lambda kv: -kv[1])},
        "gpu_activities": sum(count for _, count in per_name.values()),
        "top_activities": longest(per_name),
    }


def _tally(table: dict[str, list], name: str, duration: float) -> None:
    """Add one event of ``duration`` to ``table``'s [total time, count] under its name (cut to 120 characters)."""
    entry = table.setdefault(name[:120], [0.0, 0])
    entry[0] += duration
    entry[1] += 1


def bench_group_act(cfg, learners: int, num_envs: int, repeats: int, device: str) -> list[dict]:
    """One learner group's act (actions sampled and recorded) per control step, ``learners`` learners of one
    architecture with ``num_envs`` envs each, as a study simulator runs them: its networks' forward passes as batched
    matrix products over the learners (``stacked``, what training uses) and through vmap's functional call
    (``vmapped``). Per variant: milliseconds per act (the host's time where the GPU keeps up: small learners are
    bound by launching) and the torch operations of one act, top-level and nested."""
    from omegaconf import OmegaConf
    from torch.profiler import profile

    from hexnewton.rl.batched_rollout import learner_groups, stacked_forward, vmapped_forward
    from hexnewton.rl.multi import build_learners

    cfgs = [OmegaConf.merge(cfg, {"seed": k}) for k in range(learners)]
    env, runners = build_learners(cfgs, [None] * learners)
    bounds = [(k * env.group_size, (k + 1) * env.group_size) for k in range(learners)]
    [(_, group)] = learner_groups([r.alg for r in runners], bounds)
    first = runners[0].alg
    obs = env.get_observations()[group.lo : group.hi]
    records = []
    with torch.inference_mode():
        group.refresh()
        for variant, forward in (("stacked", stacked_forward), ("vmapped", vmapped_forward)):
            group.actor_forward, group.critic_forward = forward(first.actor.mlp), forward(first.critic.mlp)

            def act():
                for alg in group.algs:  # every act records into the rollout's first step
                    alg.storage.step = 0
                group.act(obs)

            ms = 1e3 * seconds_per_call(act, repeats, device, warm_up=10)
            with profile() as prof:
                act()
            ops = [e for e in prof.events() if e.name.startswith("aten::")]
            records.append(
                {
                    "mode": "act",
                    "arch": cfg.arch,
                    "variant": variant,
                    "learners": learners,
                    "num_envs_per_learner": num_envs,
                    "act_ms": ms,
                    "torch_ops_top_level": sum(e.cpu_parent is None for e in ops),
                    "torch_ops": len(ops),
                }
            )
    return records


def bench_policy(cfg, num_envs: int, repeats: int, device: str) -> list[dict]:
    """Forward + backward of the actor on a batch of ``num_envs`` observations, per architecture."""
    from hexnewton.rl.policies import build_actor_for_benchmark

    records = []
    for arch in ("centralized", "decentralized"):
        actor, obs = build_actor_for_benchmark(arch, num_envs, device, cfg)

        def forward_backward():
            actions = actor(obs, stochastic_output=True)
            actor.get_output_log_prob(actions).sum().backward()

        ms = 1e3 * seconds_per_call(forward_backward, repeats, device, warm_up=5)
        records.append({"mode": "policy", "arch": arch, "num_envs": num_envs, "fwd_bwd_ms": ms})
    return records


def leg_layer_variants(cfg, batch: int, device: str) -> dict:
    """Forward + backward functions of the six leg networks (one PPO minibatch of ``batch`` observations) written
    four ways, to choose how ``LegMLP`` should multiply: its own batched ``baddbmm``, six plain GEMMs (one per
    leg), one block-diagonal GEMM per layer, and ``baddbmm`` with TF32 tensor cores."""
    from hexnewton.layout import ACTOR_TERMS, ObservationLayout, leg_input_indices
    from hexnewton.rl.policies import LegMLP

    layout = ObservationLayout(ACTOR_TERMS)
    indices = leg_input_indices(layout, cfg.graph)
    net = LegMLP(indices, 3, list(cfg.policy.hidden_dims), cfg.policy.activation, matmul="batched").to(device)
    obs = torch.randn(batch, layout.dim, device=device)
    layers = [*net.hidden, net.output]
    legs = len(indices)

    def stacked():
        return net(obs)

    per_leg_net = LegMLP(indices, 3, list(cfg.policy.hidden_dims), cfg.policy.activation, matmul="per_leg").to(device)
    per_leg_net.load_state_dict(net.state_dict())

    def per_leg():
        return per_leg_net(obs)

    def block_diagonal():
        h = (
            (obs.t()[net.index] * net.input_mask.unsqueeze(-1)).permute(2, 0, 1).reshape(batch, -1)
        )  # (batch, legs*width)
        for k, layer in enumerate(layers):
            weight = torch.block_diag(*layer.weight.unbind(0))  # (legs*fan_in, legs*fan_out)
            h = torch.addmm(layer.bias.reshape(-1), h, weight)
            h = net.activation(h) if k < len(layers) - 1 else h
        return h

    def tf32():
        previous = torch.get_float32_matmul_precision()
        torch.set_float32_matmul_precision("high")  # TF32 tensor cores on GPUs
        try:
            return net(obs)
        finally:
            torch.set_float32_matmul_precision(previous)

    reference = stacked().detach()
    variants = {
        "batched: baddbmm (policy.leg_matmul=batched)": stacked,
        "per_leg: six addmm (policy.leg_matmul=per_leg)": per_leg,
        "block-diagonal addmm": block_diagonal,
        "batched, TF32 (policy.matmul_precision=high)": tf32,
    }
    errors = {name: float((fn().detach() - reference).abs().max()) for name, fn in variants.items()}
    return {"variants": variants, "max_abs_error": errors, "legs": legs}


def bench_leg_layers(cfg, batch: int, repeats: int, device: str) -> list[dict]:
    """Time forward + backward (gradients of the weights, as in the PPO update) of each leg-layer variant."""
    setup = leg_layer_variants(cfg, batch, device)
    records = []
    for name, fn in setup["variants"].items():
        seconds = seconds_per_call(lambda fn=fn: fn().square().sum().backward(), repeats, device, warm_up=3)
        records.append(
            {
                "mode": "legs",
                "variant": name,
                "batch": batch,
                "fwd_bwd_ms": 1e3 * seconds,
                "max_abs_error_vs_baddbmm": setup["max_abs_error"][name],
            }
        )
    return records


def bench_determinism(cfg, repeats: int, iterations: int):
    """Train the same seed ``repeats`` times with MuJoCo Warp's deterministic mode off and on; yields, per mode,
    the spread of the final mean return and whether the actor parameters came out identical (or why the mode
    could not run)."""
    import hashlib

    from omegaconf import OmegaConf

    from hexnewton.errors import ConfigError
    from hexnewton.rl.training import build_training

    for deterministic in (False, True):
        record = {
            "mode": "determinism",
            "deterministic": deterministic,
            "arch": cfg.arch,
            "num_envs": cfg.num_envs,
            "iterations": iterations,
        }
        returns, digests = [], []
        try:
            for _ in range(repeats):
                run_cfg = OmegaConf.merge(cfg, {"env": {"solver": {"deterministic": deterministic}}})
                runner, _ = build_training(run_cfg, log_dir=None)
                runner.learn(iterations)
                returns.append(
                    next((h["mean_return"] for h in reversed(runner.history) if "mean_return" in h), float("nan"))
                )
                blob = b"".join(v.detach().cpu().numpy().tobytes() for v in runner.alg.actor.state_dict().values())
                digests.append(hashlib.sha256(blob).hexdigest()[:16])
        except ConfigError as err:
            yield {**record, "error": str(err)}
            continue
        yield {
            **record,
            "final_mean_returns": returns,
            "return_spread": float(max(returns) - min(returns)),
            "identical_parameters": len(set(digests)) == 1,
        }


WARP_KERNEL_SUFFIX = re.compile(r"(_[0-9a-f]{8})?_cuda_kernel_(forward|backward)$")


def warp_kernel_modules() -> dict[str, str]:
    """Python module of every Warp kernel, and of every function that builds kernels (MuJoCo Warp's factories
    make closures whose CUDA name is ``<factory>__locals__<kernel>_<hash>_cuda_kernel_forward``), by name."""
    import inspect

    from warp._src import context

    owners = {}
    for name, module in list(sys.modules.items()):
        if module is None or not name.startswith(("mujoco_warp.", "newton.", "hexnewton.")):
            continue
        for attr, value in list(vars(module).items()):
            if inspect.isfunction(value) and value.__module__ == name:
                owners.setdefault(attr, name)
    # every kernel by the Python module that defines it: kernels declared with module="unique" (MuJoCo Warp's
    # generated ones, Newton's height-field contact kernel) live in Warp modules named after themselves
    for module in list(context.user_modules.values()):
        for key, kernel in list(module.kernels.items()):
            owners[key] = getattr(getattr(kernel, "func", None), "__module__", None) or module.name
    return owners


def kernel_category(name: str, modules: dict[str, str]) -> str:
    """Which part of the step a profiled kernel or copy belongs to, from its name and its Warp module."""
    lowered = name.lower()
    if "memcpy" in lowered and ("dtoh" in lowered or "device -> host" in lowered or "devicetohost" in lowered):
        return "copy device->host"
    if "memcpy" in lowered or "memset" in lowered:
        return "copy/memset on device"
    if not WARP_KERNEL_SUFFIX.search(name):
        return "torch (policy, PPO update)"
    key = WARP_KERNEL_SUFFIX.sub("", name)
    module = modules.get(key) or modules.get(key.split("__locals__")[0], "")
    if module.startswith("hexnewton"):
        return "hexnewton kernels (obs/reward/termination/reset)"
    if module.startswith(("newton._src.geometry", "newton._src.sim.collide", "newton._src.utils.heightfield")):
        return "physics: collision (Newton's pipeline)"
    if "collision" in module or any(
        k in lowered for k in ("broadphase", "narrowphase", "ccd", "hfield", "sap_", "primitive")
    ):
        return "physics: collision (MuJoCo Warp)"
    if module == "mujoco_warp._src.solver":
        return "physics: constraint solver (MuJoCo Warp)"
    if module == "mujoco_warp._src.constraint":
        return "physics: constraint rows (MuJoCo Warp)"
    if module.startswith("mujoco_warp"):
        return "physics: dynamics (MuJoCo Warp)"
    if module.startswith("newton"):
        return "Newton (state conversion, kinematics)"
    return "other Warp kernels"


def bench_profile(cfg, iterations: int, device: str, out: Path) -> dict:
    """Profile full training iterations with torch.profiler (CUPTI sees Warp's kernels too): GPU time per
    category, and the number of device-to-host copies per control step."""
    from torch.profiler import ProfilerActivity, profile

    from hexnewton.rl.training import build_training

    runner, env = build_training(cfg, log_dir=None)
    runner.learn(1)
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.startswith("cuda") else [])
    # the rollout alone: policy inference, env step, storage (what must make no host round-trip)
    obs = env.get_observations()
    with profile(activities=activities) as rollout_prof, torch.inference_mode():
        for _ in range(cfg.ppo.num_steps_per_env):
            actions = runner.alg.act(obs)
            obs, rewards, dones, extras = env.step(actions)
            runner.alg.process_env_step(obs, rewards, dones, extras)
        synchronize(device)
    runner.alg.storage.clear()
    modules = warp_kernel_modules()
    with profile(activities=activities) as prof:
        runner.learn(iterations)
        synchronize(device)
    rollout = device_time_by_category(rollout_prof, modules)
    whole = device_time_by_category(prof, modules)
    trace = out.with_name(f"{out.stem}_{cfg.arch}_trace.json")
    prof.export_chrome_trace(str(trace))
    with open(trace, "rb") as src, gzip.open(f"{trace}.gz", "wb") as dst:
        shutil.copyfileobj(src, dst)
    trace.unlink()
    return {
        "mode": "profile",
        "arch": cfg.arch,
        "num_envs": cfg.num_envs,
        "iterations": iterations,
        "device_time_ms_by_category": whole["ms"],
        "launches_by_category": whole["count"],
        "top_kernels": whole["top"],
        "rollout_device_time_ms_by_category": rollout["ms"],
        # whole iterations: rollout (should be 0) plus rsl-rl's per-minibatch loss/KL reads in the update
        "device_to_host_copies_per_iteration": whole["count"].get("copy device->host", 0) / iterations,
        "rollout_device_to_host_copies_per_step": rollout["count"].get("copy device->host", 0)
        / cfg.ppo.num_steps_per_env,
        "trace": f"{trace.name}.gz",
    }


def device_time_by_category(prof, modules: dict[str, str], top: int = 15) -> dict:
    """GPU-side time [ms] and count per category over the profiler's device-side records (kernels, copies,
    memsets: each counted once, not again through the CPU op that launched it), and the ``top`` kernels."""
    from torch.autograd import DeviceType

    return summarize_device_records(
        ((e.name, e.time_range.elapsed_us() / 1e3) for e in prof.events() if e.device_type == DeviceType.CUDA),
        modules,
        top,
    )


def summarize_device_records(records, modules: dict[str, str], top: int = 15) -> dict:
    """``records``: (kernel or copy name, duration [ms]) pairs -> ms and count per category, and the ``top`` kernels."""
    ms: dict[str, float] = {}
    count: dict[str, int] = {}
    per_kernel: dict[str, float] = {}
    for name, duration_ms in records:
        category = kernel_category(name, modules)
        ms[category] = ms.get(category, 0.0) + duration_ms
        count[category] = count.get(category, 0) + 1
        per_kernel[name] = per_kernel.get(name, 0.0) + duration_ms
    ranked = sorted(per_kernel.items(), key=lambda kv: -kv[1])[:top]
    return {
        "ms": dict(sorted(ms.items(), key=lambda kv: -kv[1])),
        "count": count,
        "top": [{"kernel": name[:120], "category": kernel_category(name, modules), "ms": t} for name, t in ranked],
    }


def categorize_trace(trace: Path, task: str) -> dict:
    """GPU kernel time by category from a saved Chrome trace (``from_trace=``), with this machine's kernel modules
    (build one small env first so that every Warp module is loaded)."""
    from hexnewton.sim.env import HexapodEnv

    cfg = load_config(["device=cpu"], task=task)
    env = HexapodEnv(cfg.env, 1, device="cpu", seed=0)
    env.step(torch.zeros(1, env.num_actions))
    opener = gzip.open if trace.suffix == ".gz" else open
    with opener(trace, "rt") as f:
        data = json.load(f)
    events = data["traceEvents"]
    device = next((d.get("name") for d in data.get("deviceProperties", [])), "unknown (not in the trace)")
    device_records = (
        (e["name"], e["dur"] / 1e3) for e in events if e.get("cat") in ("kernel", "gpu_memcpy", "gpu_memset")
    )
    summary = summarize_device_records(device_records, warp_kernel_modules())
    return {
        "mode": "profile_trace",
        "device": device,
        "trace": trace.name,
        "device_time_ms_by_category": summary["ms"],
        "launches_by_category": summary["count"],
        "top_kernels": summary["top"],
    }


def plot_records(files: list[Path], out: Path) -> None:
    """The throughput figure (env-steps/s vs envs, simulation alone and training per architecture) from record files."""
    from hexnewton.study.plots import plot_throughput

    if out.suffix != ".png":
        raise ConfigError(f"plot= writes a PNG; out={out} does not end in .png")
    records = []
    for path in files:
        try:
            records += [r for r in json.loads(path.read_text()) if r.get("mode") in ("sim", "train")]
        except (OSError, json.JSONDecodeError) as err:
            raise ConfigError(f"cannot read benchmark records {path}: {str(err).splitlines()[0][:160]}") from None
    if not records:
        raise ConfigError(f"no sim or train records in {', '.join(map(str, files))}")
    devices = sorted({r["device"] for r in records})
    plot_throughput(records, out, title=", ".join(devices))
    print(f"wrote {out} ({len(records)} records)")


def main(argv: list[str]) -> int:
    own, overrides = parse_options(argv, BENCHMARK_OPTIONS, CONFIG_KEYS)
    args = SimpleNamespace(**own, overrides=overrides)
    args.mode, args.arch = args.mode.split(","), args.arch.split(",")
    args.tasks = args.tasks.split(",") if args.tasks else None
    args.from_trace = [Path(p) for p in args.from_trace.split(",")] if args.from_trace else []
    args.plot = [Path(p) for p in args.plot.split(",")] if args.plot else []
    args.device = resolve_device(args.device)

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.plot:
        plot_records(args.plot, out)
        return 0
    records = json.loads(out.read_text()) if out.exists() else []
    task = ",".join(args.tasks) if args.tasks else args.task  # the task (study mode: the tasks) measured
    if set(args.mode) <= {"robustness", "evaluation"}:
        task = None  # a study's controllers on their own configs: no task of the command line's
    common = {"device": None, "versions": package_versions(), "task": task, "overrides": args.overrides}

    def save(record: dict) -> None:
        record = {**common, **record}
        records.append(record)
        out.write_text(json.dumps(records, indent=1))
        print(json.dumps({k: v for k, v in record.items() if k != "versions"}), flush=True)

    if args.from_trace:
        for trace in args.from_trace:
            save(categorize_trace(trace, args.task))
        return 0
    for mode in args.mode:
        for num_envs in args.num_envs:
            base = [f"device={args.device}", f"num_envs={num_envs}", *args.overrides]
            # the configuration of the task the mode runs (mode=study: the first of its tasks; the overrides are
            # checked against the tasks that use them)
            cfg = load_config(base, task=args.tasks[0] if mode == "study" and args.tasks else args.task)
            common["device"] = device_name(args.device)
            if mode == "sim":
                save(bench_sim(cfg, num_envs, args.steps, args.device))
            elif mode == "launches":
                save(bench_launches(cfg, num_envs, args.steps, args.device))
            elif mode == "sweep":
                arch_cfg = lambda arch: load_config([*base, f"arch={arch}"], task=args.task)  # noqa: E731
                for record in bench_one_simulator(cfg, args.arch, args.steps, args.iterations, args.device, arch_cfg):
                    save(record)
            elif mode == "profile":
                for arch in args.arch:
                    save(
                        bench_profile(
                            load_config([*base, f"arch={arch}"], task=args.task), args.iterations, args.device, out
                        )
                    )
            elif mode == "determinism":
                for record in bench_determinism(cfg, args.repeats, args.iterations):
                    save(record)
            elif mode == "act":
                for arch in args.arch:
                    arch_cfg = load_config([*base, f"arch={arch}"], task=args.task)
                    for record in bench_group_act(arch_cfg, args.learners, num_envs, args.repeats, args.device):
                        save(record)
            elif mode == "policy":
                for record in bench_policy(cfg, num_envs, 20, args.device):
                    save(record)
            elif mode == "update":
                for arch in args.arch:
                    for record in bench_update(
                        load_config([*base, f"arch={arch}"], task=args.task), args.repeats, args.device
                    ):
                        save(record)
            elif mode == "learners":
                save(bench_learners(cfg, args.learners, num_envs, args.iterations, args.device))
            elif mode == "study":
                cfgs = {task: load_config(base, task=task) for task in (args.tasks or [args.task])}
                trace = out.with_name(f"{out.stem}_trace.json.gz") if args.profile_layout else None
                host = out.with_name(f"{out.stem}_host_profile.txt") if args.host_profile else None
                save(
                    bench_study_layout(cfgs, args.learners, args.iterations, trace, args.layout, args.study_logs, host)
                )
            elif mode == "perturbations":
                for record in bench_perturbations(base, args.task, num_envs, args.steps, args.device):
                    save(record)
            elif mode == "robustness":  # the grid's own simulators: num_envs and the task do not apply
                save(bench_robustness(args.study, args.perturbations, args.episodes, args.grid_steps, args.device))
                break
            elif mode == "evaluation":  # the study's own simulator: num_envs and the task do not apply
                save(bench_evaluation(args.study, args.eval_terrain, args.episodes, args.steps, args.device))
                break
            elif mode == "differentiable":
                for recorded in args.recorded:
                    for keep in args.keep_states:
                        save(bench_differentiable(cfg, num_envs, args.horizon, args.device, recorded, keep))
                if args.controller and num_envs == args.num_envs[-1]:
                    save(bench_walking_gap(args.controller, args.steps, args.device))
            elif mode == "legs":  # num_envs is the minibatch size here (131072 = 16384 envs x 32 steps / 4)
                for record in bench_leg_layers(cfg, num_envs, 20, args.device):
                    save(record)
            else:
                for arch in args.arch:
                    cfg = load_config([*base, f"arch={arch}"], task=args.task)
                    save(bench_train(cfg, num_envs, args.iterations, args.device))
    return 0
