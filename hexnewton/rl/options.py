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
