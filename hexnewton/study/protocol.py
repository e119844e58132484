"""The paper's protocol: train {centralized, decentralized} x seeds x training terrains, evaluate every final
controller on the evaluation terrains, and summarize, resumably across calls (``scripts/study.py`` is its command
line; its ``--help`` says what each option does and where the results go)."""

from __future__ import annotations

import csv
import json
import sys
import time
import zlib
from pathlib import Path

import torch
from omegaconf import OmegaConf

from hexnewton.cli import package_versions, parse_options
from hexnewton.config import (
    CONFIG_KEYS,
    EXECUTION_ONLY_OVERRIDES,
    from_yaml_text,
    iterations_for,
    simulation_execution_overrides,
    to_yaml,
    training_overrides,
)
from hexnewton.errors import ConfigError
from hexnewton.evaluation.episodes import evaluate_side_by_side, summarize_rows, write_episode_csv
from hexnewton.rl.checkpoints import checkpoints_in, newest_valid_checkpoint
from hexnewton.rl.multi import build_learners, simulator_to
from hexnewton.rl.training import train_simulators
from hexnewton.robot import REPO_ROOT
from hexnewton.run_dirs import RunLock, atomic_write_text, truncate_progress
from hexnewton.study import profiles
from hexnewton.study.options import STUDY_OPTIONS

STUDY_SCRIPT = REPO_ROOT / "scripts" / "study.py"
"""The command line that ``gpus=N`` starts once per GPU."""

# iterations between a learner's checkpoints (before the overrides, which may change it), at least: a call cut off
# (a GPU machine taken back) loses fewer; a run of many iterations saves about CHECKPOINTS_PER_RUN times
STUDY_SAVE_INTERVAL = 10
CHECKPOINTS_PER_RUN = 50
FIXED_SETTINGS = ("profile", "swap", "overrides", "episodes", "eval_joint_noise", "stochastic_evaluation")
"""Settings every call of one study must share (seeds, architectures and terrains may be added)."""


def controller_name(arch: str, terrain: str, seed: int) -> str:
    return f"{arch}_{terrain}_s{seed}"


