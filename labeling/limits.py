"""Size limits checked before an image is decoded, wherever images enter the store.

A 20000x20000 PNG is a few kilobytes on disk and gigabytes once decoded (a decompression
bomb), so the pixel count is read from the file's header and refused before any decoding.
The limit is generous for real cameras (a 12K frame is ~80 megapixels) and can be raised with
the environment variable HAZARDNAV_MAX_PIXELS for unusual sensors.
"""

from __future__ import annotations

import os

from labeling.errors import ValidationError

DEFAULT_MAX_PIXELS = 100_000_000
ENV_MAX_PIXELS = "HAZARDNAV_MAX_PIXELS"


def max_pixels() -> int:
    """The pixel limit in force: HAZARDNAV_MAX_PIXELS if set (a positive integer), else 100 M."""
    raw = os.environ.get(ENV_MAX_PIXELS)
    if raw is None or not raw.strip():
        return DEFAULT_MAX_PIXELS
    try:
        value = int(raw)
    except ValueError:
        raise ValidationError(f"{ENV_MAX_PIXELS}={raw!r} is not a whole number of pixels") from None
    if value < 1:
        raise ValidationError(f"{ENV_MAX_PIXELS}={raw!r} must be a positive number of pixels")
    return value


def check_pixels(width: int, height: int, what: str) -> None:
    """Refuse an image whose header states a size of 0 or more pixels than the limit."""
    if width <= 0 or height <= 0:
        raise ValidationError(f"{what}: empty image ({width}x{height} pixels)")
    limit = max_pixels()
    if width * height > limit:
        raise ValidationError(
            f"{what}: {width}x{height} = {width * height:,} pixels is over the limit of "
            f"{limit:,} (set {ENV_MAX_PIXELS} to raise it)")
