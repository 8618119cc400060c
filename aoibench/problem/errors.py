"""The one error type for bad input: names the file, the field and what was expected."""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input (an instance, a plan, a checkpoint). The CLI turns it into exit code 2."""

    def __init__(self, message: str, *, source: str | None = None, field: str | None = None):
        self.source = source
        self.field = field
        self.detail = message
        parts = [p for p in (source, field) if p]
        super().__init__(": ".join([*parts, message]))