def save_interval(args: dict, overrides: list[str], terrain: str) -> int:
    """Iterations between the checkpoints of the study's learners on ``terrain`` (before the overrides)."""
    base = profiles.config_for(args["profile"], terrain, args["swap"], overrides)
    return max(STUDY_SAVE_INTERVAL, iterations_for(base) // CHECKPOINTS_PER_RUN)


def learner_config(args: dict, overrides: list[str], terrain: str, arch: str, seed: int, interval: int):
    """The training config of one controller of the study's variant (its profile with its swapped factors)."""
    return profiles.config_for(
        args["profile"],
        terrain,
        args["swap"],
        [
            f"arch={arch}",
            f"seed={seed}",
            f"device={args['device']}",
            f"run_name={arch}_s{seed}",
            f"save_interval={interval}",
            *overrides,
        ],
    )


def same_training(a, b) -> bool:
    """Whether two run configs train the same controller: the execution-only settings (config.EXECUTION_ONLY_OVERRIDES:
    the device, and whether the PPO update ran vmapped, captured as one CUDA graph or compiled, the same computation)
    and where its files go aside."""

    def kept(cfg) -> dict:
        resolved = OmegaConf.to_container(from_yaml_text(to_yaml(cfg), "a run config"))
        for key in (*EXECUTION_ONLY_OVERRIDES, "log_root", "resume", "save_interval"):
            *parents, leaf = key.split(".")
            node = resolved
            for parent in parents:
                node = node.get(parent, {})
            node.pop(leaf, None)
        return resolved

    return kept(a) == kept(b)


def prepare_training(args: dict, overrides: list[str], out: Path, label: str = "") -> tuple[list[dict], list]:
    """Every controller of the study with its final checkpoint, and the simulators (hexnewton.rl.training.Simulator)
    that train what is not finished: the unfinished learners of each training terrain and architecture (of each
    training terrain with ``layout=per_terrain``) share one simulator, resumed from their newest checkpoints.
    With ``train_from`` the controllers are another study's, checked to be trained as this variant trains them, and
    there is nothing to train. ``label`` starts the lines printed (a variant's name)."""
    controllers, sims = [], []
    source = Path(args["train_from"]) if args.get("train_from") else out
    mine = [
        (a, sd)
        for i, (a, sd) in enumerate((a, sd) for a in args["archs"] for sd in args["seeds"])
        if i % args["shards"] == args["shard"]
    ]
    name = f"[{label}] " if label else ""
    for terrain in args["train_terrains"]:
        interval = save_interval(args, overrides, terrain)
        todo = {}  # arch -> [(cfg, run_dir)] of its unfinished learners
        for arch, seed in mine:
            cfg = learner_config(args, overrides, terrain, arch, seed, interval)
            run_dir = source / "train" / terrain / f"{arch}_s{seed}"
            total = iterations_for(cfg)
            final = run_dir / f"model_{total}.pt"
            controllers.append(
                {"arch": arch, "train_terrain": terrain, "seed": seed, "checkpoint": final, "iterations": total}
            )
            if args.get("train_from"):
                saved = run_dir / "config.yaml"
                if not final.is_file() or not saved.is_file():
                    raise ConfigError(f"train_from={source}: {final} is missing; train that study first")
                if not same_training(from_yaml_text(saved.read_text(), str(saved)), cfg):
                    raise ConfigError(
                        f"train_from={source}: {run_dir} was trained with other settings than this "
                        f"variant (profile={args['profile']} swap={','.join(args['swap']) or '-'}) "
                        "trains"
                    )
                continue
            if not final.is_file():
                todo.setdefault(arch, []).append((cfg, run_dir))
        if not todo:
            print(f"{name}[train {terrain}] all {len(mine)} controllers finished", flush=True)
        if todo and args.get("layout") == "per_terrain":  # both architectures' learners in one simulator
            todo = {"+".join(todo): [learner for learners in todo.values() for learner in learners]}
        for arch, learners in todo.items():
            cfgs, dirs = [c for c, _ in learners], [d for _, d in learners]
            print(
                f"{name}[train {terrain}] {len(cfgs)} {arch} learners x {cfgs[0].num_envs} envs in one simulator, "
                f"{iterations_for(cfgs[0])} iterations each",
                flush=True,
            )
            env, runners = build_learners(cfgs, dirs)
            for runner, run_dir, cfg in zip(runners, dirs, cfgs):
                run_dir.mkdir(parents=True, exist_ok=True)
                atomic_write_text(run_dir / "config.yaml", to_yaml(cfg))
                if checkpoints_in(run_dir):
                    runner.load(newest_valid_checkpoint(run_dir))
                    truncate_progress(run_dir, runner.current_learning_iteration)
                    print(f"  resuming {run_dir} at iteration {runner.current_learning_iteration + 1}", flush=True)
            # a random stream of its own, the same for this variant, terrain, architecture and set of seeds in every
            # call
            key = f"{terrain}/{arch}/{[int(c.seed) for c in cfgs]}"
            rng_seed = zlib.crc32((f"{'+'.join(args['swap'])}/{key}" if args["swap"] else key).encode())
            sims.append(simulator_to(env, runners, iterations_for(cfgs[0]), rng_seed))
    return controllers, sims


def train_all(sims: list, batched_updates: bool, on_progress=None) -> None:
    """Train the simulators at once (hexnewton.rl.training.train_simulators: on CUDA each on its own stream).
    ``on_progress(seconds)`` is told after every iteration and at the end how long the training has taken so far in
    this call (so an interrupted call keeps the time its checkpoints hold)."""
    if not sims:
        return
    started = time.perf_counter()

    def progress(_iterations_done=None):
        if on_progress is not None:
            on_progress(time.perf_counter() - started)

    train_simulators(sims, batched_updates, progress)
    progress()


def train_phase(args: dict, overrides: list[str], out: Path, on_progress=None) -> list[dict]:
    """Train what is not finished (:func:`prepare_training`, :func:`train_all`); return every controller with its
    final checkpoint."""
    controllers, sims = prepare_training(args, overrides, out)
    train_all(sims, args["batched_updates"], on_progress)
    return controllers


def read_eval_csv(path: Path) -> dict | None:
    """Per-episode results of an evaluation file, or None if it is missing or corrupt (said by name)."""
    if not path.is_file():
        return None
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        return {"return": [float(r["return"]) for r in rows], "rows": rows}
    except (KeyError, ValueError, csv.Error) as err:
        print(f"  {path} is corrupt ({err}); evaluating again", flush=True)
        return None


def eval_phase(args: dict, controllers: list[dict], out: Path, overrides: list[str] | None = None) -> bool:
    """Evaluate what has no valid result file yet; return whether anything was. Of the command line's
    ``overrides``, those that change how the simulation runs and not what it computes (config.SIMULATION_EXECUTION_KEYS:
    the constraint Jacobian's storage) apply to the evaluation too."""
    episodes, evaluated = args["episodes"], False
    for terrain in args["eval_terrains"]:
        todo = [c for c in controllers if read_eval_csv(eval_path(out, c, terrain)) is None]
        if not todo:
            print(f"[eval {terrain}] all evaluations present", flush=True)
            continue
        evaluated = True
        how = "sampled" if args["stochastic_evaluation"] else "mean"
        print(
            f"[eval {terrain}] {len(todo)} controllers x {episodes} episodes in one simulator ({how} actions)",
            flush=True,
        )
        ground = evaluation_ground(args["profile"], terrain, args["swap"], overrides)
        parts = evaluate_side_by_side(
            [c["checkpoint"] for c in todo],
            terrain,
            episodes,
            args["device"],
            args["eval_joint_noise"],
            stochastic=args["stochastic_evaluation"],
            overrides=ground,
        )
        for c, part in zip(todo, parts):
            write_episode_csv(eval_path(out, c, terrain), part)
    return evaluated


def evaluation_ground(profile: str, terrain: str, swap: list[str], overrides: list[str] | None) -> dict:
    """The config overrides of a study's evaluation on ``terrain``: its profile's ground there, and of ``overrides``
    those that change how the simulation runs, not what it computes (config.SIMULATION_EXECUTION_KEYS)."""
    return {**profiles.evaluation_terrain(profile, terrain, swap), **simulation_execution_overrides(overrides or [])}


def check_same_study(earlier: dict | None, current: dict, out: Path) -> None:
    """Refuse a call whose fixed settings differ from those the study in ``out`` was started with, naming both.
    Overrides that only change how it runs (the device, how the PPO update is launched) may differ. A study.json
    written before profiles existed was of the scaled profile, with nothing swapped."""
    if not earlier:
        return
    before = {"profile": "scaled", "swap": [], "stochastic_evaluation": False, **earlier}

    def same(key: str) -> bool:
        if key == "overrides":
            return training_overrides(before[key] or []) == training_overrides(current[key] or [])
        return before[key] == current[key]

    refuse_other_settings(out, "study", [k for k in FIXED_SETTINGS if k in before and not same(k)], before, current)


def refuse_other_settings(out: Path, what: str, differ: list[str], before: dict, current: dict) -> None:
    """Refuse to resume the ``what`` (a study, a robustness grid) in ``out`` where the settings ``differ`` from those
    it was started with (``before``; this call's: ``current``), naming both."""
    if differ:
        was = " ".join(f"{k}={before.get(k)}" for k in differ)
        now = " ".join(f"{k}={current.get(k)}" for k in differ)
        raise ConfigError(
            f"{out} holds a {what} made with {was}; this call asks for {now}: give it another out= or "
            f"the {what}'s own settings"
        )


def study_settings(earlier: dict | None, current: dict) -> dict:
    """The settings of a study made in several calls (say one per architecture): the current call's, with the
    seeds, architectures and terrains of the earlier calls kept, so that study.json describes all that was run."""
    merged = dict(current)
    for key in ("seeds", "archs", "train_terrains", "eval_terrains"):
        merged[key] = list(dict.fromkeys([*(earlier or {}).get(key, []), *current[key]]))
    return merged


def eval_path(out: Path, c: dict, terrain: str) -> Path:
    return out / "eval" / f"{controller_name(c['arch'], c['train_terrain'], c['seed'])}_on_{terrain}.csv"


def write_summary(args: dict, controllers: list[dict], out: Path) -> None:
    rows = []
    for c in controllers:
        for terrain in args["eval_terrains"]:
            path = eval_path(out, c, terrain)
            data = read_eval_csv(path)
            if data is None:
                raise ConfigError(
                    f"evaluation result {path} is missing or corrupt; rerun scripts/study.py with the same arguments"
                )
            s = summarize_rows(data["rows"])
            rows.append(
                {
                    "controller": controller_name(c["arch"], c["train_terrain"], c["seed"]),
                    "arch": c["arch"],
                    "train_terrain": c["train_terrain"],
                    "seed": c["seed"],
                    "eval_terrain": terrain,
                    **s,
                }
            )
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)


