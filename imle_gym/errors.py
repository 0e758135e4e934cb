"""Errors in what a user gave us (a file, a config value, an address, an argument).

They carry a message that names the problem and the fix, so the ``imle`` command prints
them as one line; any other exception is a bug and keeps its traceback. Each class is
also the built-in exception that code catching the old behaviour expects.
"""

from __future__ import annotations


class InputError(Exception):
    """Base of the errors caused by the user's input, not by a bug."""

    def __str__(self) -> str:  # a KeyError would quote its message
        return str(self.args[0]) if len(self.args) == 1 else super().__str__()


class InvalidInput(InputError, ValueError):
    """A value, file or argument is wrong."""


class MissingKey(InputError, KeyError):
    """A name the user asked for (a demo key, a mask, an expert) does not exist."""


class MissingExtra(InputError, ImportError):
    """An optional package the user asked for something that needs (an extra, or a venv
    of its own); the message says how to install it, once."""


class InvalidConfig(InputError, TypeError):
    """A configuration key or type the component does not take."""


def refuse_to_overwrite(path, overwrite: bool = False, other: str = "") -> None:
    """The one "already there" refusal: FileExistsError naming ``path`` unless
    ``overwrite``; from Python pass ``overwrite=True``, on the command line
    ``--overwrite``. ``other``: another way out, said after it ("or --resume to ...")."""
    from pathlib import Path

    if not overwrite and Path(path).exists():
        raise FileExistsError(f"{path} exists; pass --overwrite (overwrite=True in Python) "
                              f"to replace it{other}")
