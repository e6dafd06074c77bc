"""The three error classes of the public API, and the argument parser every command line shares."""

import argparse
import math


class ConfigError(ValueError):
    """A configuration key is unknown, of the wrong type or out of range. The message names the key."""


class MeshError(ValueError):
    """A mesh file or procedural mesh request cannot become a valid body. The message names the file."""


class UnstableError(RuntimeError):
    """The simulation state became non-finite. The message gives the time, where, and a stable dt."""


def first_paragraph(doc: str) -> str:
    """A module docstring's first paragraph as one line, for a --help description (its first line alone was cut off
    mid-sentence)."""
    return " ".join(doc.split("\n\n")[0].split())


def at_least(minimum: float, kind=int):
    """An argparse type: a number of ``kind`` that is >= ``minimum`` (a bench's --frames 0 printed a table of NaN)."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") \
                from None
        if not minimum <= value < math.inf:  # NaN and inf too (--seconds inf never ended)
            raise argparse.ArgumentTypeError(f"must be >= {minimum} and finite, got {text}")
        return value
    parse.__name__ = kind.__name__  # argparse names the type in its message
    return parse


class DefaultsHelp(argparse.HelpFormatter):
    """--help with each option's default after its help, where the help does not state one already."""

    def _get_help_string(self, action):
        text, default = action.help or "", action.default
        empty = default is None or default is False or default == argparse.SUPPRESS or \
            (isinstance(default, (list, tuple, str)) and not default)
        if action.option_strings and not empty and "default" not in text:
            text += " (default: %(default)s)"
        return text


class OneLineParser(argparse.ArgumentParser):
    """A bad option or value is one line and exit code 2, without the usage dump: raised as ``failure`` (the
    command's own error, which its main prints and turns into exit 2) or, when that is None, printed to stderr and
    exited at once. --help states each option's default (DefaultsHelp)."""

    failure: type[Exception] | None = None

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", DefaultsHelp)
        super().__init__(*args, **kwargs)

    def error(self, message):
        line = f"{self.prog}: {message} (see --help)"
        if self.failure is None:
            self.exit(2, line + "\n")
        raise self.failure(line)
