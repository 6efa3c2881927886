"""Named errors. Every layer raises a subclass of HazardnavError so the CLI and the UI can turn
any of them into one readable line (CLI) or one notification (UI) instead of a traceback."""

from __future__ import annotations


class HazardnavError(Exception):
    """Base of every error we raise on purpose: its message is meant for the user."""


class StoreError(HazardnavError):
    """The dataset store refused an operation."""


class NotFound(StoreError):
    """A row (image, box, model, job, ...) that was named does not exist."""


class VersionConflict(StoreError):
    """An edit named a stale version: someone else changed the row first."""


class SchemaTooNew(StoreError):
    """The database was written by a newer hazardnav than this one."""


class ValidationError(StoreError):
    """A value failed validation (box outside the image, unknown split, ...)."""


class UnknownClasses(StoreError):
    """An import names classes the store does not have (and --add-classes was not given)."""


class ImportFormatError(HazardnavError):
    """A file being imported is malformed. Names the file and the field at fault."""

    def __init__(self, file: object, field: str | None, message: str) -> None:
        self.file = str(file)
        self.field = field
        where = f"{self.file}" + (f": field '{field}'" if field else "")
        super().__init__(f"{where}: {message}")
