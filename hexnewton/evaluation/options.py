"""The options of this layer's commands, apart from their work, so that ``--help`` is answered without importing
torch, Warp or Newton."""

from hexnewton.cli import Option
from hexnewton.config import EVAL_INIT_JOINT_NOISE, EVAL_SEED

PLAY_OPTIONS = [
    Option("checkpoint", str, None, "a model_<N>.pt of a training run", required=True),
    Option("terrain", str, "flat", "a named evaluation terrain or a registered terrain (see above)"),
    Option("episodes", int, 2, "robots played side by side, one episode each", minimum=1),
    Option("steps", int, None, "control steps at most (unset: the episode length)", minimum=1),
    Option("device", str, "auto", "auto (cuda where available, else cpu), cpu, cuda or cuda:N"),
    Option(
        "joint_noise",
        float,
        EVAL_INIT_JOINT_NOISE,
        "[rad] each robot starts with every joint moved by up to this much (0: all robots start alike)",
        minimum=0,
    ),
    Option("stochastic", bool, False, "actions drawn from the policy's Gaussian instead of its mean"),
    Option("seed", int, 0, "seed of the starts and of stochastic actions", minimum=0),
    Option("gif", bool, True, "write the GIF animation"),
    Option("usd", bool, True, "write the USD stage"),
    Option("gait", bool, True, "write the gait diagram"),
    Option("arch", str, None, "refuse a checkpoint of another architecture", choices=("centralized", "decentralized")),
    Option("out", str, None, "the folder for rollouts/ and exported/ (unset: see above)"),
    Option("verbose", bool, False, "print rsl-rl's model summary while loading"),
]

EVALUATE_OPTIONS = [
    Option("checkpoint", str, None, "a model_<N>.pt of a training run", required=True),
    Option("terrain", str, "flat", "a named evaluation terrain or a registered terrain (see above)"),
    Option("episodes", int, 100, "episodes, all run at once", minimum=1),
    Option("device", str, "auto", "auto (cuda where available, else cpu), cpu, cuda or cuda:N"),
    Option("out", str, None, "the .csv to write (unset: <run>/eval/<checkpoint>_<terrain>.csv); its .json beside it"),
    Option(
        "stochastic",
        bool,
        False,
        "actions drawn from the policy's Gaussian (the original's evaluation) instead of its mean",
    ),
    Option("seed", int, EVAL_SEED, "seed of the starts: the same starts for every controller", minimum=0),
    Option(
        "joint_noise", float, EVAL_INIT_JOINT_NOISE, "[rad] every joint of a start moved by up to this much", minimum=0
    ),
    Option("replace", bool, False, "replace an earlier evaluation at out (once the new one is complete)"),
    Option("verbose", bool, False, "print rsl-rl's model summary while loading"),
]

COUPLING_OPTIONS = [
    Option(
        "controllers",
        str,
        None,
        "trained controllers' checkpoints (model_<N>.pt), comma-separated: one matrix each",
        required=True,
        listed=True,
    ),
    Option(
        "states",
        int,
        4,
        "states from the controller's own episodes the matrix is averaged over (one per env)",
        minimum=1,
    ),
    Option("warmup", int, 50, "control steps walked in MuJoCo Warp before the first state is taken", minimum=0),
    Option("every", int, 25, "control steps between two states of one episode", minimum=1),
    Option("horizon", int, 8, "control steps of the differentiable rollout from each state", minimum=1),
    Option("device", str, "auto", "auto (cuda where available, else cpu), cpu, cuda or cuda:N"),
    Option("out", str, "logs/coupling", "the directory coupling.json and coupling.png are written to"),
]
