"""Bad input: each case exits non-zero with one clear line naming what is accepted, and writes no run."""

import importlib
import xml.etree.ElementTree as ET

import pytest
import torch
from conftest import run_script, script_main

from hexnewton.errors import ConfigError
from hexnewton.robot import DEFAULT_URDF


def assert_refused(result, *needles):
    assert result.returncode == 2, (result.returncode, result.stdout[-500:], result.stderr[-1500:])
    message = result.stderr.strip().splitlines()[-1]
    assert message.startswith("error: ")
    for needle in needles:
        assert needle in message, message


TRAIN = importlib.import_module("hexnewton.rl.train")


def train_args(tmp_path, *args):
    return ["device=cpu", "num_envs=4", "max_iterations=1", f"log_root={tmp_path / 'logs'}", *args]


def train(tmp_path, *args):
    """The real command line: a subprocess, for the exit code and the one-line message."""
    return run_script("train.py", *train_args(tmp_path, *args), cwd=tmp_path)


def refused_in_process(tmp_path, *args) -> str:
    with pytest.raises(ConfigError) as info:
        TRAIN.main(train_args(tmp_path, *args))
    message = str(info.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize(
    "args,needles",
    [
        (["task=hexapod_moon"], ["unknown task 'hexapod_moon'", "hexapod_flat", "hexapod_rough"]),
        (["num_env=8"], ["unknown argument 'num_env'", "did you mean 'num_envs'"]),
        (["env.decimaton=4"], ["env.decimaton", "env.decimation"]),
        (["num_envs=lots"], ["num_envs"]),
        (["num_envs=-4"], ["num_envs must be a positive"]),
        (["arch=modular"], ["unknown arch 'modular'", "centralized", "decentralized"]),
        (["graph=ring"], ["unknown neighbour graph 'ring'", "local"]),
        (["env.action_mode=velocity"], ["env.action_mode", "torque", "position"]),
        (["env.solver.contacts=physx"], ["unknown env.solver.contacts 'physx'", "auto", "mujoco", "newton"]),
        (
            ["env.solver.height_field_colliders=legs"],
            ["unknown env.solver.height_field_colliders 'legs'", "all", "feet_and_body"],
        ),
        (["env.solver.solver=pgs"], ["unknown env.solver.solver 'pgs'", "newton", "cg"]),
        (["env.solver.contact_gap=0"], ["env.solver.contact_gap must be a positive distance in metres, got 0"]),
        (["device=cuda"], ["no CUDA GPU"]),
        (["env.terrain.name=moon"], ["unknown terrain 'moon'", "diamond_square", "flat"]),
        (["task=hexapod_rough", "env.terrain.params.max_height=-0.1"], ["max_height must be > 0"]),
        (["nonsense"], ["not key=value"]),
        (
            ["task=hexapod_flat_paper", "num_envs=1", "ppo.num_steps_per_env=8"],
            ["1 x 8 = 8 samples per update", "at least ppo.num_mini_batches (32)"],
        ),
        (  # the paper profile normalizes advantages per minibatch: one sample has no spread
            ["task=hexapod_flat_paper", "num_envs=2", "ppo.num_steps_per_env=16"],
            ["needs at least 2 samples per minibatch, got 32 samples per update", "for 32 minibatches"],
        ),
    ],
)
def test_train_refuses_bad_input(tmp_path, args, needles):
    if args == ["device=cuda"] and torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    message = refused_in_process(tmp_path, *args)
    for needle in needles:
        assert needle in message, message
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").rglob("*")), "a refused run left files"


@pytest.mark.parametrize(
    "args,needles",
    [
        (["task=hexapod_moon"], ["unknown task 'hexapod_moon'", "hexapod_flat"]),
        (["num_env=8"], ["num_envs"]),
    ],
)
def test_command_line_exits_non_zero_with_one_line(tmp_path, args, needles):
    assert_refused(train(tmp_path, *args), *needles)
    assert not (tmp_path / "logs").exists()


def test_urdf_missing_a_leg_joint(tmp_path):
    root = ET.parse(DEFAULT_URDF).getroot()
    root.remove(next(j for j in root.findall("joint") if j.get("name") == "lr_tibia"))
    broken = tmp_path / "three_legs.urdf"
    ET.ElementTree(root).write(broken)
    message = refused_in_process(tmp_path, f"env.urdf={broken}")
    assert "lr_tibia" in message and "18 revolute joints" in message
    assert not (tmp_path / "logs").exists()


def test_height_field_with_nan(tmp_path):
    import numpy as np

    from hexnewton.errors import ConfigError
    from hexnewton.sim.terrains import Terrain, make_terrain, register_terrain

    @register_terrain("_bad_input_nan")
    def nan_field(seed: int = 0) -> Terrain:
        h = np.full((5, 5), 0.01, np.float32)
        h[2, 2] = np.inf
        return Terrain(heights=h, size_x=1.0, size_y=1.0, spawn_box=(0, 0, 0, 0))

    with pytest.raises(ConfigError, match="non-finite"):
        make_terrain("_bad_input_nan")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_ckpt")
    # in this process: a subprocess would spend ~13 s importing Newton and Warp (the command line is test_cli's)
    assert (
        TRAIN.main(
            [
                "device=cpu",
                "num_envs=4",
                "max_iterations=1",
                "ppo.num_steps_per_env=4",
                "run_name=ok",
                f"log_root={root}",
            ]
        )
        == 0
    )
    return root / "hexapod_flat" / "ok" / "model_1.pt"


@pytest.mark.parametrize("script", ["play", "evaluate"])
def test_missing_and_foreign_checkpoints(tmp_path, script):
    main = script_main(script)

    def refused(*args):
        with pytest.raises(ConfigError) as info:
            main(list(args))
        return str(info.value)

    assert "does not exist" in refused(f"checkpoint={tmp_path / 'nope.pt'}")
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    assert "not a hexnewton checkpoint" in refused(f"checkpoint={foreign}")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00\x01 not torch")
    assert "cannot be read" in refused(f"checkpoint={garbage}")
    assert "checkpoint=" in refused()


@pytest.mark.parametrize(
    "script,flag",
    [
        ("play", "usd"),
        ("play", "gif"),
        ("play", "stochastic"),
        ("evaluate", "stochastic"),
        ("study", "batched_updates"),
    ],
)
def test_true_false_flags_refuse_other_words(tmp_path, script, flag):
    """A flag such as ``stochastic=maybe`` is refused by name, before any work, instead of silently meaning false
    (true/false, yes/no, on/off and 1/0 are the words, as in the config)."""
    with pytest.raises(ConfigError) as info:
        where = f"out={tmp_path / 'study'}" if script == "study" else f"checkpoint={tmp_path / 'model_1.pt'}"
        script_main(script)([where, f"{flag}=maybe", "device=cpu"])
    assert str(info.value) == f"{flag} must be true or false, not 'maybe'"
    assert not any(tmp_path.iterdir()), "a refused run left files"


def test_checkpoint_played_as_the_other_architecture(checkpoint, tmp_path):
    with pytest.raises(ConfigError) as info:
        importlib.import_module("hexnewton.evaluation.play").main(
            [f"checkpoint={checkpoint}", "arch=centralized", "steps=2"]
        )
    assert "decentralized" in str(info.value) and "centralized" in str(info.value)
    assert not (checkpoint.parent / "rollouts").exists()


def test_resume_into_another_architecture(checkpoint, tmp_path):
    with pytest.raises(ConfigError) as info:
        TRAIN.main([f"resume={checkpoint.parent}", "arch=centralized"])
    assert "decentralized" in str(info.value) and "centralized" in str(info.value)
    with pytest.raises(ConfigError, match="neither a checkpoint file nor a run directory"):
        TRAIN.main([f"resume={tmp_path / 'nothing_here'}"])


def test_deterministic_mode_that_cannot_compile_is_named(monkeypatch):
    """Warp refuses to compile some newton/MuJoCo Warp kernels in deterministic mode: one line naming the switch."""
    import newton
    import warp as wp

    from hexnewton.config import EnvCfg, SolverCfg
    from hexnewton.sim.env import HexapodEnv

    def refuse(self, *args, **kwargs):
        raise wp.WarpDeterminismError(
            'Error while parsing function "k":\n    a[i] += b[i]\n;Deterministic mode cannot compile this kernel.'
        )

    monkeypatch.setattr(newton.solvers.SolverMuJoCo, "__init__", refuse)
    with pytest.raises(ConfigError) as info:
        HexapodEnv(EnvCfg(solver=SolverCfg(deterministic=True)), 2, device="cpu")
    message = str(info.value)
    assert "\n" not in message and "env.solver.deterministic=false" in message and 'function "k"' in message


def test_actor_only_checkpoint_evaluates_like_the_full_one_but_cannot_resume(checkpoint, tmp_path):
    import shutil

    from tensordict import TensorDict

    from hexnewton.evaluation.episodes import load_actor
    from hexnewton.layout import ACTOR_TERMS, ObservationLayout
    from hexnewton.rl.checkpoints import save_actor_only

    run = tmp_path / "run"
    shutil.copytree(checkpoint.parent, run)
    slim = run / "model_1.pt"
    save_actor_only(checkpoint, slim)
    assert slim.stat().st_size < checkpoint.stat().st_size / 2
    obs = TensorDict({"policy": torch.randn(5, ObservationLayout(ACTOR_TERMS).dim)}, batch_size=[5])
    with torch.no_grad():
        assert torch.equal(load_actor(slim, obs, "cpu")(obs), load_actor(checkpoint, obs, "cpu")(obs))
    assert (
        importlib.import_module("hexnewton.evaluation.evaluate").main(
            [f"checkpoint={slim}", "episodes=2", "device=cpu", "env.episode_length=10"]
        )
        == 0
    )
    assert (run / "eval" / "model_1_flat.csv").is_file()
    with pytest.raises(ConfigError, match="holds only the actor"):
        TRAIN.main([f"resume={run}", "max_iterations=2"])


def test_torchrun_ranks_get_their_own_gpu_seed_and_shared_run_name(monkeypatch):
    """What torchrun's environment turns into per rank (the multi-GPU run itself needs GPUs and NCCL)."""
    import os

    environ = {
        k: v for k, v in os.environ.items() if k not in ("WORLD_SIZE", "NCCL_NVLS_ENABLE", "NVSHMEM_DISABLE_NVLS")
    }
    monkeypatch.setattr(os, "environ", environ)  # the NCCL settings it writes stay in this test
    assert TRAIN.distributed_overrides(["device=cuda"]) == (["device=cuda"], 0, 1)
    environ.update(WORLD_SIZE="4", RANK="3", LOCAL_RANK="1", TORCHELASTIC_RUN_ID="job7")
    argv, rank, world = TRAIN.distributed_overrides(["device=cuda", "seed=10", "arch=centralized"])
    assert (rank, world) == (3, 4)
    assert argv[-3:] == ["device=cuda:1", "seed=13", "run_name=centralized_ippo_s10_job7"]
    assert environ["NCCL_NVLS_ENABLE"] == "0" and environ["NVSHMEM_DISABLE_NVLS"] == "1"
    with pytest.raises(ConfigError, match="needs device=cuda"):
        TRAIN.distributed_overrides(["device=cpu"])


def test_compiled_update_of_the_decentralized_controller_on_cuda_is_refused_under_the_adaptive_rate():
    """ppo.compile_update=true where it was measured to train another controller (the decentralized one on CUDA,
    under the KL-adaptive rate) is refused when the configuration is read; a fixed rate (the paper profile's), the
    centralized controller and the CPU accept it."""
    from hexnewton.config import load_config

    refused = "ppo.compile_update=true is refused for arch=decentralized with ppo.schedule=adaptive on CUDA"
    with pytest.raises(ConfigError, match=refused):
        load_config(["device=cuda", "arch=decentralized", "ppo.compile_update=true"])
    fixed = ["device=cuda", "arch=decentralized", "ppo.compile_update=true", "ppo.schedule=fixed"]
    assert load_config(fixed).ppo.compile_update
    assert load_config(["task=hexapod_flat_paper", "device=cuda", "ppo.compile_update=true"]).ppo.compile_update
    assert load_config(["device=cuda", "arch=centralized", "ppo.compile_update=true"]).ppo.compile_update
    assert load_config(["device=cpu", "arch=decentralized", "ppo.compile_update=true"]).ppo.compile_update
    assert not load_config(["device=cuda", "arch=decentralized"]).ppo.compile_update
