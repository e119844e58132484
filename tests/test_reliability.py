"""Reliability: the non-finite guard, atomic checkpoints, resuming after SIGKILL, CPU determinism."""

import importlib
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import warp as wp
from conftest import REPO, make_env
from rsl_rl.utils import check_nan

from hexnewton.config import load_config
from hexnewton.errors import ConfigError
from hexnewton.rl.checkpoints import atomic_torch_save, newest_valid_checkpoint, read_checkpoint
from hexnewton.rl.training import build_training


def test_nan_in_one_env_resets_only_that_env():
    reference, guarded = make_env(3, seed=2), make_env(3, seed=2)
    generator = torch.Generator().manual_seed(0)
    for step in range(8):
        actions = torch.rand(3, 18, generator=generator) * 2 - 1
        if step == 3:
            wp.to_torch(guarded.state_0.joint_qd).view(3, -1)[1, 7] = float("nan")
        obs_ref, rew_ref, _, _ = reference.step(actions)
        obs, rew, dones, extras = guarded.step(actions)
        check_nan(obs, rew, dones)  # rsl-rl's own NaN check never fires
        assert (
            torch.isfinite(obs["policy"]).all()
            and torch.isfinite(obs["privileged"]).all()
            and torch.isfinite(rew).all()
        )
        # the other envs' trajectories are bit-identical to a run without the NaN
        assert torch.equal(obs["policy"][[0, 2]], obs_ref["policy"][[0, 2]])
        assert torch.equal(rew[[0, 2]], rew_ref[[0, 2]])
        if step == 3:
            assert dones.tolist() == [0, 1, 0]
            assert extras["time_outs"].tolist() == [0, 1, 0], "a guarded reset is bootstrapped, not punished"
            assert rew[1] == 0.0
            assert guarded.final_episode_buf[1, 3].item() == 5.0
    assert guarded.pop_guard_count() == 1 and reference.pop_guard_count() == 0


def test_training_survives_a_nan_env():
    cfg = load_config(["num_envs=4", "ppo.num_steps_per_env=6", "max_iterations=2"])
    runner, env = build_training(cfg, log_dir=None)
    step = env.step
    calls = {"n": 0}

    def poisoned_step(actions):
        calls["n"] += 1
        if calls["n"] == 3:
            wp.to_torch(env.state_0.joint_q).view(4, -1)[2, 9] = float("inf")
        return step(actions)

    env.step = poisoned_step
    runner.learn(2)
    assert runner.history[0]["guarded_resets"] == 1
    for p in list(runner.alg.actor.parameters()) + list(runner.alg.critic.parameters()):
        assert torch.isfinite(p).all()


def test_atomic_save_keeps_the_old_checkpoint_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "model_1.pt"
    atomic_torch_save({"value": 1}, path)

    def broken_save(obj, f):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError):
        atomic_torch_save({"value": 2}, path)
    monkeypatch.undo()
    assert torch.load(path)["value"] == 1


def test_corrupt_checkpoints_are_named_and_skipped(tmp_path):
    (tmp_path / "model_9.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="model_9.pt"):
        read_checkpoint(tmp_path / "model_9.pt")
    with pytest.raises(ConfigError, match="no valid checkpoint"):
        newest_valid_checkpoint(tmp_path)


@pytest.mark.slow
def test_sigkill_while_checkpointing_then_resume(tmp_path):
    args = [
        "task=hexapod_flat",
        "device=cpu",
        "num_envs=4",
        "ppo.num_steps_per_env=4",
        "max_iterations=400",
        "save_interval=1",
        "run_name=killed",
        f"log_root={tmp_path}",
    ]
    run_dir = tmp_path / "hexapod_flat" / "killed"
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "scripts" / "train.py"), *args],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.time() + 240
        while time.time() < deadline and len(list(run_dir.glob("model_*.pt"))) < 4:
            time.sleep(0.05)
        assert len(list(run_dir.glob("model_*.pt"))) >= 4, "training did not start writing checkpoints"
        proc.send_signal(signal.SIGKILL)  # checkpoints are written every iteration: likely mid-write
    finally:
        proc.wait(timeout=30)
    checkpoints = sorted(run_dir.glob("model_*.pt"), key=lambda p: int(p.stem.split("_")[1]))
    for path in checkpoints:
        read_checkpoint(path)  # every file that carries the name is complete
    last = int(checkpoints[-1].stem.split("_")[1])
    resumed = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "train.py"), f"resume={run_dir}", f"max_iterations={last + 2}"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"at iteration {last + 1}" in resumed.stdout
    assert f"it {last + 1:5d}/{last + 2}" in resumed.stdout
    data = read_checkpoint(run_dir / f"model_{last + 2}.pt")
    assert data["iter"] == last + 2


def _train_twice(seed):
    cfg = load_config(["num_envs=4", "ppo.num_steps_per_env=8", f"seed={seed}", "env.init_joint_noise=0.05"])
    runner, _ = build_training(cfg, log_dir=None)
    runner.learn(2)
    return {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}


def test_same_seed_gives_identical_parameters_on_cpu():
    first, second, other = _train_twice(3), _train_twice(3), _train_twice(4)
    assert all(torch.equal(first[k], second[k]) for k in first)
    assert not all(torch.equal(first[k], other[k]) for k in first)


class _RunsCode:
    """A pickled object whose loading would call ``Path.touch`` on a marker file: what a crafted checkpoint does."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        from pathlib import Path

        return (Path.touch, (Path(self.marker),))


def test_a_crafted_checkpoint_is_refused_without_running_its_code(tmp_path):
    """Checkpoints are read as tensors and plain data only: one whose pickle would run code is refused, the code is
    not run (no marker appears), and every committed checkpoint still loads."""
    import subprocess

    from conftest import REPO

    from hexnewton.errors import ConfigError
    from hexnewton.rl.checkpoints import CHECKPOINT_FORMAT, read_checkpoint

    marker = tmp_path / "code_ran"
    crafted = tmp_path / "model_1.pt"
    torch.save({"infos": {"format": CHECKPOINT_FORMAT}, "payload": _RunsCode(marker)}, crafted)
    with pytest.raises(ConfigError, match="holds objects other than tensors and plain data"):
        read_checkpoint(crafted)
    assert not marker.exists()
    tracked = subprocess.run(
        ["git", "ls-files", "*model_*.pt"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    committed = [REPO / f for f in tracked if re.fullmatch(r"model_\d+\.pt", Path(f).name)]  # not the exports
    assert len(committed) >= 60
    for path in committed:
        assert read_checkpoint(path)["infos"]["format"] == CHECKPOINT_FORMAT


@pytest.mark.slow
def test_crash_test_kills_training_and_evaluation_and_checks_every_resume(tmp_path):
    """scripts/crash_test.py at two kills (one in training, one in evaluation): its record counts what it checked."""

    out = tmp_path / "crash.json"
    assert (
        importlib.import_module("hexnewton.rl.crash_test").main(["kills=2", "eval_every=2", "max_wait=1", f"out={out}"])
        == 0
    )
    record = json.loads(out.read_text())
    assert record["kills"] == 2 and record["kills_in_training"] == 1 and record["kills_in_evaluation"] == 1
    assert record["unreadable_checkpoints"] == 0 and record["partial_evaluation_files"] == 0
    assert record["inconsistent_env_steps"] == 0 and record["trials"][0]["checkpoints"] >= 1
    # the last kill's recovery is checked too: one more resume, for one iteration, after the newest checkpoint
    assert record["trials"][-1]["trial"] == "final resume"
    assert record["resumes"] == record["resumes_continuing_correctly"] == 1
