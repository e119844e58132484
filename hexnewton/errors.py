"""Errors that hexnewton raises for bad input; scripts print them as one line and exit non-zero."""


class ConfigError(ValueError):
    """A configuration, file or argument is not one hexnewton accepts; the message says what is."""
