"""The researcher's entry points, end to end on the CPU at tiny sizes: train, resume, play, evaluate. Training and
playing run as real commands (subprocesses); resuming and evaluating call the same scripts' ``main`` in this process,
since each subprocess spends ~13 s importing Newton and Warp (resuming as a command: test_reliability's SIGKILL
test)."""

import csv
import importlib
import json
import shutil

import numpy as np
import pytest
import torch
from conftest import run_script

from hexnewton.errors import ConfigError


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    result = run_script(
        "train.py",
        "task=hexapod_flat",
        "device=cpu",
        "num_envs=16",
        "max_iterations=3",
        "run_name=cli",
        f"log_root={root}",
        cwd=root,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    return root, root / "hexapod_flat" / "cli", result.stdout


@pytest.mark.slow
def test_train_writes_checkpoint_events_config_and_progress(trained):
    _, run, stdout = trained
    assert (run / "model_3.pt").is_file()
    assert list(run.glob("events.out.tfevents.*"))
    assert "arch: decentralized" in (run / "config.yaml").read_text()
    rows = list(csv.DictReader(open(run / "progress.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert "it     3/3" in stdout and "steps/s" in stdout and "ETA" in stdout


def test_tensorboard_has_the_named_scalars(trained):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _, run, _ = trained
    acc = EventAccumulator(str(run))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in ("Loss/surrogate", "Loss/value", "Perf/env_steps_per_s", "Loss/learning_rate"):
        assert tag in tags, tag


def test_resume_continues_at_the_next_iteration(trained, tmp_path, capsys):
    import shutil

    root, run, _ = trained
    copy = tmp_path / "hexapod_flat" / "cli"
    shutil.copytree(run, copy)
    assert importlib.import_module("hexnewton.rl.train").main([f"resume={copy}", "max_iterations=4"]) == 0
    stdout = capsys.readouterr().out
    assert "at iteration 4" in stdout and "it     4/4" in stdout
    assert (copy / "model_4.pt").is_file()
    rows = list(csv.DictReader(open(copy / "progress.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]


@pytest.mark.slow
def test_play_writes_rollouts_gif_usd_and_exports(trained, tmp_path):
    _, run, _ = trained
    result = run_script("play.py", f"checkpoint={run / 'model_3.pt'}", "episodes=2", "steps=12", cwd=run)
    assert result.returncode == 0, result.stderr[-2000:]
    data = np.load(run / "rollouts" / "model_3_flat.npz")
    steps = data["time"].shape[0]
    assert 1 <= steps <= 12
    assert data["joint_positions"].shape == (steps, 2, 18)
    assert data["body_poses"].shape == (steps, 2, 19, 7)
    assert data["foot_contacts"].shape == (steps, 2, 6)
    assert data["actions"].shape == (steps, 2, 18) and data["rewards"].shape == (steps, 2)
    assert list(data["joint_names"][:3]) == ["lf_coxa", "lf_femur", "lf_tibia"]
    assert (run / "rollouts" / "model_3_flat.gif").stat().st_size > 1000
    from PIL import Image

    with Image.open(run / "rollouts" / "model_3_flat.gif") as gif:  # every other control step of 40 ms: real time
        assert gif.n_frames > 1 and gif.info["duration"] == 80
    usd = (run / "rollouts" / "model_3_flat.usda").read_text()
    assert usd.startswith("#usda")
    spec = json.loads((run / "exported" / "model_3_policy_spec.json").read_text())
    assert spec["checkpoint"].endswith("model_3.pt") and spec["checkpoint_iteration"] == 3
    import onnx
    from onnx.reference import ReferenceEvaluator

    alone = tmp_path / "alone.onnx"  # the ONNX file runs on its own, copied without anything beside it
    shutil.copy(run / "exported" / "model_3_policy.onnx", alone)
    assert not (run / "exported" / "model_3_policy.onnx.data").exists()
    obs = np.zeros((1, spec["observation"]["dim"]), dtype=np.float32)
    actions = ReferenceEvaluator(onnx.load(str(alone))).run(None, {"obs": obs})[0]
    assert actions.shape == (1, 18) and np.isfinite(actions).all()
    for name in ("model_3_policy.pt", "model_3_policy.onnx", "model_3_policy_spec.json"):
        assert (run / "exported" / name).is_file()


@pytest.mark.slow
def test_evaluate_writes_per_episode_csv(trained, capsys):
    _, run, _ = trained
    # an override of an untyped field (terrain params) is parsed as a number, not passed on as text
    assert (
        importlib.import_module("hexnewton.evaluation.evaluate").main(
            [
                f"checkpoint={run / 'model_3.pt'}",
                "terrain=rough_005",
                "episodes=4",
                "env.episode_length=30",
                "env.terrain.params.max_height=0.025",
            ]
        )
        == 0
    )
    rows = list(csv.DictReader(open(run / "eval" / "model_3_rough_005.csv")))
    assert len(rows) == 4
    assert {"return", "length", "distance", "mean_velocity", "end_reason"} <= set(rows[0])
    assert all(0 < int(r["length"]) <= 30 for r in rows)
    assert "rough_005: return" in capsys.readouterr().out
    # evaluated again under the same default name: refused before the work unless replace=true, which says it
    with pytest.raises(
        ConfigError, match="already holds an evaluation of 4 episodes; give another out= or replace=true"
    ):
        importlib.import_module("hexnewton.evaluation.evaluate").main(
            [f"checkpoint={run / 'model_3.pt'}", "terrain=rough_005", "episodes=2"]
        )
    for bad in (run / "eval", run / "eval" / "model_3_rough_005.json"):  # a folder, or a file that is not a .csv
        with pytest.raises(ConfigError, match="must name a .csv file"):
            importlib.import_module("hexnewton.evaluation.evaluate").main(
                [f"checkpoint={run / 'model_3.pt'}", f"out={bad}"]
            )
    assert (
        importlib.import_module("hexnewton.evaluation.evaluate").main(
            [
                f"checkpoint={run / 'model_3.pt'}",
                "terrain=rough_005",
                "episodes=2",
                "env.episode_length=10",
                "replace=true",
            ]
        )
        == 0
    )
    assert "replaced an earlier evaluation there, of 4 episodes" in capsys.readouterr().out
    assert len(list(csv.DictReader(open(run / "eval" / "model_3_rough_005.csv")))) == 2


def test_plot_run_draws_progress_columns_and_names_a_missing_one(trained, tmp_path):
    _, run_dir, _ = trained
    out = tmp_path / "progress.png"
    result = run_script(
        "plot_run.py", f"run={run_dir}", "columns=mean_return,collect_s,update_s", f"out={out}", cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr[-1500:]
    assert out.stat().st_size > 5000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = run_script(
        "plot_run.py", f"run={run_dir}", "columns=mean_return,no_such_column", f"out={tmp_path / 'x.png'}", cwd=tmp_path
    )
    assert result.returncode == 2 and "no_such_column" in result.stderr and "mean_return" in result.stderr
    assert not (tmp_path / "x.png").exists()


def test_plot_run_overlays_runs_against_training_time(trained, tmp_path):
    """A PPO run beside another trainer's progress.csv (SHAC's columns, episodes not yet finished: empty cells),
    against the summed collection and update times."""
    from hexnewton.study.plots import read_progress, wall_clock

    _, run_dir, _ = trained
    other = tmp_path / "shac_run" / "progress.csv"
    other.parent.mkdir()
    other.write_text(
        "iteration,env_steps,mean_return,mean_step_reward,collect_s,update_s\n1,64,,0.01,1.0,0.5\n2,128,3.5,0.02,2.0,0.5\n"
    )
    assert wall_clock(read_progress(other)).tolist() == [1.5, 4.0]
    thinned = tmp_path / "thinned.csv"  # rows 2-9 left out: row 10 stands for iterations 2 to 10
    thinned.write_text("iteration,env_steps,collect_s,update_s\n1,64,1.0,0.5\n10,640,2.0,0.5\n")
    assert wall_clock(read_progress(thinned)).tolist() == [1.5, 1.5 + 9 * 2.5]
    out = tmp_path / "both.png"
    result = run_script(
        "plot_run.py",
        f"run={run_dir},{other.parent}",
        "columns=mean_return",
        "x=wall_clock",
        f"out={out}",
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr[-1500:]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = run_script("plot_run.py", f"run={run_dir}", "x=time", cwd=tmp_path)
    assert result.returncode == 2 and "env_steps" in result.stderr and "wall_clock" in result.stderr


def test_fast_task_is_the_papers_budget_in_40_iterations_and_trains():
    """tasks/hexapod_flat_fast.yaml (the < 20 s run): 5.12 M env steps as 40 iterations of 4096 envs x 32
    steps; at a tiny size its settings train on the CPU (the captured update runs eagerly there)."""
    import torch

    from hexnewton.config import iterations_for, load_config
    from hexnewton.rl.training import build_training

    cfg = load_config(["task=hexapod_flat_fast"])
    assert (cfg.num_envs, cfg.ppo.num_steps_per_env, iterations_for(cfg)) == (4096, 32, 40)
    assert cfg.total_env_steps == 5_120_000 and cfg.env.terrain.name == "flat"
    runner, _ = build_training(load_config(["task=hexapod_flat_fast", "num_envs=8"]), log_dir=None)
    before = [p.detach().clone() for p in runner.alg.actor.parameters()]
    runner.learn(1)
    assert not all(torch.equal(a, b) for a, b in zip(before, runner.alg.actor.parameters()))


@pytest.mark.parametrize("script", ["train.py", "study.py", "report.py"])
def test_help_prints_the_scripts_usage(script, tmp_path):
    result = run_script(script, "--help", cwd=tmp_path)
    assert result.returncode == 0 and "python scripts/" + script.split(".")[0] in result.stdout, result.stderr[-500:]
    assert not list(tmp_path.iterdir()), "--help writes nothing"


def test_study_on_a_machine_without_cuda_says_so(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    result = run_script("study.py", "seeds=1", f"out={tmp_path / 's'}", cwd=tmp_path)
    assert result.returncode == 2 and "torch sees no CUDA device here; give device=cpu" in result.stderr
    assert not (tmp_path / "s").exists()


def test_a_listed_option_of_truth_values_gives_one_per_item_and_refuses_other_words():
    from hexnewton.cli import Option

    option = Option("recorded", bool, [True], "both ways", listed=True)
    assert option.parse("true,false") == [True, False]
    assert option.parse("false") == [False]
    with pytest.raises(ConfigError, match="recorded must be true or false, not 'maybe'"):
        option.parse("true,maybe")


def test_checkpoint_curves_evaluate_each_checkpoint_once_beside_its_env_steps_and_training_time(
    trained, tmp_path, capsys
):
    """scripts/checkpoint_curves.py: every model_<N>.pt of a run evaluated (evaluate.py's files), put beside the env
    steps and the summed collect_s + update_s of progress.csv at that iteration, and drawn; a second call keeps the
    evaluations it finds."""
    from hexnewton.study import checkpoint_curves
    from hexnewton.study.plots import read_progress

    _, run, _ = trained
    copy = tmp_path / "runs" / "cli"
    shutil.copytree(run, copy)
    shutil.copy(copy / "model_3.pt", copy / "model_1.pt")  # a second checkpoint (its weights do not matter here)
    out = tmp_path / "curves"
    argv = [f"runs={copy}", "episodes=2", "device=cpu", f"out={out}", "env.episode_length=8"]
    assert checkpoint_curves.main(argv) == 0
    rows = json.loads((out / "evaluations.json").read_text())["cli"]
    progress = read_progress(copy / "progress.csv")
    assert [r["iteration"] for r in rows] == [1, 3]
    for row in rows:
        at = int(np.flatnonzero(progress["iteration"] == row["iteration"])[0])
        assert row["env_steps"] == int(progress["env_steps"][at])
        expected = (progress["collect_s"][: at + 1] + progress["update_s"][: at + 1]).sum()
        assert row["training_s"] == pytest.approx(expected)
        summary = json.loads((out / "cli" / f"model_{row['iteration']}_flat.json").read_text())
        assert row["mean_return"] == summary["mean_return"] and summary["episodes"] == 2
    assert (out / "curves.png").stat().st_size > 10_000
    kept = {p: p.stat().st_mtime_ns for p in (out / "cli").glob("*.json")}
    capsys.readouterr()
    assert checkpoint_curves.main(argv) == 0
    assert "model_" not in capsys.readouterr().out.split("checkpoints ->")[0], "nothing evaluated again"
    assert {p: p.stat().st_mtime_ns for p in kept} == kept
    with pytest.raises(ConfigError, match="no model_<N>.pt"):
        checkpoint_curves.main([f"runs={tmp_path}", f"out={out}"])
