"""The options of the study's commands (scripts/study.py, report.py, export_study.py), apart from their work so
that ``--help`` is answered without importing torch, Warp or Newton."""

from hexnewton.cli import Option

STUDY_OPTIONS = [
    Option(
        "seeds",
        int,
        15,
        "controllers per architecture and training terrain (seeds first_seed, first_seed+1, ...)",
        minimum=1,
    ),
    Option("first_seed", int, 0, "the first seed", minimum=0),
    Option(
        "archs",
        str,
        "centralized,decentralized",
        "architectures, comma-separated",
        choices=("centralized", "decentralized"),
        listed=True,
    ),
    Option("train_terrains", str, "flat,rough_010", "training terrains, comma-separated (flat, rough_010)"),
    Option("eval_terrains", str, None, "evaluation terrains, comma-separated (unset: the profile's)"),
    Option("episodes", int, 100, "evaluation episodes per controller and terrain", minimum=1),
    Option(
        "device",
        str,
        "auto",
        "auto (cuda; on a machine without one, an error: give device=cpu to run here), cpu, cuda or cuda:N",
    ),
    Option("out", str, "logs/study", "the study directory (resumed if it exists)"),
    Option("profile", str, "scaled", "scaled or paper (hexnewton.study.profiles)", choices=("scaled", "paper")),
    Option(
        "swap",
        str,
        "",
        "factors taken from the other profile, comma-separated (ppo, episode, robot, friction, map, evaluation)",
    ),
    Option(
        "variants",
        str,
        "",
        "one study per variant in out/<variant>, trained at once: factors joined by '+', variants by ','",
    ),
    Option("train_from", str, None, "evaluate the controllers of this study directory instead of training"),
    Option("batched_updates", bool, False, "the PPO updates of a simulator's learners as one vmapped computation"),
    Option(
        "layout",
        str,
        "per_terrain_and_arch",
        "how the learners share simulators: one per training terrain and architecture, or one per training terrain "
        "for both architectures (fewer, larger simulators: faster on a GPU; other random streams, so a study may be "
        "resumed under either)",
        choices=("per_terrain_and_arch", "per_terrain"),
    ),
    Option(
        "eval_joint_noise",
        float,
        None,
        "[rad] evaluation starts moved by up to this much per joint (unset: the profile's)",
        minimum=0,
    ),
    Option("gpus", int, 1, "processes, one per GPU, that share the training", minimum=1),
    Option("shard", str, None, "k/N: train the k-th of N shares only (set by gpus=N for its workers)"),
]

REPORT_OPTIONS = [
    Option("study", str, None, "a study directory (scripts/study.py's out=)"),
    Option("beside", str, None, "other studies, comma-separated, whose Table II goes beside this one's", listed=True),
    Option("ablation", str, None, "instead: a factor ablation's directory (study.py variants=), one study per variant"),
    Option("baseline", str, "results/study_paper", "the study the ablation's variants are compared with"),
    Option("doc", str, None, "the markdown report to write (unset: REPORT.md in the study or ablation directory)"),
]

EXPORT_OPTIONS = [
    Option("src", str, None, "the study directory to export from", required=True),
    Option("dst", str, None, "the directory to export into (for git)", required=True),
    Option("finished_only", bool, False, "export only the controllers that finished training"),
    Option(
        "progress_rows",
        int,
        500,
        "a longer progress.csv keeps its rows where episodes ended and every k-th other one, at most this many "
        "(0: every row)",
        minimum=0,
    ),
]

PERTURBATION_NAMES = (
    "weakness",
    "failed_leg",
    "locked_leg",
    "delay",
    "push",
    "obs_noise",
    "mass",
    "friction",
    "ground",
)
"""The robustness grid's perturbations (hexnewton.study.robustness.PERTURBATIONS), named here so that ``--help``
needs no import of the grid."""

ROBUSTNESS_OPTIONS = [
    Option(
        "study",
        str,
        None,
        "the study whose controllers are evaluated (scripts/study.py's out=), or several, comma-separated (of one "
        "profile: those of other neighbour graphs beside it)",
    ),
    Option(
        "out", str, None, "the grid's directory (resumed if it exists; unset: logs/robustness/<first study's name>)"
    ),
    Option(
        "perturbations",
        str,
        ",".join(PERTURBATION_NAMES),
        "the perturbations of the grid, comma-separated (hexnewton.study.robustness.PERTURBATIONS)",
        choices=PERTURBATION_NAMES,
        listed=True,
    ),
    Option("eval_terrain", str, "flat", "the terrain every level is evaluated on (the study profile's ground)"),
    Option("train_terrains", str, None, "only controllers trained on these, comma-separated (unset: all)"),
    Option("episodes", int, 100, "episodes per controller and level, from the same starts", minimum=1),
    Option("steps", int, None, "control steps per episode at most (unset: the episode length)", minimum=1),
    Option(
        "envs_per_simulator",
        int,
        30720,
        "the most envs of one simulator: a perturbation's levels are evaluated side by side up to this many (on a "
        "height field at most 8191, the most whose contacts are sorted)",
        minimum=1,
    ),
    Option("device", str, "auto", "auto (cuda where available, else cpu), cpu, cuda or cuda:N"),
    Option(
        "report",
        str,
        None,
        "instead: write the report of this grid's directory (or of several, comma-separated, as one)",
    ),
    Option("doc", str, None, "the markdown report to write (unset: REPORT.md in the (first) grid's directory)"),
]

