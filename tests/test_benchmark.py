"""scripts/benchmark.py: the records it writes and how the profile sorts kernels into categories."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys

import pytest
from conftest import REPO

from hexnewton.errors import ConfigError


def _measure(out_dir, *args: str) -> list[dict]:
    """Run benchmark.py with ``args`` (modes, sizes, overrides) into a fresh file in ``out_dir``; its records."""
    out = out_dir / "records.json"
    result = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "benchmark.py"), *args, f"out={out}"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads(out.read_text())


# Each benchmark process spends ~13 s importing torch, Newton and Warp on the CPU, so the tests below share two
# processes, each measuring several modes in turn (as a user's `mode=sim,sweep,train` does); each test checks
# its own mode's records.
@pytest.fixture(scope="module")
def simulation_and_training_records(tmp_path_factory) -> dict[str, list[dict]]:
    """``mode=sim,sweep,train`` for both architectures: 3 envs, 5 control steps, 2 measured PPO iterations."""
    out_dir = tmp_path_factory.mktemp("sim_train")
    records = _measure(
        out_dir,
        "mode=sim,sweep,train",
        "num_envs=3",
        "steps=5",
        "iterations=2",
        "device=cpu",
        "ppo.num_steps_per_env=4",
    )
    assert [r["mode"] for r in records] == ["sim", "sim", "train", "train", "train", "train"]
    return {"sim": records[:1], "sweep": records[1:4], "train": records[4:], "file": [out_dir / "records.json"]}


@pytest.fixture(scope="module")
def update_and_learners_records(tmp_path_factory) -> dict[str, list[dict]]:
    """``mode=update,learners,study``: the decentralized update alone, two learners sharing one simulator, and the
    study's layout (one simulator per architecture, one learner each) with a profiled iteration."""
    out_dir = tmp_path_factory.mktemp("update_learners")
    records = _measure(
        out_dir,
        "mode=update,learners,study",
        "profile_layout=true",
        "arch=decentralized",
        "num_envs=2",
        "repeats=1",
        "learners=2",
        "iterations=1",
        "device=cpu",
        "ppo.num_steps_per_env=4",
        "ppo.num_mini_batches=2",
    )
    by_mode = {mode: [r for r in records if r["mode"] == mode] for mode in ("update", "learners", "study")}
    return {**by_mode, "dir": out_dir}


NARROW_PHASE = "create_narrow_phase_primitive_kernel__locals__narrow_phase_primitive_kernel"
"""A Warp kernel that Newton's collision pipeline builds in a factory function."""


def test_profile_categories_follow_the_kernels_warp_module():
    bench = importlib.import_module("hexnewton.study.benchmark")
    modules = {
        "evaluate_step_kernel": "hexnewton.sim.kernels",
        "_solve_init_efc": "mujoco_warp._src.solver",
        "_kinematics_branch": "mujoco_warp._src.smooth",
        "eval_articulation_fk": "newton._src.sim.articulation",
        "_primitive_narrowphase": "mujoco_warp._src.collision_primitive",
        NARROW_PHASE: "newton._src.geometry.narrow_phase",
    }
    expected = {
        "evaluate_step_kernel_1a2b3c4d_cuda_kernel_forward": "hexnewton kernels (obs/reward/termination/reset)",
        "_solve_init_efc_00ff00ff_cuda_kernel_forward": "physics: constraint solver (MuJoCo Warp)",
        "_kinematics_branch_deadbeef_cuda_kernel_forward": "physics: dynamics (MuJoCo Warp)",
        "_primitive_narrowphase_12345678_cuda_kernel_forward": "physics: collision (MuJoCo Warp)",
        "eval_articulation_fk_abcdef01_cuda_kernel_forward": "Newton (state conversion, kinematics)",
        f"{NARROW_PHASE}_0a1b2c3d_cuda_kernel_forward": "physics: collision (Newton's pipeline)",
        "ampere_sgemm_64x32_sliced1x4_tn": "torch (policy, PPO update)",
        "Memcpy DtoH (Device -> Pinned)": "copy device->host",
        "Memset (Device)": "copy/memset on device",
    }
    assert {name: bench.kernel_category(name, modules) for name in expected} == expected


