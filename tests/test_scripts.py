"""The scripts' one argument system (hexnewton.cli.Option): typed options checked before any work, one-line errors
naming the nearest valid names, --help without heavy imports, device=auto; and play / evaluate on a terrain of the
user's own, registered in a module file, run as a user runs them (subprocesses)."""

import csv
import importlib
import json
import shutil
import subprocess
import sys

import pytest
import torch
from conftest import REPO, USER_SCRIPTS, run_script, script_options
from omegaconf import OmegaConf

from hexnewton.cli import Option, parse_options
from hexnewton.config import CONFIG_KEYS, config_help, config_names, load_config
from hexnewton.errors import ConfigError

HEAVY = ("torch", "warp", "newton", "rsl_rl", "mujoco_warp")
CHECKPOINT = REPO / "results" / "hexapod_flat_h200" / "decentralized" / "model_157.pt"

USER_TERRAIN = '''
import numpy as np
from hexnewton.sim.terrains import Terrain, edge_spawn_box, register_terrain


@register_terrain("test_ramp")
def ramp(seed: int = 0, slope: float = 0.02, size: float = 20.0, resolution: int = 257) -> Terrain:
    """A plane rising along +x by ``slope`` [m per m]."""
    x = np.linspace(-size / 2, size / 2, resolution)
    heights = np.tile((x + size / 2) * slope, (resolution, 1)).astype(np.float32)
    return Terrain(heights=heights, size_x=size, size_y=size, spawn_box=edge_spawn_box(size))
'''