def train_on_gpus(argv: list[str], gpus: int, device: str) -> None:
    """Spread the learners over ``gpus`` processes, one per GPU (on a CPU-only machine: processes on the CPU)."""
    import subprocess

    procs = []
    for rank in range(gpus):
        rank_device = f"cuda:{rank}" if device.startswith("cuda") else "cpu"
        args = [a for a in argv if not a.startswith(("gpus=", "device=", "shard="))]
        procs.append(
            subprocess.Popen(
                [sys.executable, str(STUDY_SCRIPT), *args, f"device={rank_device}", f"shard={rank}/{gpus}"]
            )
        )
    failed = [rank for rank, p in enumerate(procs) if p.wait() != 0]
    if failed:
        raise ConfigError(f"training shards {failed} of {gpus} failed (see their output above); rerun to resume")


def study_args(own: dict, swap: list[str]) -> dict:
    """One study's settings from the script's own arguments, with ``swap`` as its swapped factors."""
    first = own["first_seed"]
    shard, shards = parse_shard(own["shard"]) if own["shard"] else (0, 1)
    profile = own["profile"]
    profiles.other(profile)  # refuses an unknown profile
    profiles.check_swapped(swap)
    evaluation = profiles.evaluation_settings(profile, swap)
    noise = own["eval_joint_noise"] if own["eval_joint_noise"] is not None else evaluation.evaluation_joint_noise
    args = {
        "seeds": list(range(first, first + own["seeds"])),
        "archs": own["archs"].split(","),
        "train_terrains": own["train_terrains"].split(","),
        "eval_terrains": (
            own["eval_terrains"].split(",")
            if own["eval_terrains"] is not None
            else list(profiles.PROFILES[profile].evaluation_terrains)
        ),
        "episodes": own["episodes"],
        "eval_joint_noise": noise,
        "device": own["device"],
        "batched_updates": own["batched_updates"],
        "layout": own["layout"],
        "shard": shard,
        "shards": shards,
        "profile": profile,
        "swap": swap,
        "stochastic_evaluation": evaluation.stochastic_evaluation,
        "train_from": own["train_from"],
    }
    for terrain in args["train_terrains"]:  # before any work
        profiles.check_train_terrain(terrain)
    return args


