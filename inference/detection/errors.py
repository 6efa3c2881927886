"""Named errors of the detector package (messages are for the user)."""

from __future__ import annotations

from labeling.errors import HazardnavError


class DetectorError(HazardnavError):
    """A detector could not be built, loaded, trained or evaluated as asked."""


class ClassMismatch(DetectorError):
    """A checkpoint's class list differs from the store's taxonomy."""


class BadWeights(DetectorError):
    """A weights file is missing, unreadable or does not fit the model."""
