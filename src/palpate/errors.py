"""Errors that name a user mistake (the CLI prints them on one line and exits with 2).

The rule: a mistake in what a user gave palpate (a scenario value, a file, a name, a
command-line option) raises :class:`InputError`, whose message names the field and the
allowed range. Every other exception is a bug: the CLI lets it through with its traceback.

Why :class:`InputError` still subclasses :class:`ValueError` (a deliberate choice):

* pydantic turns a ``ValueError`` raised inside a validator into a ``ValidationError`` that
  names the field, so the scenario schema can call validation code that raises
  :class:`InputError` (e.g. the surfaces') and still get one message per field;
* library users and tests that catch ``ValueError`` around palpate calls (the surfaces'
  constructors, ``from_spec``) keep working.

What the subclassing must not mean: the CLI catches :class:`InputError` only, never
``ValueError``, so a plain ``ValueError`` from a bug (NumPy, SciPy, a kernel) shows its
traceback instead of being reported as the user's mistake.
"""


class InputError(ValueError):
    """Bad input: the message names the field and the allowed range."""


class DivergenceError(RuntimeError):
    """A closed-loop run left its domain of validity (NaN, lost contact, saturation)."""
