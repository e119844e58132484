"""What training trusts on disk and on the command line: the checkpoint's own config on resume, one process per run
directory, names that stay inside their roots, values in their ranges, and no saved state of a diverged run."""

import csv
import importlib
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from hexnewton.config import from_yaml_text, load_config
from hexnewton.errors import ConfigError, TrainingDiverged
from hexnewton.rl.checkpoints import atomic_torch_save, read_checkpoint
from hexnewton.rl.training import build_training
from hexnewton.run_dirs import RunLock, remove_stale_temporaries
from hexnewton.sim.kernels import STAT_NAMES

SMALL = ["task=hexapod_rough", "device=cpu", "num_envs=4", "ppo.num_steps_per_env=4", "save_interval=1"]


def _trained_run(tmp_path, iterations=2):
    train = importlib.import_module("hexnewton.rl.train")
    assert train.main([*SMALL, f"max_iterations={iterations}", "run_name=r", f"log_root={tmp_path}"]) == 0
    return train, tmp_path / "hexapod_rough" / "r"


@pytest.mark.slow
def test_resume_takes_the_checkpoints_config_over_a_damaged_config_yaml(tmp_path, capsys):
    train, run_dir = _trained_run(tmp_path)
    stored = from_yaml_text(read_checkpoint(run_dir / "model_2.pt")["infos"]["config_yaml"], "checkpoint")
    text = (run_dir / "config.yaml").read_text()
    damages = {
        "": "differs from the checkpoint's config",  # an empty file reads as the schema's defaults
        "\n".join(text.splitlines()[: len(text.splitlines()) // 2]) + "\n": "differs from the checkpoint's config",
        "\x00\x01 binary": "cannot be read",
    }
    for iteration, (damaged, said) in enumerate(damages.items(), start=3):
        (run_dir / "config.yaml").write_text(damaged)
        capsys.readouterr()
        assert train.main([f"resume={run_dir}", f"max_iterations={iteration}"]) == 0
        err = capsys.readouterr().err
        assert said in err and "resuming with the config stored in" in err, err
        again = from_yaml_text((run_dir / "config.yaml").read_text(), "config.yaml")
        assert again.num_envs == stored.num_envs == 4 and again.env.terrain.name == stored.env.terrain.name
        assert again.max_iterations == iteration
    rows = list(csv.DictReader(open(run_dir / "progress.csv")))
    assert [int(r["env_steps"]) for r in rows] == [16 * k for k in range(1, 6)], "4 envs x 4 steps every iteration"
    (run_dir / "config.yaml").unlink()
    assert train.main([f"resume={run_dir}", "max_iterations=6"]) == 0
    assert "is missing" in capsys.readouterr().err


@pytest.mark.slow
def test_a_run_directory_belongs_to_one_run(tmp_path):
    train, run_dir = _trained_run(tmp_path, iterations=1)
    with pytest.raises(ConfigError, match="already exists; pick another run_name or continue it with resume="):
        train.main([*SMALL, "max_iterations=1", "run_name=r", f"log_root={tmp_path}"])
    held = RunLock(run_dir)  # another process training in it: the OS lock refuses a second one
    with pytest.raises(ConfigError, match=r"in use by another process \(pid \d+\)"):
        train.main([f"resume={run_dir}", "max_iterations=2"])
    held.unlock()
    (run_dir / ".model_7.pt.tmp-999999999").write_bytes(b"")  # a killed write's temporary file
    assert train.main([f"resume={run_dir}", "max_iterations=2"]) == 0
    assert not (run_dir / ".model_7.pt.tmp-999999999").exists()


def test_lock_and_stale_temporaries(tmp_path):
    lock = RunLock(tmp_path)
    with pytest.raises(ConfigError, match="in use"):
        RunLock(tmp_path)
    lock.unlock()
    RunLock(tmp_path).unlock()  # free again
    mine = tmp_path / ".progress.csv.tmp-1"  # pid 1 is alive: not stale
    gone = tmp_path / ".config.yaml.tmp-999999999"
    mine.write_text("x")
    gone.write_text("x")
    assert remove_stale_temporaries(tmp_path) == [gone] and mine.exists() and not gone.exists()


@pytest.mark.parametrize(
    "override, said",
    [
        ("run_name=../../x", "not a plain name"),
        ("run_name=/tmp/x", "not a plain name"),
        ("task=../tasks/hexapod_flat", "not a task name"),
        ("ppo.gamma=nan", "ppo.gamma must lie in (0, 1]"),
        ("seed=-1", "seed must lie in [0,"),
        ("ppo.num_mini_batches=0", "ppo.num_mini_batches must lie in (0,"),
        ("ppo.num_steps_per_env=0", "ppo.num_steps_per_env"),
        ("save_interval=0", "save_interval"),
        ("env.armature=-1", "env.armature must lie in [0,"),
        ("total_env_steps=-1", "total_env_steps"),
        ("env.episode_length=0", "env.episode_length"),
        ("env.physics_dt=nan", "env.physics_dt"),
        ("env.init_joint_noise=nan", "env.init_joint_noise"),
        ("ppo.learning_rate=inf", "ppo.learning_rate"),
    ],
)
def test_values_outside_their_range_are_refused(override, said):
    with pytest.raises(ConfigError) as info:
        load_config([override])
    assert said in str(info.value)


def test_a_diverged_learner_saves_nothing(tmp_path):
    runner, _ = build_training(load_config(SMALL), tmp_path)
    runner._open_logs()
    stats = np.zeros(len(STAT_NAMES))
    with pytest.raises(
        TrainingDiverged, match="diverged in iteration 1: non-finite value loss; nothing of it was saved"
    ):
        runner.finish_iteration(0, 5, stats, 0.1, 0.1, {"value": math.nan, "surrogate": 0.0}, 0.2, 1)
    assert not list(tmp_path.glob("model_*.pt")) and not (tmp_path / "progress.csv").exists()
    with torch.no_grad():
        next(runner.alg.actor.parameters()).view(-1)[0] = math.inf
    with pytest.raises(TrainingDiverged, match="non-finite parameters"):
        runner.save(tmp_path / "model_1.pt")
    assert not (tmp_path / "model_1.pt").exists()


def test_a_checkpoint_with_non_finite_weights_is_refused(tmp_path):
    runner, _ = build_training(load_config(SMALL), tmp_path)
    runner.save(tmp_path / "model_1.pt")
    data = read_checkpoint(tmp_path / "model_1.pt")
    name = next(iter(data["actor_state_dict"]))
    data["actor_state_dict"][name].view(-1)[:64] = math.nan
    atomic_torch_save(data, tmp_path / "model_2.pt")
    with pytest.raises(ConfigError, match=rf"non-finite parameters \(actor.{name}\)"):
        read_checkpoint(tmp_path / "model_2.pt")


@pytest.mark.slow
def test_a_resume_with_other_envs_trains_what_is_left_of_the_budget_and_tensorboard_shows_each_step_once(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train = importlib.import_module("hexnewton.rl.train")
    assert train.main([*SMALL, "total_env_steps=48", "run_name=r", f"log_root={tmp_path}"]) == 0  # 3 x 16 steps
    run_dir = tmp_path / "hexapod_rough" / "r"
    (run_dir / "model_3.pt").unlink()  # killed after logging iteration 3, before its checkpoint
    assert train.main([f"resume={run_dir}", "num_envs=8", "total_env_steps=96"]) == 0
    # 32 steps were taken by the checkpoint of iteration 2; 64 are left: two iterations of 8 envs x 4 steps
    assert read_checkpoint(run_dir / "model_4.pt")["infos"]["env_steps"] == 96
    assert not (run_dir / "model_5.pt").exists()
    events = EventAccumulator(str(run_dir))
    events.Reload()
    assert [e.step for e in events.Scalars("Perf/total_env_steps")] == [1, 2, 3, 4]
    assert [e.value for e in events.Scalars("Perf/total_env_steps")] == [16, 32, 64, 96]


def test_iterations_left_counts_the_steps_already_taken():
    train = importlib.import_module("hexnewton.rl.train")
    cfg = load_config(["num_envs=8", "ppo.num_steps_per_env=4", "total_env_steps=2048"])
    assert train.iterations_left(cfg, 10, 1280) == 24  # (2048 - 1280) / 32
    assert train.iterations_left(cfg, 10, 2048) == 0
    assert train.iterations_left(load_config(["max_iterations=12"]), 10, 0) == 2


def test_a_run_whose_steps_are_all_guarded_warns_then_stops(tmp_path, capsys):
    """max_lin_speed far below any motion: every step of every env is reset by the guard."""
    runner, env = build_training(load_config([*SMALL, "env.max_lin_speed=1e-6", "max_iterations=5"]), tmp_path)
    with pytest.raises(TrainingDiverged, match="reset by the guard in 3 iterations in a row"):
        runner.learn(5)
    assert "warning:" in capsys.readouterr().err
    assert runner.current_learning_iteration == 2, "stopped in the third iteration"


def test_progress_csv_holds_every_finished_iteration_as_it_trains_and_a_second_call_appends(tmp_path):
    """The file stays open while training: each row must reach the disk when its iteration ends (a reader, or a
    run killed there, sees it whole), a second training call appends under the same header, and every checkpoint
    holds the run's config."""
    from hexnewton.rl.training import train_learners

    runner, env = build_training(load_config([*SMALL, "max_iterations=4"]), tmp_path)
    seen = []

    def read_rows(done: int) -> None:
        with open(tmp_path / "progress.csv", newline="") as f:
            seen.append([int(row["iteration"]) for row in csv.DictReader(f)])

    train_learners([runner], env, 2, on_iteration=read_rows)
    train_learners([runner], env, 2, on_iteration=read_rows)
    assert seen == [[1], [1, 2], [1, 2, 3], [1, 2, 3, 4]]
    text = (tmp_path / "progress.csv").read_text()
    assert text.count("iteration,") == 1, "one header"
    for it in (1, 4):
        infos = read_checkpoint(tmp_path / f"model_{it}.pt")["infos"]
        assert from_yaml_text(infos["config_yaml"], "checkpoint").ppo.num_steps_per_env == 4


def test_truncate_progress_drops_the_rows_after_the_checkpoint(tmp_path):
    from hexnewton.run_dirs import truncate_progress

    (tmp_path / "progress.csv").write_bytes(b"iteration,mean_return\r\n1,0.5\r\n2,0.7\r\n3,0.9\r\n")
    truncate_progress(tmp_path, 2)
    assert (tmp_path / "progress.csv").read_bytes() == b"iteration,mean_return\r\n1,0.5\r\n2,0.7\r\n"
    truncate_progress(tmp_path / "absent", 2)  # no file: nothing to do


def test_outputs_of_a_committed_run_go_under_logs_not_into_results(tmp_path):
    from hexnewton.run_dirs import COMMITTED_RESULTS, outputs_beside

    committed = COMMITTED_RESULTS / "study" / "train" / "flat" / "centralized_s0"
    assert outputs_beside(committed) == Path("logs") / "from_results" / "study" / "train" / "flat" / "centralized_s0"
    assert outputs_beside(tmp_path / "my_run") == tmp_path / "my_run"


def test_a_run_whose_worlds_stop_moving_warns_then_stops(tmp_path, capsys):
    """Three of four worlds whose simulation stops (their bodies put back where they were after every step): the run
    says so once, and stops when more than half its worlds stay frozen for three iterations in a row."""
    runner, env = build_training(load_config([*SMALL, "max_iterations=6"]), tmp_path)
    held = env.body_poses()[:3].clone()
    step = env.step

    def stopped_step(actions):
        out = step(actions)
        env.body_poses()[:3] = held
        return out

    env.step = stopped_step
    with pytest.raises(TrainingDiverged, match="worlds were frozen .* in 3 iterations in a row"):
        runner.learn(6)
    err = capsys.readouterr().err
    assert "3 of 4 worlds did not move at all over iteration 1's rollout" in err
    assert runner.current_learning_iteration == 2, "stopped in the third iteration"


def test_a_moving_run_has_no_frozen_worlds(tmp_path, capsys):
    runner, _ = build_training(load_config([*SMALL, "max_iterations=2"]), tmp_path)
    runner.learn(2)
    assert "did not move" not in capsys.readouterr().err
