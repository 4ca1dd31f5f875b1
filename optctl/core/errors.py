"""The project's typed errors.

``UserError`` and its subclasses are mistakes a user can fix (a bad file, a bad option, a
goal off the map): the CLI prints their message as one line and exits with status 2, never a
traceback. Anything else escaping a command is a bug in optctl.
"""


class OptctlError(Exception):
    """Base of every error optctl raises on purpose."""


class UserError(OptctlError):
    """A mistake in what the user gave us; reported in one line, exit status 2."""


class FormatError(UserError):
    """A file or message in a format we read is malformed; says where when it can."""

    def __init__(self, message: str, file: str | None = None, line: int | None = None):
        self.file = file
        self.line = line
        where = ""
        if file is not None:
            where = f"{file}" + (f":{line}" if line is not None else "") + ": "
        elif line is not None:
            where = f"line {line}: "
        super().__init__(f"{where}{message}")