def test_a_kernel_in_a_module_of_its_own_is_counted_with_its_python_module():
    """Newton's height-field contact kernel (module="unique") was counted as 'other Warp kernels' in an H200 profile."""
    from newton._src.geometry import contact_reduction_global

    bench = importlib.import_module("hexnewton.study.benchmark")
    kernel = contact_reduction_global.mesh_triangle_contacts_to_reducer_kernel
    name = f"{kernel.key}_8d80547d_cuda_kernel_forward"
    assert bench.kernel_category(name, bench.warp_kernel_modules()) == "physics: collision (Newton's pipeline)"


@pytest.mark.slow
def test_sim_record_is_written_with_throughput_and_no_guarded_resets(simulation_and_training_records):
    (record,) = simulation_and_training_records["sim"]
    assert (
        record["mode"] == "sim"
        and record["task"] == "hexapod_flat"  # the default task, named in every record
        and record["num_envs"] == 3
        and record["steps"] == 5
        and "shared_simulator" not in record
    )
    assert (
        record["env_steps_per_s"] > 0
        and record["physics_steps_per_s"] == record["env_steps_per_s"] * record["substeps"]
    )
    assert record["guarded_resets"] == 0 and not record["contacts_overflowed"]
    assert record["newton_contacts_per_env_last_step"] is None  # the plane: MuJoCo Warp's contacts
    parts = record["build_parts_s"]  # the build's parts (a standing reset: no settling) lie within its time
    assert set(parts) == {"model", "buffers", "capture"} and 0 < sum(parts.values()) <= record["compile_s"]


@pytest.mark.slow
def test_a_height_field_sim_record_counts_newtons_contacts_and_cell_pairs():
    """On a height field a sim record says what Newton's pipeline found in the last physics step, per env: robots
    that have landed touch the ground (15 control steps: they land after about 5)."""
    from hexnewton.config import load_config
    from hexnewton.sim.env import HexapodEnv

    bench = importlib.import_module("hexnewton.study.benchmark")
    cfg = load_config(["task=hexapod_rough", "device=cpu", "num_envs=2", "env.solver.leg_contacts=newton"])
    env = HexapodEnv(cfg.env, 2, device="cpu", seed=0)
    record = bench.measure_sim(env, cfg, 15, "cpu", 0.0, 0)
    contacts, cell_pairs = (
        record["newton_contacts_per_env_last_step"],
        record["height_field_cell_pairs_per_env_last_step"],
    )
    assert contacts > 0 and cell_pairs > 0, record


def test_leg_layer_variants_compute_the_same_networks():
    from hexnewton.config import load_config

    bench = importlib.import_module("hexnewton.study.benchmark")
    cfg = load_config(["device=cpu"])
    setup = bench.leg_layer_variants(cfg, 64, "cpu")
    assert setup["legs"] == 6 and len(setup["variants"]) == 4
    assert max(setup["max_abs_error"].values()) < 1e-5
    out = setup["variants"]["per_leg: six addmm (policy.leg_matmul=per_leg)"]()
    assert out.shape == (64, 18) and out.requires_grad


@pytest.mark.slow
def test_learners_record_times_collection_updates_and_the_simulation_alone(update_and_learners_records):
    (record,) = update_and_learners_records["learners"]
    assert record["mode"] == "learners" and record["worlds"] == 4 and record["learners"] == 2
    assert (
        min(record["collect_s_per_iteration"], record["update_s_per_iteration"], record["sim_alone_s_per_iteration"])
        > 0
    )


def test_the_study_layout_record_says_what_its_profiled_iteration_did(update_and_learners_records):
    import gzip

    (record,) = update_and_learners_records["study"]
    assert (record["simulators"], record["learners"], record["worlds"]) == (2, 2, 4)
    trace = json.loads(gzip.open(update_and_learners_records["dir"] / record["trace"]).read())
    names = {e.get("name") for e in trace["traceEvents"]}
    assert {"hexnewton: collect rollouts", "hexnewton: updates"} <= names
    for part in ("collection", "updates"):
        occupancy = record[f"{part}_occupancy"]
        assert occupancy["spans"] == 1 and occupancy["span_ms"] > 0
        assert 0 <= occupancy["host_launch_ms"] <= occupancy["span_ms"]  # no GPU here: nothing is launched


