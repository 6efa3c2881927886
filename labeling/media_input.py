"""Images and depth maps entering the store: refused unless whole, named when refused.

Every colour and depth file an import or `Store.add_image` takes (files, encoded bytes from a
bag or the UI) goes through here: its format is sniffed, its size read from the header and
checked against the pixel limit (labeling/limits.py) before any decoding, and then the whole
file is decoded (labeling/media_formats.decode_problem), so a truncated JPEG or PNG is
refused with one line that names it instead of being stored broken. The failures a file
itself causes raise `BadMediaFile`, which `import_records(..., skip_bad=True)` skips and
lists instead of refusing the import; every other check (the annotation's size, boxes) still
refuses it. The media helper process (labeling/media_worker.py) runs the same checks, in the
same order, on the files it reads.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from labeling import media
from labeling.errors import ValidationError
from labeling.limits import check_pixels, max_pixels
from labeling.media_formats import Refused, check_file
from labeling.media_worker import read_file


class BadMediaFile(ValidationError):
    """An image or depth file that cannot be stored as it is: missing, unreadable, not an
    image, over the pixel limit, or broken (it does not decode in full)."""


def read_source(path: str | Path, what: str) -> bytes:
    """A source file's bytes; a missing or unreadable one is a BadMediaFile naming it."""
    try:
        return read_file(os.fspath(path))
    except FileNotFoundError:
        raise BadMediaFile(f"{what}: file {path} does not exist") from None
    except OSError as e:
        raise BadMediaFile(f"{what}: cannot read {path}: {e.strerror}") from None


def checked_pixels(width: int, height: int, what: str) -> None:
    """labeling.limits.check_pixels, as the BadMediaFile that it is for an import."""
    try:
        check_pixels(width, height, what)
    except BadMediaFile:
        raise
    except ValidationError as e:
        raise BadMediaFile(str(e)) from None


def check_encoded(data: bytes, what: str, where: Any = None) -> tuple[str, tuple[int, int]]:
    """(extension, (width, height)) of encoded image bytes that are whole; BadMediaFile
    otherwise (labeling.media_formats.check_file). `where`, the source path if any, is
    named in the message."""
    try:
        return check_file(data, what, where, max_pixels())
    except Refused as e:
        if e.kind == "pixels" and e.size is not None:
            checked_pixels(e.size[0], e.size[1], what)
        raise BadMediaFile(e.message or f"{what}: {e.size} pixels refused") from None


def rgb_input(rgb: Any, what: str) -> tuple[bytes, str, tuple[int, int]]:
    """(encoded bytes as stored, extension, (width, height)) of a colour image given as an
    array (stored as PNG), encoded bytes or a path (kept byte for byte once checked)."""
    if isinstance(rgb, np.ndarray):
        arr = rgb
        if arr.dtype != np.uint8:
            raise ValidationError(f"{what}: RGB array must be uint8, got {arr.dtype}")
        if arr.ndim == 2:
            arr = np.repeat(arr[:, :, None], 3, axis=2)
        elif arr.ndim == 3 and arr.shape[2] == 4:
            arr = arr[:, :, :3]
        return media.encode_rgb(arr), ".png", (arr.shape[1], arr.shape[0])
    where = None
    if isinstance(rgb, (str, Path)):
        data, where = read_source(rgb, what), rgb
    elif isinstance(rgb, (bytes, bytearray, memoryview)):
        data = bytes(rgb)
    else:
        raise ValidationError(f"{what}: expected an RGB array, image bytes or a path, "
                              f"got {type(rgb).__name__}")
    ext, size = check_encoded(data, what, where)
    return data, ext, size


def depth_input(depth: Any, scale: float, size: tuple[int, int], what: str) -> bytes:
    """16-bit PNG bytes of a depth map (uint16 or float-metre array, PNG bytes or a path),
    checked to be whole and to have the colour image's `size`."""
    if isinstance(depth, np.ndarray):
        arr = depth if depth.dtype == np.uint16 else (
            media.metres_to_depth(depth, scale) if np.issubdtype(depth.dtype, np.floating)
            else None)
        if arr is None:
            raise ValidationError(f"{what}: depth array must be uint16 or float metres, got "
                                  f"{depth.dtype}")
        if arr.ndim == 3 and arr.shape[2] == 1:
            arr = arr[:, :, 0]
        data = media.encode_depth(arr)
    else:
        label = f"{what} depth"
        if isinstance(depth, (str, Path)):
            data = read_source(depth, label)
        elif isinstance(depth, (bytes, bytearray, memoryview)):
            data = bytes(depth)
        else:
            raise ValidationError(f"{what}: depth must be an array, PNG bytes or a path, got "
                                  f"{type(depth).__name__}")
        check_encoded(data, label, depth if isinstance(depth, (str, Path)) else None)
        try:
            arr = media.decode_depth(data, label)
        except ValidationError as e:  # decodes, but is no depth map (colour, 32-bit, ...)
            raise BadMediaFile(str(e)) from None
        if not data.startswith(b"\x89PNG"):
            data = media.encode_depth(arr)
    if (arr.shape[1], arr.shape[0]) != tuple(size):
        raise ValidationError(f"{what}: depth is {arr.shape[1]}x{arr.shape[0]} but the image is "
                              f"{size[0]}x{size[1]}; depth must be aligned to the colour image")
    return data
