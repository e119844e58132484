"""Errors that hexnewton raises for bad input; scripts print them as one line and exit non-zero."""


class ConfigError(ValueError):
    """A configuration, file or argument is not one hexnewton accepts; the message says what is."""


class TrainingDiverged(RuntimeError):
    """A learner's losses or parameters became NaN or infinite; nothing of that state was saved. Scripts print the
    message as one line and exit with code 3."""