def test_the_per_terrain_layout_puts_both_architectures_in_one_simulator(tmp_path, capsys):
    benchmark = importlib.import_module("hexnewton.study.benchmark")
    out = tmp_path / "layout.json"
    argv = ["mode=study", "layout=per_terrain", "learners=2", "num_envs=2", "iterations=1", "device=cpu"]
    argv += ["ppo.num_steps_per_env=2", "ppo.num_mini_batches=1", "ppo.num_learning_epochs=1", f"out={out}"]
    assert benchmark.main(argv) == 0
    (record,) = json.loads(out.read_text())
    assert (record["layout"], record["simulators"], record["learners"], record["worlds"]) == ("per_terrain", 1, 2, 4)
    assert record["collect_s_per_iteration"] > 0 and record["update_s_per_iteration"] > 0
    # the wall-clock holds both phases and the logging around them
    assert record["wall_s_per_iteration"] >= record["collect_s_per_iteration"] + record["update_s_per_iteration"]
    assert (record["update_captured"], record["update_compiled"], record["rollout_captured"]) == (False, False, False)
    assert "[hexapod_flat/centralized+decentralized, 2 learners] it" in capsys.readouterr().out  # its progress line


def test_the_study_layout_with_the_studys_logs_times_its_book_keeping_and_profiles_the_host(tmp_path, monkeypatch):
    import tempfile

    benchmark = importlib.import_module("hexnewton.study.benchmark")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the logs' temporary folder, to look into
    out = tmp_path / "layout.json"
    argv = ["mode=study", "layout=per_terrain", "learners=2", "num_envs=2", "iterations=3", "device=cpu"]
    argv += ["ppo.num_steps_per_env=2", "ppo.num_mini_batches=1", "ppo.num_learning_epochs=1", "study_logs=true"]
    assert benchmark.main([*argv, "host_profile=true", f"out={out}"]) == 0
    (record,) = json.loads(out.read_text())
    assert 0 < record["bookkeeping_s_per_iteration"] < record["wall_s_per_iteration"]
    assert record["checkpoint_all_learners_s"] > 0
    host = (tmp_path / "layout_host_profile.txt").read_text()  # the timed iterations' host time, by function
    assert "finish_iteration" in host and "_collect_all" in host
    assert not list(tmp_path.glob("hexnewton-bench-logs-*")), "the logs' folder is removed"


def test_a_study_layout_loads_only_the_configurations_of_its_tasks(tmp_path, monkeypatch):
    """mode=study with tasks=: the overrides are checked against those tasks alone (an override the default task
    refuses, such as the compiled update beside its KL-adaptive rate on CUDA, is the paper tasks' to accept)."""
    benchmark = importlib.import_module("hexnewton.study.benchmark")
    loaded = []

    def load_config(overrides, task):
        loaded.append(task)
        return {"task": task}

    monkeypatch.setattr(benchmark, "load_config", load_config)
    monkeypatch.setattr(
        benchmark, "bench_study_layout", lambda cfgs, *rest: {"tasks": [c["task"] for c in cfgs.values()]}
    )
    argv = ["mode=study", "tasks=hexapod_flat_paper,hexapod_rough_paper", "device=cpu", f"out={tmp_path / 'b.json'}"]
    assert benchmark.main(argv) == 0
    assert set(loaded) == {"hexapod_flat_paper", "hexapod_rough_paper"}, loaded
    assert json.loads((tmp_path / "b.json").read_text())[0]["tasks"] == ["hexapod_flat_paper", "hexapod_rough_paper"]


def test_the_act_records_time_a_learner_groups_act_both_ways(tmp_path, capsys):
    """mode=act: per architecture the group's act with the batched forward and through vmap, each counted in torch
    operations; vmap's functional call runs more of them (it swaps every parameter into the network)."""
    benchmark = importlib.import_module("hexnewton.study.benchmark")
    out = tmp_path / "act.json"
    argv = ["mode=act", "learners=3", "num_envs=2", "repeats=2", "device=cpu", "ppo.num_steps_per_env=2"]
    assert benchmark.main([*argv, "ppo.num_mini_batches=1", f"out={out}"]) == 0
    records = json.loads(out.read_text())
    assert [(r["arch"], r["variant"]) for r in records] == [
        (arch, variant) for arch in ("centralized", "decentralized") for variant in ("stacked", "vmapped")
    ]
    for stacked, vmapped in zip(records[::2], records[1::2]):
        assert stacked["act_ms"] > 0 and vmapped["act_ms"] > 0
        assert 0 < stacked["torch_ops"] < vmapped["torch_ops"]
    capsys.readouterr()


