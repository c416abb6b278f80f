"""Typed errors raised by the library; only the CLI turns them into messages and exit codes."""

from __future__ import annotations


class PtcError(Exception):
    """Base class of every error ptc raises on purpose."""


class InputError(PtcError):
    """An input file (or set of files) cannot be used; names the file and the reason.

    The CLI prints ``<path>: <reason>`` on one line and exits with code 2.
    """

    def __init__(self, path: str | None, reason: str):
        self.path = None if path is None else str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}" if self.path else reason)

    def __reduce__(self):  # pickle as (path, reason), e.g. from an isolated decoding process
        return self.__class__, (self.path, self.reason)