MODES = (
    "sim",
    "train",
    "sweep",
    "update",
    "learners",
    "study",
    "act",
    "policy",
    "legs",
    "determinism",
    "profile",
    "perturbations",
    "robustness",
    "differentiable",
    "launches",
    "evaluation",
)

BENCHMARK_OPTIONS = [
    Option("mode", str, "sim", "what to measure, comma-separated (see above)", choices=MODES, listed=True),
    Option("device", str, "auto", "auto (cuda where available, else cpu), cpu, cuda or cuda:N"),
    Option("num_envs", int, [64], "env counts, one record each (legs: the minibatch size)", minimum=1, listed=True),
    Option("steps", int, 200, "control steps per sim record (evaluation mode: those timed)", minimum=1),
    Option("iterations", int, 5, "PPO iterations per train record", minimum=1),
    Option(
        "arch", str, "centralized,decentralized", "architectures", choices=("centralized", "decentralized"), listed=True
    ),
    Option("task", str, "hexapod_flat", "the task measured"),
    Option("tasks", str, None, "study mode: the training tasks trained at once, comma-separated (default: task)"),
    Option(
        "learners", int, 30, "learners on one simulator in learners and act modes, per task in study mode", minimum=1
    ),
    Option(
        "layout",
        str,
        "per_terrain_and_arch",
        "study mode: a simulator per training task and architecture (the study's), or per task with both "
        "architectures' learners in it",
        choices=("per_terrain_and_arch", "per_terrain"),
    ),
    Option(
        "profile_layout",
        bool,
        False,
        "study mode: one more iteration under torch.profiler, its trace saved beside out, and what the GPU and the "
        "host did in its collection and updates (each stream's busy time, the host's launching) in the record",
    ),
    Option(
        "study_logs",
        bool,
        False,
        "study mode: each learner writes a study's logs (TensorBoard, progress.csv) in a temporary folder and saves "
        "one checkpoint after the timed iterations; the record adds the host time of an iteration's book-keeping and "
        "of one checkpoint of every learner (an iteration's logs are written during the next collection: what the "
        "GPU does not hide of them is in the collection's time)",
    ),
    Option(
        "host_profile",
        bool,
        False,
        "study mode: the timed iterations under cProfile, the host's time by function (its waits for the GPU among "
        "them) written beside out as <name>_host_profile.txt",
    ),
    Option(
        "repeats",
        int,
        3,
        "runs per setting in determinism mode, updates per variant in update mode, acts per variant in act mode",
        minimum=1,
    ),
    Option(
        "study",
        str,
        "results/study",
        "robustness mode: the study whose controllers the grid evaluates; evaluation mode: the study whose "
        "controllers are evaluated side by side",
    ),
    Option(
        "perturbations",
        str,
        None,
        "robustness mode: the grid's perturbations, comma-separated (unset: all of scripts/robustness.py)",
    ),
    Option(
        "episodes",
        int,
        100,
        "robustness mode: episodes per controller and level; evaluation mode: per controller",
        minimum=1,
    ),
    Option(
        "eval_terrain",
        str,
        "rough_010",
        "evaluation mode: the terrain of the study's evaluation timed (its profile's ground)",
    ),
    Option("horizon", int, 32, "differentiable mode: control steps of the rollout differentiated", minimum=1),
    Option(
        "recorded",
        bool,
        [True],
        "differentiable mode: each control step's passes replayed from one recording (true), launched kernel by "
        "kernel (false), or both (true,false): one record each",
        listed=True,
    ),
    Option(
        "keep_states",
        bool,
        [True],
        "differentiable mode: the backward pass tapes each substep from the state its forward pass kept (true) or "
        "recomputes the control step's substeps first (false), or both (true,false): one record each",
        listed=True,
    ),
    Option(
        "controller",
        str,
        None,
        "differentiable mode: a trained controller's checkpoint, walked `steps` control steps on flat ground by "
        "MuJoCo Warp and by the differentiable robot (the gap between the two)",
    ),
    Option(
        "grid_steps", int, None, "robustness mode: control steps per episode at most (unset: its length)", minimum=1
    ),
    Option("out", str, "logs/benchmark.json", "the JSON file the records are appended to (plot: the PNG)"),
    Option(
        "from_trace",
        str,
        None,
        "instead of measuring: GPU kernel time by category from saved profile traces "
        "(*.trace.json[.gz]), comma-separated",
    ),
    Option(
        "plot",
        str,
        None,
        "instead of measuring: env-steps/s vs envs of the sim/train records in these JSON "
        "files, comma-separated, plotted to out (PNG)",
    ),
]

CHECKPOINT_CURVE_OPTIONS = [
    Option("runs", str, None, "training run directories, comma-separated: one curve each", required=True, listed=True),
    Option("terrain", str, "flat", "a named evaluation terrain or a registered terrain"),
    Option("episodes", int, 16, "episodes per checkpoint, all run at once", minimum=1),
    Option("device", str, "auto", "auto (cuda where available, else cpu), cpu, cuda or cuda:N"),
    Option("stochastic", bool, False, "actions drawn from the policy's Gaussian instead of its mean"),
    Option("out", str, None, "the directory of the evaluations, evaluations.json and curves.png", required=True),
    Option("title", str, "", "the figure's title"),
]