def test_stream_occupancy_unites_each_streams_work_within_the_span_and_finds_the_hosts_last_launch():
    bench = importlib.import_module("hexnewton.study.benchmark")

    def event(name, cat, ts, dur, stream=None):
        return {"ph": "X", "name": name, "cat": cat, "ts": ts, "dur": dur, "args": {"stream": stream}}

    span = "hexnewton: collect rollouts"
    trace = {
        "traceEvents": [
            event(span, "user_annotation", 1000.0, 1000.0),
            event("cudaLaunchKernel", "cuda_runtime", 1010.0, 5.0),
            event("cuGraphLaunch", "cuda_driver", 1390.0, 10.0),  # the span's last launch ends at 1400
            event("cudaStreamSynchronize", "cuda_runtime", 1400.0, 600.0),  # waiting, not launching
            event("a", "kernel", 1020.0, 200.0, stream=7),
            event("b", "kernel", 1100.0, 200.0, stream=7),  # overlaps a: stream 7 busy 1020-1300
            event("c", "kernel", 1250.0, 250.0, stream=9),  # 1250-1500
            event("d", "gpu_memcpy", 1900.0, 300.0, stream=9),  # cut at the span's end: 1900-2000
            event("e", "kernel", 2500.0, 100.0, stream=9),  # after the span
            event("cudaLaunchKernel", "cuda_runtime", 2400.0, 5.0),  # after the span
            event("aten::linear", "cpu_op", 1005.0, 20.0),
            event("aten::addmm", "cpu_op", 1008.0, 15.0),  # inside linear: counted too
            event("aten::linear", "cpu_op", 1300.0, 30.0),
            event("aten::add", "cpu_op", 2100.0, 5.0),  # after the span
        ]
    }
    occupancy = bench.stream_occupancy(trace, span)
    assert occupancy["spans"] == 1
    assert occupancy["span_ms"] == pytest.approx(1.0)
    assert occupancy["stream_busy_ms"] == pytest.approx({"7": 0.28, "9": 0.35})
    assert occupancy["gpu_busy_ms"] == pytest.approx(0.48 + 0.1)  # 1020-1500 and 1900-2000
    assert occupancy["host_launch_ms"] == pytest.approx(0.4)
    assert occupancy["host_launch_calls"] == 2 and occupancy["host_in_launch_calls_ms"] == pytest.approx(0.015)
    assert occupancy["host_ops"] == 3
    assert [(o["name"], o["count"]) for o in occupancy["host_top_ops"]] == [("aten::linear", 2), ("aten::addmm", 1)]
    assert occupancy["host_top_ops"][0]["ms"] == pytest.approx(0.05)
    assert occupancy["gpu_activities"] == 4, "a, b, c and d's part within the span"
    assert [(a["name"], a["count"]) for a in occupancy["top_activities"]] == [("c", 1), ("a", 1), ("b", 1), ("d", 1)]
    assert occupancy["top_activities"][0]["ms"] == pytest.approx(0.25)
    assert bench.stream_occupancy(trace, "no such span")["span_ms"] == 0


def test_train_record_separates_the_warm_up_iteration_from_the_measured_ones(simulation_and_training_records):
    records = simulation_and_training_records["train"]
    assert [r["arch"] for r in records] == ["centralized", "decentralized"] and not any(
        "shared_simulator" in r for r in records
    )
    for record in records:
        assert record["mode"] == "train" and record["num_envs"] == 3 and record["iterations"] == 2
        assert record["cuda_graph_update"] is False  # the CPU's default: rsl-rl's update
        # the totals hold the warm-up iteration too, so they exceed two measured iterations' worth
        assert 0 < 2 * record["collect_s_per_iteration"] < record["collect_s"]
        assert 0 < 2 * record["update_s_per_iteration"] < record["update_s"]


def test_update_records_time_each_way_of_updating_on_one_rollout(update_and_learners_records):
    records = update_and_learners_records["update"]
    assert [r["variant"] for r in records] == ["rsl_rl", "vmapped"]  # the CUDA graph only on CUDA
    for r in records:
        assert (
            r["mode"] == "update"
            and r["arch"] == "decentralized"
            and r["samples_per_minibatch"] == 4
            and r["ms_per_minibatch"] > 0
        )
        assert r["s_per_update"] * 1e3 == pytest.approx(r["ms_per_minibatch"] * 5 * 2)


