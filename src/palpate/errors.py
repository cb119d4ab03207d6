"""Errors that name a user mistake (the CLI prints them on one line and exits with 2)."""


class InputError(ValueError):
    """Bad input: the message names the field and the allowed range."""


class DivergenceError(RuntimeError):
    """A closed-loop run left its domain of validity (NaN, lost contact, saturation)."""
