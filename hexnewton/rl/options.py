"""The options of this layer's commands, apart from their work, so that ``--help`` is answered without importing
torch, Warp or Newton."""

from hexnewton.cli import Option

TRAIN_OPTIONS = [
    Option(
        "task_file",
        str,
        None,
        "a task file of your own (YAML of config keys; may start from a task of tasks/ "
        "with extends: <task>) instead of task=; its task: key, else its file name, names the run's folder",
    ),
    Option("verbose", bool, False, "print rsl-rl's model summary when the learner is built"),
]

CRASH_TEST_OPTIONS = [
    Option("kills", int, 50, "SIGKILLs, each at a random moment", minimum=1),
    Option("eval_every", int, 5, "every this many kills, one lands in an evaluation instead of a training", minimum=1),
    Option("seed", int, 0, "seed of the random moments", minimum=0),
    Option("out", str, "logs/crash_test.json", "the JSON record to write"),
    Option("max_wait", float, 6.0, "[s] the latest moment of a kill after the start", minimum=0, above=True),
]
