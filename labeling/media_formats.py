"""What an image file is, in the standard library only: its format, its size from the header,
and whether a PNG or JPEG is whole.

Used on both sides of an import: in the store's process (labeling/media_input.py) and in the
media helper process (labeling/media_worker.py, a bare `python -I -S` that must start in
milliseconds, so nothing here imports numpy, OpenCV or the project). Sizes come from headers
so that a decompression bomb (a few kilobytes that decode to gigabytes) is refused before
anything is decoded (labeling/limits.py). `png_problem` inflates a PNG's whole image data
(every chunk's CRC, the zlib stream to its end, the exact number of bytes its size implies,
every row's filter byte), which is what decoding it checks, at zlib's speed and without
un-filtering pixels; `jpeg_problem` finds a JPEG cut short (no end-of-image marker after its
first scan), which some OpenCV versions decode without complaint.
"""

from __future__ import annotations

import struct
import zlib

MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"\x89PNG\r\n\x1a\n", ".png"),
    (b"\xff\xd8\xff", ".jpg"),
    (b"BM", ".bmp"),
    (b"II*\x00", ".tif"),
    (b"MM\x00*", ".tif"),
)
NOT_AN_IMAGE = "not an image file (PNG, JPEG, BMP, TIFF or WebP)"
NO_SIZE = "the image size cannot be read from the file's header"
PNG_SIG = b"\x89PNG\r\n\x1a\n"
_SOF = frozenset((0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF))
# PNG colour type -> (channels, allowed bit depths)
_PNG_TYPES = {0: (1, (1, 2, 4, 8, 16)), 2: (3, (8, 16)), 3: (1, (1, 2, 4, 8)),
              4: (2, (8, 16)), 6: (4, (8, 16))}
_PNG_CRITICAL = (b"IHDR", b"PLTE", b"IDAT", b"IEND")
_EXTRA_BYTES = 1 << 28  # image data past what a PNG's size needs that is still inflated
# Adam7 passes: (x start, y start, x step, y step)
_ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2),
          (0, 1, 1, 2))


class Refused(Exception):
    """Why `check_file` refuses a file: kind "file" (message says why) or "pixels" (over the
    pixel limit or empty: `size`, so the caller words it with labeling.limits)."""

    def __init__(self, kind: str, message: str, size: tuple[int, int] | None = None) -> None:
        super().__init__(message)
        self.kind, self.message, self.size = kind, message, size


def check_file(data: bytes, what: str, where: object, max_pixels: int
               ) -> tuple[str, tuple[int, int]]:
    """(extension, (width, height)) of an image file that is whole; raises Refused. The
    order is the safe one: format, header size against `max_pixels`, then the full decode.
    `what` names the image and `where` its source (or None) in messages."""
    ext = sniff_ext(data)
    if ext is None:
        raise Refused("file", f"{what}: {NOT_AN_IMAGE}")
    size = header_size(data)
    if size is None:
        raise Refused("file", f"{what}: {NO_SIZE}" + (f" ({where})" if where else ""))
    w, h = size
    if w <= 0 or h <= 0 or w * h > max_pixels:
        raise Refused("pixels", "", (w, h))
    problem = decode_problem(data, ext)
    if problem is not None:
        raise Refused("file", f"{what}: {where or 'the image'} is broken: {problem}")
    return ext, (int(w), int(h))