@pytest.mark.parametrize("script", USER_SCRIPTS)
def test_help_lists_every_option_without_importing_torch_warp_or_newton(script, tmp_path):
    probe = (
        "import runpy, sys\n"
        f"sys.argv = [{script!r}, '--help']\n"
        "try:\n"
        f"    runpy.run_path({str(REPO / 'scripts' / script)!r}, run_name='__main__')\n"
        "except SystemExit as stop:\n"
        "    assert stop.code == 0, stop.code\n"
        f"print('HEAVY', sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-1500:]
    assert "HEAVY []" in result.stdout, result.stdout[-300:]
    assert "options (name=value):" in result.stdout and f"python scripts/{script}" in result.stdout
    for option in script_options(script):
        assert f"  {option.name} " in result.stdout, option.name
    assert not list(tmp_path.iterdir()), "--help writes nothing"


@pytest.mark.parametrize(
    "script, args, message",
    [
        ("evaluate.py", ["checkpoint=x.pt", "episode=2"], "unknown argument 'episode' (did you mean 'episodes'?)"),
        ("evaluate.py", ["checkpoint=x.pt", "seed=1.5"], "seed must be an integer, not '1.5'"),
        ("evaluate.py", ["episodes=4"], "checkpoint=... is required"),
        ("play.py", ["checkpoint=x.pt", "steps=abc"], "steps must be an integer, not 'abc'"),
        ("play.py", ["checkpoint=x.pt", "episodes=0"], "episodes must be >= 1, not 0"),
        ("play.py", ["checkpoint=x.pt", "gif=maybe"], "gif must be true or false, not 'maybe'"),
        ("study.py", ["archs=central", "device=cpu"], "archs: unknown 'central' (did you mean 'centralized'"),
        ("study.py", ["profile=papr", "device=cpu"], "profile: unknown 'papr' (did you mean 'paper'?)"),
        ("train.py", ["seedd=1"], "unknown argument 'seedd' (did you mean 'seed'?)"),
        ("train.py", ["episode=3"], "(did you mean 'env.episode_length'?)"),
        ("report.py", ["studdy=x"], "unknown argument 'studdy' (did you mean 'study'?)"),
        ("benchmark.py", ["mode=simm"], "mode: unknown 'simm' (did you mean 'sim'?)"),
        ("benchmark.py", ["num_envs=16,x"], "num_envs must be an integer, not 'x'"),
    ],
)
def test_bad_arguments_are_refused_in_one_line_naming_the_nearest(script, args, message, tmp_path):
    result = run_script(script, *args, cwd=tmp_path, timeout=120)
    assert result.returncode == 2, (result.stdout[-500:], result.stderr[-1500:])
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr
    assert not list(tmp_path.iterdir()), "a refused call writes nothing"


def test_options_parse_typed_values_and_hand_config_overrides_on():
    options = [
        Option("episodes", int, 100, "n", minimum=1),
        Option("noise", float, 0.05, "rad", minimum=0),
        Option("stochastic", bool, False, "b"),
        Option("archs", str, "a,b", "l", choices=("a", "b"), listed=True),
        Option("out", str, None, "o"),
    ]
    values, rest = parse_options(
        ["episodes=7", "stochastic=yes", "noise=0", "env.terrain.friction=2", "archs=b"], options, CONFIG_KEYS
    )
    assert values == {"episodes": 7, "noise": 0.0, "stochastic": True, "archs": "b", "out": None}
    assert rest == ["env.terrain.friction=2"]
    for bad, message in (
        ("noise=nan", "finite"),
        ("noise=-1", ">= 0"),
        ("archs=a,c", "unknown 'c'"),
        ("episodes", "not key=value"),
        ("env.x=1", "unknown argument 'env.x'"),
    ):
        with pytest.raises(ConfigError, match=message):
            parse_options([bad], options, CONFIG_KEYS if bad != "env.x=1" else ())


def test_device_auto_is_cuda_where_torch_sees_one_else_cpu():
    assert load_config([]).device == ("cuda" if torch.cuda.is_available() else "cpu")
    assert load_config(["device=cpu"]).device == "cpu"
    with pytest.raises(ConfigError, match="accepted: auto, cpu, cuda, cuda:N"):
        load_config(["device=gpu"])


def test_config_help_lists_every_config_key_with_its_default():
    text = config_help()
    defaults = load_config(["device=cpu"])
    for name in config_names():
        assert f"  {name}=" in text, name
    assert "  num_envs=1024" in text and defaults.num_envs == 1024
    assert "session" not in text.lower()


@pytest.fixture(scope="module")
def user_terrain(tmp_path_factory):
    root = tmp_path_factory.mktemp("user_terrain")
    module = root / "my_terrains.py"
    module.write_text(USER_TERRAIN)
    run = root / "run"
    run.mkdir()
    shutil.copy(CHECKPOINT, run / CHECKPOINT.name)
    return root, module, run / CHECKPOINT.name


@pytest.mark.slow
def test_evaluate_runs_a_terrain_registered_in_the_users_module_file(user_terrain):
    root, module, checkpoint = user_terrain
    evaluate = importlib.import_module("hexnewton.evaluation.evaluate")
    # in this process (no 13 s of imports each): a terrain nobody registered says how to bring one; then the
    # generator checks its parameters (this imports the module here, so it comes second)
    with pytest.raises(ConfigError, match="unknown terrain 'test_ramp'.*plugins="):
        evaluate.main([f"checkpoint={checkpoint}", "terrain=test_ramp", "episodes=2", f"out={root / 'unknown.csv'}"])
    with pytest.raises(ConfigError, match=r"has no parameters \['steepness'\]; accepted: \['slope'"):
        evaluate.main(
            [
                f"checkpoint={checkpoint}",
                "terrain=test_ramp",
                f"env.terrain.module={module}",
                "env.terrain.params.steepness=1",
                "episodes=2",
                f"out={root / 'bad.csv'}",
            ]
        )
    assert not (root / "bad.csv").exists() and not (root / "unknown.csv").exists()
    out = root / "ramp.csv"  # and as a user runs it
    result = run_script(
        "evaluate.py",
        f"checkpoint={checkpoint}",
        "terrain=test_ramp",
        f"env.terrain.module={module}",
        "env.terrain.params.slope=0.05",
        "episodes=3",
        "env.episode_length=25",
        f"out={out}",
        "device=cpu",
        cwd=root,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    rows = list(csv.DictReader(open(out)))
    assert len(rows) == 3 and all(0 < int(r["length"]) <= 25 for r in rows)
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["terrain"] == "test_ramp" and summary["episodes"] == 3


@pytest.mark.slow
def test_play_on_the_users_terrain_writes_a_gait_diagram_and_an_onnx_file_of_any_batch(user_terrain, tmp_path):
    import numpy as np

    from hexnewton.evaluation.export import run_onnx

    root, module, checkpoint = user_terrain
    result = run_script(
        "play.py",
        f"checkpoint={checkpoint}",
        "terrain=test_ramp",
        f"env.terrain.module={module}",
        "episodes=2",
        "steps=16",
        "usd=false",
        "gif=false",
        "device=cpu",
        cwd=root,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "Actor Model" not in result.stdout, "rsl-rl's model summary only with verbose=true"
    run = checkpoint.parent
    gait = run / "rollouts" / "model_157_test_ramp_gait.png"
    assert gait.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and gait.stat().st_size > 5000
    onnx_file = tmp_path / "alone.onnx"  # self-contained: runs copied on its own
    shutil.copy(run / "exported" / "model_157_policy.onnx", onnx_file)
    jit = torch.jit.load(str(run / "exported" / "model_157_policy.pt"))
    spec = json.loads((run / "exported" / "model_157_policy_spec.json").read_text())
    for batch in (1, 7):
        obs = torch.randn(batch, spec["observation"]["dim"], generator=torch.Generator().manual_seed(batch))
        with torch.no_grad():
            expected = jit(obs).numpy()
        got = run_onnx(onnx_file, obs.numpy())
        assert got.shape == (batch, 18)
        np.testing.assert_allclose(got, expected, atol=1e-5)
    assert spec["onnx_vs_torchscript_max_difference"] <= 1e-5


@pytest.mark.slow
def test_play_and_evaluate_on_a_committed_checkpoint_change_nothing_in_results(tmp_path, monkeypatch):
    run = CHECKPOINT.parent
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
    played = run_script(
        "play.py",
        f"checkpoint={CHECKPOINT}",
        "episodes=1",
        "steps=4",
        "usd=false",
        "gif=false",
        "device=cpu",
        cwd=tmp_path,
    )
    assert played.returncode == 0, played.stderr[-2000:]
    monkeypatch.chdir(tmp_path)  # evaluate in this process (its imports are here already), from the same folder
    assert (
        importlib.import_module("hexnewton.evaluation.evaluate").main(
            [f"checkpoint={CHECKPOINT}", "episodes=2", "env.episode_length=5", "device=cpu"]
        )
        == 0
    )
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == before
    moved = tmp_path / "logs" / "from_results" / run.relative_to(REPO / "results")
    assert (moved / "rollouts" / "model_157_flat.npz").is_file()
    assert (moved / "exported" / "model_157_policy.onnx").is_file()
    assert len(list(csv.DictReader(open(moved / "eval" / "model_157_flat.csv")))) == 2


def test_a_task_file_of_ones_own_extends_a_task_and_names_the_run(tmp_path):
    mine = tmp_path / "my_walk.yaml"
    mine.write_text("extends: hexapod_rough\nnum_envs: 8\nenv:\n  terrain:\n    friction: 2.0\n")
    cfg = load_config(["device=cpu"], task_file=mine)
    rough = load_config(["device=cpu"], task="hexapod_rough")
    assert (cfg.task, cfg.num_envs, cfg.env.terrain.friction) == ("my_walk", 8, 2.0)
    assert cfg.env.terrain.name == rough.env.terrain.name == "diamond_square"
    named = tmp_path / "other.yaml"
    named.write_text("task: stairs_walk\nseed: 3\n")
    assert (load_config([], task_file=named).task, load_config([], task_file=named).seed) == ("stairs_walk", 3)
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    (tmp_path / "escape.yaml").write_text("task: ../x\n")
    for path, said in (
        (tmp_path / "none.yaml", "no such file"),
        (tmp_path / "list.yaml", "not a mapping"),
        (tmp_path / "escape.yaml", "../x"),
    ):
        with pytest.raises(ConfigError, match=said):
            load_config([], task_file=path)
    with pytest.raises(ConfigError, match="give task= or task_file=, not both"):
        load_config(["task=hexapod_flat"], task_file=mine)


def test_train_takes_a_task_file(tmp_path, capsys):
    mine = tmp_path / "my_walk.yaml"
    mine.write_text("extends: hexapod_flat\nnum_envs: 4\nppo:\n  num_steps_per_env: 4\n")
    assert (
        importlib.import_module("hexnewton.rl.train").main(
            [f"task_file={mine}", "device=cpu", "max_iterations=1", "run_name=mine", f"log_root={tmp_path / 'logs'}"]
        )
        == 0
    )
    run = tmp_path / "logs" / "my_walk" / "mine"
    assert (run / "model_1.pt").is_file() and "task: my_walk" in (run / "config.yaml").read_text()


def test_plugins_from_a_folder_outside_the_checkout_train_and_evaluate_from_anywhere(tmp_path):
    """plugins=<folder> imports the folder's .py files (a terrain of the user's) and makes its .yaml files tasks;
    train.py run from that directory trains on it, the run's config keeps the plugin's absolute path, and evaluate
    of the checkpoint from another directory finds the terrain again without being told."""
    mine = tmp_path / "project" / "mine"
    mine.mkdir(parents=True)
    (mine / "my_terrains.py").write_text(USER_TERRAIN)
    (mine / "hexapod_ramp.yaml").write_text("extends: hexapod_flat\nenv:\n  terrain:\n    name: test_ramp\n")
    result = run_script(
        "train.py",
        "plugins=mine",
        "task=hexapod_ramp",
        "device=cpu",
        "num_envs=4",
        "max_iterations=1",
        "ppo.num_steps_per_env=4",
        "run_name=r",
        "log_root=logs",
        cwd=tmp_path / "project",
    )
    assert result.returncode == 0, result.stderr[-1500:]
    run = tmp_path / "project" / "logs" / "hexapod_ramp" / "r"
    saved = OmegaConf.load(run / "config.yaml")
    assert saved.plugins == [str(mine)] and saved.env.terrain.name == "test_ramp"

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    result = run_script(
        "evaluate.py",
        f"checkpoint={run / 'model_1.pt'}",
        "terrain=test_ramp",
        "episodes=1",
        "env.episode_length=3",
        "device=cpu",
        cwd=elsewhere,
    )
    assert result.returncode == 0, result.stderr[-1500:]
    assert (run / "eval" / "model_1_test_ramp.csv").is_file()

    with pytest.raises(ConfigError) as refused:
        importlib.import_module("hexnewton.rl.train").main(["plugins=not_here.py", "device=cpu"])
    assert str(refused.value) == (
        "plugins=not_here.py: no such file or folder (a path is relative to the working directory)"
    )
