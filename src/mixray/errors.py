"""Input errors that name the offending file and field."""

from __future__ import annotations

import os


class InputError(ValueError):
    """Bad user input: ``file`` is the file at fault, ``field`` the setting or key."""

    def __init__(self, file: str | os.PathLike | None, field: str | None, message: str):
        self.file = str(file) if file is not None else None
        self.field = field
        self.message = message
        where = ": ".join(p for p in (self.file, self.field) if p)
        text = f"{where}: {message}" if where else message
        super().__init__(text.replace("\r", "\\r").replace("\n", "\\n"))  # one line, whatever the names hold