def sniff_ext(data: bytes) -> str | None:
    """File extension from the first bytes (None when not an image format we know)."""
    for magic, ext in MAGIC:
        if data.startswith(magic):
            return ext
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return ".webp"
    return None


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from the header of a PNG, JPEG, BMP, TIFF or WebP file, without
    decoding pixels; None when the header does not say."""
    try:
        if data.startswith(PNG_SIG):
            if len(data) >= 24 and data[12:16] == b"IHDR":
                w, h = struct.unpack(">II", data[16:24])
                return int(w), int(h)
            return None
        if data.startswith(b"\xff\xd8"):
            return _jpeg_size(data)
        if data.startswith(b"BM"):
            return _bmp_size(data)
        if data[:4] in (b"II*\x00", b"MM\x00*"):
            return _tiff_size(data)
        if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
            return _webp_size(data)
    except (struct.error, IndexError):  # a header cut short
        return None
    return None


def _jpeg_segments(data: bytes):
    """(marker, offset) of each header segment up to and including the first SOS."""
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        yield marker, i
        if marker == 0xDA:
            return
        i += 2 + struct.unpack(">H", data[i + 2: i + 4])[0]


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    for marker, i in _jpeg_segments(data):
        if marker in _SOF:
            if i + 9 > len(data):
                return None
            h, w = struct.unpack(">HH", data[i + 5: i + 9])
            return int(w), int(h)
    return None


def _bmp_size(data: bytes) -> tuple[int, int] | None:
    (dib,) = struct.unpack("<I", data[14:18])
    if dib == 12:  # BITMAPCOREHEADER
        w, h = struct.unpack("<HH", data[18:22])
    elif dib >= 40:
        w, h = struct.unpack("<ii", data[18:26])
    else:
        return None
    return int(w), abs(int(h))  # a negative height is a top-down bitmap


def _tiff_size(data: bytes) -> tuple[int, int] | None:
    end = "<" if data[:2] == b"II" else ">"
    (ifd,) = struct.unpack(end + "I", data[4:8])
    (count,) = struct.unpack(end + "H", data[ifd: ifd + 2])
    found: dict[int, int] = {}
    for k in range(count):
        e = ifd + 2 + 12 * k
        tag, typ = struct.unpack(end + "HH", data[e: e + 4])
        if tag in (256, 257):
            if typ == 3:  # SHORT, left-justified in the value field
                (found[tag],) = struct.unpack(end + "H", data[e + 8: e + 10])
            elif typ == 4:  # LONG
                (found[tag],) = struct.unpack(end + "I", data[e + 8: e + 12])
    if 256 in found and 257 in found:
        return found[256], found[257]
    return None


def _webp_size(data: bytes) -> tuple[int, int] | None:
    chunk = data[12:16]
    if chunk == b"VP8 " and data[23:26] == b"\x9d\x01\x2a":
        w, h = struct.unpack("<HH", data[26:30])
        return w & 0x3FFF, h & 0x3FFF
    if chunk == b"VP8L" and data[20] == 0x2F:
        (bits,) = struct.unpack("<I", data[21:25])
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8X":
        w = int.from_bytes(data[24:27], "little") + 1
        h = int.from_bytes(data[27:30], "little") + 1
        return w, h
    return None


class _Broken(Exception):
    """What is wrong with a PNG (png_problem's message)."""


_CHUNK_HEAD = struct.Struct(">I4s")
_CRC = struct.Struct(">I")
_IHDR = struct.Struct(">IIBBBBB")


def png_problem(data: bytes) -> str | None:
    """None when the PNG is whole and decodes, else what is wrong (for an error message)."""
    try:
        ihdr, idat, palette = _png_chunks(data)
        _png_data(ihdr, idat, palette)
    except _Broken as e:
        return str(e)
    return None


def _png_chunks(data: bytes) -> tuple[tuple, list, bool]:
    """(IHDR fields, IDAT bodies, has a palette), every critical chunk's CRC checked up to
    IEND. (Memoryviews: an image's data is sliced and checksummed without copies.)"""
    view = memoryview(data)
    n, i = len(data), 8
    head, crc_of, crc32 = _CHUNK_HEAD.unpack_from, _CRC.unpack_from, zlib.crc32
    ihdr: tuple | None = None
    idat: list = []
    palette = False
    while True:
        if i + 8 > n:
            raise _Broken("truncated PNG (it ends before its IEND chunk)")
        length, kind = head(data, i)
        end = i + 8 + length
        if end + 4 > n:
            raise _Broken(f"truncated PNG (the {kind.decode('latin-1')!r} chunk is cut short)")
        if kind in _PNG_CRITICAL:
            if crc32(view[i + 8: end], crc32(kind)) != crc_of(data, end)[0]:
                raise _Broken(f"corrupt PNG (the checksum of its {kind.decode('latin-1')} "
                              "chunk is wrong)")
        elif not 97 <= kind[0] <= 122:  # an unknown chunk must be ancillary (lower case)
            raise _Broken(f"PNG with an unknown critical chunk {kind.decode('latin-1')!r}")
        if ihdr is None:
            if kind != b"IHDR" or length != 13:
                raise _Broken("corrupt PNG (it does not start with an IHDR chunk)")
            ihdr = _IHDR.unpack_from(data, i + 8)
        elif kind == b"IDAT":
            idat.append(view[i + 8: end])
        elif kind == b"PLTE":
            palette = True
        elif kind == b"IEND":
            return ihdr, idat, palette
        i = end + 4


def _png_data(ihdr: tuple, idat: list, palette: bool) -> None:
    """The image data inflated to its end: exactly the bytes the size implies (or more),
    every row's filter type known."""
    w, h, depth, ctype, comp, filt, interlace = ihdr
    if ctype not in _PNG_TYPES or depth not in _PNG_TYPES[ctype][1]:
        raise _Broken(f"corrupt PNG (colour type {ctype} with bit depth {depth})")
    if comp != 0 or filt != 0 or interlace not in (0, 1):
        raise _Broken("corrupt PNG (unknown compression, filter or interlace method)")
    if ctype == 3 and not palette:
        raise _Broken("corrupt PNG (a palette image without a palette)")
    if not idat:
        raise _Broken("corrupt PNG (no image data)")
    passes = _png_passes(w, h, _PNG_TYPES[ctype][0] * depth, interlace)
    expected = sum(rows * stride for rows, stride in passes)
    z = zlib.decompressobj()
    try:
        raw = z.decompress(idat[0] if len(idat) == 1 else b"".join(idat), expected + 1)
        if len(raw) < expected:
            raise _Broken("truncated PNG (its image data ends early)")
        # more data than the size needs is harmless (decoders ignore it); a stream that does
        # not end properly is not. Inflated in bounded pieces: the excess can be a zip bomb.
        budget = _EXTRA_BYTES
        while not z.eof and z.unconsumed_tail and budget > 0:
            budget -= len(z.decompress(z.unconsumed_tail, 1 << 20))
    except zlib.error:
        raise _Broken("corrupt PNG (its image data does not decompress)") from None
    if budget <= 0:
        raise _Broken("corrupt PNG (far more image data than its size needs)")
    if not z.eof:
        raise _Broken("truncated PNG (its image data ends early)")
    start = 0
    for rows, stride in passes:
        if rows and max(raw[start: start + rows * stride: stride]) > 4:
            raise _Broken("corrupt PNG (a row has an unknown filter type)")
        start += rows * stride


def _png_passes(w: int, h: int, bits: int, interlace: int) -> list[tuple[int, int]]:
    """(rows, bytes per row with its filter byte) of each pass of the image data."""
    if not interlace:
        return [(h, 1 + (w * bits + 7) // 8)]
    out = []
    for x0, y0, dx, dy in _ADAM7:
        pw, ph = (w - x0 + dx - 1) // dx, (h - y0 + dy - 1) // dy
        if pw > 0 and ph > 0:
            out.append((ph, 1 + (pw * bits + 7) // 8))
    return out


def decode_problem(data: bytes, ext: str) -> str | None:
    """None when the whole file decodes, else what is wrong. PNG: `png_problem`; JPEG:
    `jpeg_problem`, then OpenCV decodes every coefficient (at 1/8 scale: libjpeg then skips
    most of the inverse DCT, not the entropy-coded data where a broken file fails); BMP,
    TIFF, WebP: OpenCV decodes them. OpenCV is imported on first use only (the helper process
    has it on its path only when asked, see media_worker)."""
    if ext == ".png":
        return png_problem(data)
    if ext == ".jpg":
        problem = jpeg_problem(data)
        if problem is not None:
            return problem
    import cv2
    import numpy as np

    flag = cv2.IMREAD_REDUCED_GRAYSCALE_8 if ext == ".jpg" else cv2.IMREAD_UNCHANGED
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    name = {".jpg": "JPEG", ".bmp": "BMP", ".tif": "TIFF", ".webp": "WebP"}.get(ext, ext)
    if arr is None:
        return f"corrupt {name} (it does not decode)"
    size = header_size(data)
    got = (arr.shape[1], arr.shape[0])
    if size is not None and ext == ".jpg":
        size = ((size[0] + 7) // 8, (size[1] + 7) // 8)
    if size is not None and got != size:
        return f"corrupt {name} (its header says one size, its pixels another)"
    return None


def jpeg_problem(data: bytes) -> str | None:
    """None when the JPEG has its end-of-image marker after its first scan, else why not.

    Entropy-coded data cannot contain FF D9 (an FF there is followed by 00 or a restart
    marker), so the last one in the file is the end of the image; a thumbnail's own FF D9
    lies inside an APP segment, before the first scan."""
    sos = None
    for marker, i in _jpeg_segments(data):
        if marker == 0xDA:
            sos = i
    if sos is None:
        return "truncated JPEG (it ends before its image data)"
    if data.rfind(b"\xff\xd9") < sos:
        return "truncated JPEG (no end-of-image marker: the file is cut short)"
    return None