def parse_shard(text: str) -> tuple[int, int]:
    """``k/N`` as (k, N), 0 <= k < N; anything else is refused."""
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ConfigError(f"shard must be k/N (0 <= k < N), not '{text}'") from None
    if not 0 <= k < n:
        raise ConfigError(f"shard must be k/N with 0 <= k < N, not '{text}'")
    return k, n


def study_device(device: str, given: bool) -> str:
    """The device a study runs on: ``auto`` is CUDA; a machine without CUDA refuses it (and an explicit cuda) in one
    line, since the study's full sizes take days on a CPU: device=cpu runs it there anyway."""
    if device == "auto" or device.startswith("cuda"):
        if not torch.cuda.is_available():
            named = f"device={device}" if given else "the study (device=auto)"
            raise ConfigError(
                f"{named} needs CUDA, but torch sees no CUDA device here; give device=cpu (small sizes: see --help)"
            )
        return "cuda" if device == "auto" else device
    if device != "cpu":
        raise ConfigError(f"unknown device '{device}'; accepted: auto, cpu, cuda, cuda:N")
    return device


def variant_list(own: dict) -> list[list[str]]:
    """The studies one call makes: ``variants=ppo,episode+robot`` (each a set of factors joined by '+', each study in
    out/<name>), or the one study of ``swap=``."""
    if not own["variants"]:
        return [[f for f in own["swap"].split(",") if f]]
    if own["swap"] or own["train_from"] or own["gpus"] > 1:
        raise ConfigError(
            "variants= trains several variants at once, each in out/<variant>; it takes no swap=, "
            "train_from= or gpus= (run those as studies of their own)"
        )
    variants = [[f for f in v.split("+") if f] for v in own["variants"].split(",") if v]
    if any(not v for v in variants) or len({"+".join(v) for v in variants}) != len(variants):
        raise ConfigError(
            f"variants={own['variants']}: each variant names one or more factors joined by '+', "
            f"each variant once; factors: {', '.join(profiles.FACTORS)}"
        )
    return variants


