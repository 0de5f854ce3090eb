"""User errors: input a person can fix (a file, a name, a value, the router, a port), and the one line each
becomes.

A command raises `UserError` (or lets one of the exceptions `user_error_lines` knows through); `intercept`
prints each of its lines on stderr, prefixed with the command, and exits 2. Anything else is a bug and keeps
its traceback. `CommandParser` is argparse's parser with its usage errors as a `UserError`.
"""

from __future__ import annotations

import argparse
import errno
import re

import yaml

#: The exit status of a command refused for its input.
USER_ERROR_EXIT = 2


class UserError(Exception):
    """Input a user can fix. `lines` says what is wrong and what to do, one line per problem, each naming
    the input (a file, a setting, an option, a name)."""

    def __init__(self, lines: str | list[str]) -> None:
        self.lines = [lines] if isinstance(lines, str) else list(lines)
        super().__init__("\n".join(self.lines))


class CommandParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are a `UserError` naming the option and pointing to `--help`
    (argparse's own prints the usage and exits)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        """Raise the usage error as one line."""
        raise UserError(f"{message} (see `{self.prog} --help`)")


def _bounded(kind: type, test, words: str):  # noqa: ANN001, ANN202 - an argparse `type`
    def parse(text: str):  # noqa: ANN202
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a {'whole ' * (kind is int)}number: {text!r}") from None
        if not test(value):  # NaN fails every test
            raise argparse.ArgumentTypeError(f"must be {words}, not {text}")
        return value

    parse.__name__ = kind.__name__
    return parse


#: argparse `type=` for options with a range: `p.add_argument("--rate", type=positive_float)`.
positive_float = _bounded(float, lambda v: 0 < v < float("inf"), "> 0")
non_negative_float = _bounded(float, lambda v: 0 <= v < float("inf"), ">= 0")
positive_int = _bounded(int, lambda v: v > 0, "> 0")
non_negative_int = _bounded(int, lambda v: v >= 0, ">= 0")
fraction = _bounded(float, lambda v: 0 <= v <= 1, "between 0 and 1")
port_number = _bounded(int, lambda v: 0 <= v <= 65535, "a TCP port, 0 to 65535")


_FILE_HINTS = {
    FileNotFoundError: "check the path",
    PermissionError: "check its permissions, or run as a user who may use it",
    IsADirectoryError: "give a file, not a directory",
    NotADirectoryError: "a part of the path is a file, not a directory",
    FileExistsError: "remove it or give another path",
}

_SOCKET_HINTS = {
    errno.EADDRINUSE: "another process holds that address: stop it or choose another port",
    errno.EADDRNOTAVAIL: "that address is not on this host: choose one of its own (127.0.0.1)",
    errno.EACCES: "ports below 1024 need privileges: choose a higher port",
}


def user_error_lines(exc: BaseException) -> list[str] | None:
    """The lines that say what is wrong when `exc` is a user error, or None when it is not (a bug).

    User errors: `UserError` (with its subclasses: settings problems, unreadable settings files, bad worlds,
    unknown names), `BusError` (no router, unusable TLS files), a file that is missing, unreadable, a
    directory or in the way, an address that cannot be bound, and malformed YAML."""
    from services.runtime.bus import BusError

    if isinstance(exc, UserError):
        return exc.lines
    if isinstance(exc, BusError):
        return [str(exc)]
    if isinstance(exc, OSError):
        hint = next((h for kind, h in _FILE_HINTS.items() if isinstance(exc, kind)), None)
        if hint is not None and exc.filename is not None:
            return [f"{exc.filename}: {(exc.strerror or str(exc)).lower()}: {hint}"]
        if exc.errno in _SOCKET_HINTS:  # a bind: the raiser names the address in its message
            return [f"{exc.strerror or exc}: {_SOCKET_HINTS[exc.errno]}"]
        if hint is not None:  # a message of its own, e.g. "no robot parameter file for model 'x'"
            return [str(exc)]
        return None
    if isinstance(exc, yaml.YAMLError):
        return [yaml_line(exc)]
    return None


def yaml_line(exc: yaml.YAMLError, path: object = None) -> str:
    """A YAML error as one line: the file, the line and column, the problem."""
    mark = getattr(exc, "problem_mark", None)
    name = path if path is not None else getattr(mark, "name", None) or "YAML input"
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return f"{name}: YAML syntax error{where}: {problem}"


def zenoh_reason(exc: BaseException) -> str:
    """A zenoh error's message without the Rust source locations and JSON5 wrapping it carries."""
    text = str(exc)
    quoted = re.search(r'msg: "(.*?)"', text, flags=re.S)
    if quoted:
        text = quoted.group(1)
    text = re.sub(r"\s*at /\S+\.rs:\d+\.?", "", text)
    parse = re.search(r"-->\s*(\d+):(\d+).*?=\s*(.*)", text, flags=re.S)
    if parse:  # a JSON5 syntax error, drawn as a picture of the line
        text = f"line {parse.group(1)}, column {parse.group(2)}: {parse.group(3)}"
    text = " ".join(text.split())
    if text.count("[") != text.count("]"):
        text = text.replace("[", "").replace("]", "")
    return text.strip(" .") or type(exc).__name__
