"""The one error type users see: a bad input, named by file and field."""

from __future__ import annotations

import os


class HoiError(Exception):
    """A user-facing error. The CLI prints ``str(err)`` as one line and exits non-zero."""

    exit_code = 2


class InputError(HoiError):
    """Bad input data: names the file and the field that are wrong.

    ``str()`` gives ``"<file>: <field>: <message>"`` (field omitted when None).
    """

    def __init__(self, path: str | os.PathLike | None, field: str | None, message: str):
        self.path = None if path is None else os.fspath(path)
        self.field = field
        self.message = message
        super().__init__(self.__str__())

    def __reduce__(self):  # survive pickling across dask workers
        return (type(self), (self.path, self.field, self.message))

    def __str__(self) -> str:  # one line, always
        parts = [p for p in (self.path, self.field) if p]
        text = ": ".join(parts + [self.message])
        return " ".join(text.split())


class StoreError(HoiError):
    """A store that is missing, incomplete, of another schema or being written."""