class CallRecord:
    """study.json: the settings and one record per call, written after every training iteration and as each phase
    ends (an interrupted call keeps the time of what it did, to within one iteration): seconds per phase and the
    call's wall-clock time so far (call_wall_s, with imports and start-up); the study's wall-clock time is the sum
    over calls. Variants trained together record the same training time, that of all of them."""

    def __init__(self, out: Path, earlier: dict, settings: dict, device: str, call_started: float):
        self.out, self.earlier, self.settings, self.device, self.call_started = (
            out,
            earlier,
            settings,
            device,
            call_started,
        )
        self.this_call = {"device": device, "versions": package_versions(), "settings": settings}

    def __call__(self, key: str, seconds: float) -> None:
        self.this_call[key] = seconds
        self.this_call["call_wall_s"] = time.perf_counter() - self.call_started
        self.out.mkdir(parents=True, exist_ok=True)
        meta = {
            "device": self.device,
            "settings": study_settings(self.earlier.get("settings"), self.settings),
            "calls": self.earlier.get("calls", []) + [self.this_call],
        }
        atomic_write_text(self.out / "study.json", json.dumps(meta, indent=1))  # a kill leaves the last one whole

    def phases(self) -> str:
        phases = {k: v for k, v in self.this_call.items() if k.endswith("_s") and k != "call_wall_s"}
        return ", ".join(f"{k} {v:.1f} s" for k, v in phases.items()) or "nothing left to train or evaluate"


def main(argv: list[str], started: float | None = None) -> int:
    """One call of the study with the command line's arguments ``argv``; ``started``: perf_counter() when the call
    began (the command line's start, imports included; unset: now)."""
    call_started = time.perf_counter() if started is None else started
    own, overrides = parse_options(argv, STUDY_OPTIONS, CONFIG_KEYS)
    own["device"] = study_device(own["device"], any(a.startswith("device=") for a in argv))
    variants = variant_list(own)
    named = bool(own["variants"])
    studies = [
        (study_args(own, swap), Path(own["out"]) / "+".join(swap) if named else Path(own["out"])) for swap in variants
    ]  # every variant's settings checked before any work
    if own["shard"]:  # a worker of train_on_gpus: train its share of the learners, nothing else
        args, out = studies[0]
        train_phase(args, overrides, out)
        return 0
    gpus = own["gpus"]
    device = torch.cuda.get_device_name() if own["device"].startswith("cuda") else "cpu"
    if gpus > 1:
        device = f"{gpus} x {device}"
    locks, records = [], []
    for args, out in studies:
        meta_path = out / "study.json"
        earlier = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        settings = {**args, "overrides": overrides}
        check_same_study(earlier.get("settings"), settings, out)
        records.append(CallRecord(out, earlier, settings, device, call_started))
    for _, out in studies:  # a second call on the same study directory is refused while this one runs
        locks.append(RunLock(out, "study directory"))
    # summary.csv says a study is finished (tools/offline_gpu/phases.sh then sends it as for git, without the full
    # checkpoints to resume from); a call that has work left, or new settings, makes it again at its end from the
    # result files
    for _, out in studies:
        (out / "summary.csv").unlink(missing_ok=True)
    if gpus > 1:
        t = time.perf_counter()
        train_on_gpus(argv, gpus, own["device"])
        records[0]("train_s", time.perf_counter() - t)
    prepared = [
        prepare_training(args, overrides, out, label="+".join(args["swap"]) if named else "") for args, out in studies
    ]
    training = [record for record, (_, sims) in zip(records, prepared) if sims]

    def progress(seconds: float) -> None:
        for record in training:
            record("train_s", seconds)

    train_all([s for _, sims in prepared for s in sims], studies[0][0]["batched_updates"], progress)
    for (args, out), (controllers, _), record in zip(studies, prepared, records):
        t = time.perf_counter()
        if eval_phase(args, controllers, out, overrides):
            record("eval_s", time.perf_counter() - t)
        write_summary(args, controllers, out)
        print(f"study call done in {time.perf_counter() - call_started:.1f} s ({record.phases()}) -> {out}/summary.csv")
    return 0