def test_plot_draws_saved_sim_and_train_records_and_names_a_bad_file(tmp_path):
    records = [{"device": "cpu", "mode": "sim", "num_envs": n, "env_steps_per_s": 10.0 * n} for n in (4, 16)]
    records += [
        {"device": "cpu", "mode": "train", "arch": "centralized", "num_envs": 16, "env_steps_per_s": 90.0},
        {"device": "cpu", "mode": "legs", "variant": "x", "fwd_bwd_ms": 1.0},
    ]
    (tmp_path / "r.json").write_text(json.dumps(records))
    script = [sys.executable, str(REPO / "scripts" / "benchmark.py")]
    ok = subprocess.run(
        [*script, f"plot={tmp_path / 'r.json'}", f"out={tmp_path / 't.png'}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ok.returncode == 0, ok.stderr[-2000:]
    assert "3 records" in ok.stdout and (tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"
    (tmp_path / "bad.json").write_text("{not json")
    bad = subprocess.run(
        [*script, f"plot={tmp_path / 'bad.json'}", f"out={tmp_path / 'u.png'}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode != 0 and "bad.json" in bad.stderr and not (tmp_path / "u.png").exists()


def test_sweep_measures_the_simulation_and_both_architectures_on_one_simulator(
    simulation_and_training_records, tmp_path
):
    sim, *train = simulation_and_training_records["sweep"]
    assert sim["mode"] == "sim" and sim["num_envs"] == 3 and sim["shared_simulator"]
    assert [r["arch"] for r in train] == ["centralized", "decentralized"] and all(r["mode"] == "train" for r in train)
    for record in train:
        assert record["num_envs"] == 3 and record["sim_alone_env_steps_per_s"] == sim["env_steps_per_s"]
        assert record["fraction_of_sim_alone"] == pytest.approx(record["env_steps_per_s"] / sim["env_steps_per_s"])
        assert record["collect_s_per_iteration"] > 0 and record["update_s_per_iteration"] > 0
    # the plot takes sweep records like sim and train ones
    bench = importlib.import_module("hexnewton.study.benchmark")
    bench.plot_records(simulation_and_training_records["file"], tmp_path / "sweep.png")
    assert (tmp_path / "sweep.png").stat().st_size > 0


def test_the_robustness_record_times_a_grid_from_nothing_evaluated_and_counts_its_episodes(tmp_path):
    import shutil

    benchmark = importlib.import_module("hexnewton.study.benchmark")
    committed = REPO / "results/study"
    study = tmp_path / "study"
    (study / "train/flat").mkdir(parents=True)
    shutil.copy(committed / "study.json", study / "study.json")
    for name in ("centralized_s0", "decentralized_s0"):
        shutil.copytree(committed / "train/flat" / name, study / "train/flat" / name)
    out = tmp_path / "bench.json"
    argv = [f"study={study}", "mode=robustness", "perturbations=delay", "episodes=2", "grid_steps=10", "device=cpu"]
    assert benchmark.main([*argv, f"out={out}"]) == 0
    (record,) = json.loads(out.read_text())
    assert (record["levels"], record["controllers"], record["episodes"]) == (3, 2, 3 * 2 * 2)
    assert record["device"].startswith("cpu") and record["seconds"] > 0
    assert record["episodes_per_s"] == pytest.approx(record["episodes"] / record["seconds"])
    assert not (study / "eval").exists() and not (tmp_path / "logs").exists(), "nothing is written beside the study"


def test_the_evaluation_record_times_a_studys_controllers_side_by_side(tmp_path):
    """Three of the paper study's controllers on its untiled map, sampled as the study evaluates them: the record
    counts their worlds and times each part, writing nothing beside the study."""
    import shutil

    benchmark = importlib.import_module("hexnewton.study.benchmark")
    committed = REPO / "results/study_paper"
    study = tmp_path / "study"
    (study / "train/flat").mkdir(parents=True)
    shutil.copy(committed / "study.json", study / "study.json")
    for name in ("centralized_s0", "centralized_s1", "decentralized_s0"):
        shutil.copytree(committed / "train/flat" / name, study / "train/flat" / name)
    out = tmp_path / "bench.json"
    argv = [f"study={study}", "mode=evaluation", "eval_terrain=rough_010", "episodes=2", "steps=3", "device=cpu"]
    assert benchmark.main([*argv, f"out={out}"]) == 0
    (record,) = json.loads(out.read_text())
    assert (record["controllers"], record["worlds"], record["stochastic"], record["task"]) == (3, 6, True, None)
    for key in ("loop_s_per_step", "policy_s_per_step", "sim_s_per_step"):
        assert record[key] > 0
    assert record["episode_length_s"] == pytest.approx(record["loop_s_per_step"] * 1024)
    assert not (study / "eval").exists(), "nothing is written beside the study"


def test_the_launch_counter_counts_each_kind_by_name_and_puts_warp_back():
    import warp as wp

    benchmark = importlib.import_module("hexnewton.study.benchmark")

    @wp.kernel
    def add_one(x: wp.array[float]):
        x[wp.tid()] += 1.0

    x, y = wp.zeros(4, dtype=float, device="cpu"), wp.zeros(4, dtype=float, device="cpu")
    nothing = wp.zeros(0, dtype=float, device="cpu")
    originals = (wp.launch, wp.launch_tiled, wp.copy, wp.array.zero_, wp.array.fill_)
    with benchmark.LaunchCounter() as counter:
        for _ in range(3):
            wp.launch(add_one, dim=4, inputs=[x], device="cpu")
        wp.copy(y, x)
        wp.copy(y, src=nothing)  # no elements: nothing copied
        y.zero_()
        x.fill_(2.0)
        wp.launch(add_one, dim=0, inputs=[x], device="cpu")  # no threads: Warp launches nothing
        wp.launch(add_one, dim=(4, 0), inputs=[x], device="cpu")
        nothing.zero_()
    wp.launch(add_one, dim=4, inputs=[x], device="cpu")  # after the block: not counted, and warp's own again
    assert dict(counter.kinds) == {"kernel": 3, "copy": 1, "memset": 2, "empty": 4}
    assert list(counter.kernels.values()) == [3] and "add_one" in next(iter(counter.kernels))
    assert dict(counter.packages) == {__name__.split(".")[0]: 3}  # the module that defines add_one
    assert (wp.launch, wp.launch_tiled, wp.copy, wp.array.zero_, wp.array.fill_) == originals
    assert x.numpy().tolist() == [3.0] * 4


def test_the_launches_record_counts_the_solver_loop_as_it_ran(tmp_path):
    """mode=launches: a control step's launches by kind add up to its total, per physics step 1/substeps of it,
    and a solver capped at one iteration launches fewer than at ten (its loop is counted unrolled); a captured step
    is refused, naming the setting."""
    benchmark = importlib.import_module("hexnewton.study.benchmark")
    out = tmp_path / "launches.json"
    base = ["mode=launches", "num_envs=2", "steps=2", "device=cpu", "env.solver.use_cuda_graph=false", f"out={out}"]
    for cap in (1, 10):
        assert benchmark.main([*base, f"env.solver.iterations={cap}"]) == 0
    one, ten = json.loads(out.read_text())
    for record in (one, ten):
        assert sum(record["by_kind_per_control_step"].values()) == pytest.approx(record["launches_per_control_step"])
        per_physics = record["launches_per_control_step"] / record["substeps"]
        assert record["launches_per_physics_step"] == pytest.approx(per_physics)
        assert record["kernels_per_control_step"] and record["by_kind_per_control_step"]["kernel"] > 0
        by_package = record["kernels_per_control_step_by_package"]
        assert sum(by_package.values()) == pytest.approx(
            record["by_kind_per_control_step"]["kernel"] + record["by_kind_per_control_step"]["tiled_kernel"]
        )
        assert {"mujoco_warp", "newton", "hexnewton"} <= set(by_package)
    assert (one["solver_iterations_cap"], ten["solver_iterations_cap"]) == (1, 10)
    assert one["launches_per_control_step"] < ten["launches_per_control_step"]
    with pytest.raises(ConfigError, match="env.solver.use_cuda_graph=false"):
        benchmark.main(["mode=launches", "num_envs=2", "steps=1", "device=cpu", f"out={tmp_path / 'no.json'}"])
