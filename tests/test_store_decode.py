"""Nothing broken gets in (issue [realdata] 6, [safe] 5 the store side): every image and depth
file is decoded in full at import and by add_image; a truncated or corrupt one is refused in
one line that names it and changes nothing, or with skip_bad is skipped and listed; a header
stating more pixels than the limit is refused before anything is decoded. Real files: JPEG
and PNG made by OpenCV and Pillow, and the real photos in ../shared when present, cut short."""

from __future__ import annotations

import io
import json
import struct
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from labeling.errors import ValidationError
from labeling.media_copier import MIN_ITEMS, worth_it
from labeling.media_formats import decode_problem, header_size, png_problem
from labeling.media_input import BadMediaFile
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from labeling.store import Store
from labeling.store_import_scan import scannable
from tests.conftest import REALDATA, needs_shared

W, H = 64, 48


def _photo(seed: int = 0, w: int = W, h: int = H) -> np.ndarray:
    """A smooth picture with texture (compresses like a photo, not like noise)."""
    y, x = np.mgrid[0:h, 0:w]
    rng = np.random.default_rng(seed)
    base = np.stack([(x * 3 + seed) % 256, (y * 5) % 256, ((x + y) * 2) % 256], axis=2)
    return np.clip(base + rng.integers(0, 30, (h, w, 3)), 0, 255).astype(np.uint8)


def _jpeg(seed: int = 0, **kw) -> bytes:
    return cv2.imencode(".jpg", _photo(seed, **kw), [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()


def _png(seed: int = 0, **kw) -> bytes:
    return cv2.imencode(".png", _photo(seed, **kw))[1].tobytes()


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _adam7_png(rgb: np.ndarray) -> bytes:
    """An interlaced (Adam7) 8-bit RGB PNG, which neither OpenCV nor Pillow writes."""
    h, w = rgb.shape[:2]
    raw = b""
    for x0, y0, dx, dy in ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4),
                           (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2)):
        sub = rgb[y0::dy, x0::dx]
        if sub.size:
            raw += b"".join(b"\x00" + row.tobytes() for row in sub)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 1))
            + _chunk(b"IDAT", zlib.compress(raw)) + _chunk(b"IEND", b""))


def _cuts(data: bytes) -> list[bytes]:
    """The file cut at several places, down to its last byte."""
    n = len(data)
    return [data[:k] for k in sorted({n // 4, n // 2, (3 * n) // 4, n - 40, n - 12, n - 2, n - 1})]


def test_whole_files_pass_and_cut_files_fail_in_every_format() -> None:
    """The decode check agrees with OpenCV on whole files and refuses every cut one."""
    photo = _photo(3)
    pil = {}
    for fmt, kw in (("PNG", {}), ("JPEG", {"progressive": True}), ("BMP", {}), ("TIFF", {}),
                    ("WEBP", {"lossless": True}), ("WEBP", {"quality": 60})):
        b = io.BytesIO()
        Image.fromarray(photo).save(b, fmt, **kw)
        pil[f"{fmt}{kw}"] = b.getvalue()
    grey16 = cv2.imencode(".png", (photo[:, :, 0].astype(np.uint16) * 200))[1].tobytes()
    palette = io.BytesIO()
    Image.fromarray(photo).convert("P").save(palette, "PNG")
    samples = {"cv2 jpeg": _jpeg(), "cv2 png": _png(), "16-bit png": grey16,
               "palette png": palette.getvalue(), "interlaced png": _adam7_png(photo), **pil}
    for name, data in samples.items():
        ext = {b"\x89P": ".png", b"\xff\xd8": ".jpg", b"BM": ".bmp", b"II": ".tif",
               b"RI": ".webp"}[data[:2]]
        assert decode_problem(data, ext) is None, name
        assert cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) is not None
        assert header_size(data) == (W, H), name
        if ext in (".png", ".jpg"):
            for cut in _cuts(data):
                assert decode_problem(cut, ext) is not None, (name, len(cut), len(data))


def test_png_problems_are_named() -> None:
    data = bytearray(_png(1))
    idat = data.index(b"IDAT")
    flipped = bytearray(data)
    flipped[idat + 20] ^= 0xFF
    assert "checksum of its IDAT chunk" in png_problem(bytes(flipped))
    assert "IEND" in png_problem(bytes(data[:-12]))
    assert "cut short" in png_problem(bytes(data[: idat + 30]))


@needs_shared
def test_real_photos_cut_short_are_refused() -> None:
    files = sorted(REALDATA.rglob("*.jpg"))[:6] + sorted(REALDATA.rglob("*.png"))[:3]
    assert files
    for f in files:
        data = f.read_bytes()
        ext = ".png" if data.startswith(b"\x89PNG") else ".jpg"
        assert decode_problem(data, ext) is None, f
        for cut in _cuts(data):
            assert decode_problem(cut, ext) is not None, (f, len(cut))


def _records(folder: Path, n: int, bad: dict[int, bytes] | None = None,
             depth: dict[int, bytes] | None = None) -> DatasetRecords:
    """n distinct JPEG files with a box each; `bad` replaces some files' bytes, `depth` adds
    depth files to some records."""
    folder.mkdir(parents=True, exist_ok=True)
    imgs = []
    base = _photo(7, 16, 12)
    for k in range(n):
        f = folder / f"im{k:04d}.png"
        if bad and k in bad:
            f.write_bytes(bad[k])
        elif not f.exists():
            a = base.copy()
            a[0, 0] = (k % 256, k // 256, 9)
            f.write_bytes(cv2.imencode(".png", a)[1].tobytes())
        rec = ImageRecord(name=f.name, width=16, height=12, file=f,
                          boxes=[BoxRecord("person", 1, 1, 8, 9)])
        if depth and k in depth:
            rec.depth_file = folder / f"d{k:04d}.png"
            rec.depth_file.write_bytes(depth[k])
        imgs.append(rec)
    return DatasetRecords(classes=["person"], images=imgs)


def _state(store: Store) -> tuple:
    files = sorted(p.relative_to(store.media_dir).as_posix()
                   for p in store.media_dir.rglob("*") if p.is_file())
    return store.info()["tables"], files


def _refused(store: Store, recs: DatasetRecords, error: type = BadMediaFile) -> str:
    before = _state(store)
    with pytest.raises(error) as e:
        store.import_records(recs, add_classes=True)
    assert _state(store) == before  # nothing changed
    message = str(e.value)
    assert "\n" not in message
    return message


CUT = {"jpeg": lambda: _jpeg(5, w=16, h=12)[:-300], "png": lambda: _png(5, w=16, h=12)[:-30]}


@pytest.mark.parametrize("kind", ["jpeg", "png"])
def test_a_truncated_file_is_refused_by_name_and_changes_nothing(store: Store, tmp_path: Path,
                                                                 kind: str) -> None:
    recs = _records(tmp_path / "src", 20, bad={13: CUT[kind]()})
    message = _refused(store, recs)
    assert "'im0013.png'" in message and str(tmp_path / "src" / "im0013.png") in message
    assert "truncated" in message


def test_skip_bad_skips_and_lists_the_broken_files(store: Store, tmp_path: Path) -> None:
    recs = _records(tmp_path / "src", 20, bad={3: CUT["jpeg"](), 11: b"not an image at all"})
    counts = store.import_records(recs, add_classes=True, skip_bad=True)
    assert counts["images"] == 18 and counts["images_skipped"] == 2
    assert [s["name"] for s in counts["skipped"]] == ["im0003.png", "im0011.png"]
    assert "truncated JPEG" in counts["skipped"][0]["error"]
    assert str(tmp_path / "src" / "im0003.png") == counts["skipped"][0]["file"]
    names = {im["name"] for im in store.images.find()}
    assert "im0003.png" not in names and "im0004.png" in names
    assert counts["boxes"] == 18


def test_a_truncated_depth_file_is_refused_or_skipped(store: Store, tmp_path: Path) -> None:
    depth = cv2.imencode(".png", np.full((12, 16), 1500, np.uint16))[1].tobytes()
    recs = _records(tmp_path / "src", 5, depth={1: depth, 2: depth[:-20]})
    message = _refused(store, recs)
    assert "'im0002.png' depth" in message and "d0002.png" in message
    counts = store.import_records(recs, add_classes=True, skip_bad=True)
    assert counts["images"] == 4 and counts["skipped"][0]["name"] == "im0002.png"
    assert store.images.load_depth(store.images.find()[1]["id"]) is not None


def test_add_image_decodes_in_full(store: Store, tmp_path: Path) -> None:
    """The UI's and bag import's entry: a cut JPEG is refused, naming it; nothing stored."""
    with pytest.raises(BadMediaFile, match=r"frame#7: the image is broken: truncated JPEG"):
        store.images.add(_jpeg(1)[:-500], name="frame#7")
    f = tmp_path / "cut.png"
    f.write_bytes(_png(1)[:-100])
    with pytest.raises(BadMediaFile, match=r"cut\.png.* is broken: truncated PNG"):
        store.images.add(f)
    with pytest.raises(BadMediaFile, match="depth"):
        store.images.add(_png(2), depth=cv2.imencode(".png", np.ones((H, W), np.uint16))[1]
                        .tobytes()[:-30])
    assert store.images.count() == 0 and not [p for p in store.media_dir.rglob("*")
                                              if p.is_file()]
    assert store.images.add(_jpeg(1)) == 1  # the whole file goes in


def _bomb_png(w: int, h: int) -> bytes:
    """A PNG whose header says w x h grey pixels, with one tiny (wrong) IDAT: a file of a
    few dozen bytes that would decode to w*h bytes."""
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + _chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + _chunk(b"IEND", b""))


def test_a_header_over_the_pixel_limit_is_refused_before_decoding(store: Store,
                                                                  tmp_path: Path) -> None:
    """20000x20000 stated by both the file and its annotation: refused from the header."""
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(_bomb_png(20000, 20000))
    recs = DatasetRecords(classes=["person"], images=[ImageRecord(
        name="bomb.png", width=20000, height=20000, file=bomb,
        boxes=[BoxRecord("person", 1, 1, 100, 100)])])
    t0 = time.perf_counter()
    message = _refused(store, recs)
    assert time.perf_counter() - t0 < 2
    assert "20000x20000" in message and "over the limit" in message and "'bomb.png'" in message
    with pytest.raises(ValidationError, match="over the limit"):
        store.images.add(_bomb_png(20000, 20000), name="upload")


# ---- the helper-process path (from MIN_ITEMS files): the same refusals, the same words ----

scan_only = pytest.mark.skipif(not worth_it(MIN_ITEMS), reason="one CPU: no helper process")


def _in_process(recs: DatasetRecords) -> DatasetRecords:
    """The same records without sizes: the in-process path reads every file first."""
    return DatasetRecords(classes=recs.classes, images=[
        ImageRecord(name=r.name, width=0, height=0, file=r.file, boxes=list(r.boxes))
        for r in recs.images])


@scan_only
@pytest.mark.parametrize("kind", ["jpeg", "png", "pixels"])
def test_the_helper_path_refuses_what_the_in_process_path_refuses(
        tmp_path: Path, kind: str, monkeypatch) -> None:
    bad = CUT[kind]() if kind != "pixels" else _png(5, w=40, h=30)
    if kind == "pixels":
        monkeypatch.setenv("HAZARDNAV_MAX_PIXELS", "1000")  # 16x12 passes, 40x30 does not
    recs = _records(tmp_path / "src", MIN_ITEMS, bad={700: bad})
    if kind == "pixels":
        recs.images[700].width, recs.images[700].height = 40, 30
    assert scannable(recs.images)
    messages = []
    for n, r in enumerate((recs, _in_process(recs))):
        s = Store.open(tmp_path / f"s{n}" / "s.db")
        try:
            messages.append(_refused(s, r))
            assert not [p for p in s.media_dir.rglob("*") if p.is_file()]
        finally:
            s.close()
    assert messages[0] == messages[1]
    assert "'im0700.png'" in messages[0]


@scan_only
def test_the_helper_path_skips_bad_files_as_the_in_process_path_does(tmp_path: Path) -> None:
    bad = {5: CUT["jpeg"](), 400: CUT["png"](), 401: b"plain text"}
    recs = _records(tmp_path / "src", MIN_ITEMS, bad=bad)
    recs.images[400].boxes.append(BoxRecord("person", 30, 1, 40, 5))  # outside: its file is bad
    out = []
    for n, r in enumerate((recs, _in_process(recs))):
        s = Store.open(tmp_path / f"s{n}" / "s.db")
        try:
            counts = s.import_records(r, add_classes=True, skip_bad=True)
            rows = s.db.execute("SELECT sha256, file, name FROM images ORDER BY id").fetchall()
            out.append((counts, [tuple(x) for x in rows]))
        finally:
            s.close()
    (a, rows_a), (b, rows_b) = out
    assert a == b and rows_a == rows_b
    assert a["images"] == MIN_ITEMS - 3
    assert [e["name"] for e in a["skipped"]] == ["im0005.png", "im0400.png", "im0401.png"]


@scan_only
def test_a_jpeg_only_import_decodes_in_the_helper(tmp_path: Path) -> None:
    """JPEGs need OpenCV, which the helper imports from the store's own installation."""
    folder = tmp_path / "src"
    folder.mkdir()
    imgs = []
    for k in range(MIN_ITEMS):
        f = folder / f"j{k:04d}.jpg"
        f.write_bytes(_jpeg(k, w=16, h=12) if k != 999 else _jpeg(k, w=16, h=12)[:-200])
        imgs.append(ImageRecord(name=f.name, width=16, height=12, file=f))
    recs = DatasetRecords(classes=[], images=imgs)
    store = Store.open(tmp_path / "s.db")
    try:
        message = _refused(store, recs)
        assert "'j0999.jpg'" in message and "truncated JPEG" in message
        counts = store.import_records(recs, skip_bad=True)
        assert counts["images"] == MIN_ITEMS - 1 and counts["skipped"][0]["name"] == "j0999.jpg"
    finally:
        store.close()


def _coco_with_a_cut_file(tmp: Path) -> Path:
    """A COCO folder of three JPEGs, the second cut short."""
    img = tmp / "coco" / "img"
    img.mkdir(parents=True)
    entries = []
    for k in range(3):
        data = _jpeg(k, w=20, h=10)
        (img / f"p{k}.jpg").write_bytes(data[:-150] if k == 1 else data)
        entries.append({"id": k + 1, "file_name": f"p{k}.jpg", "width": 20, "height": 10})
    doc = {"images": entries, "categories": [{"id": 1, "name": "person"}],
           "annotations": [{"id": k + 1, "image_id": k + 1, "category_id": 1,
                            "bbox": [1, 1, 5, 5]} for k in range(3)]}
    (tmp / "coco" / "ann.json").write_text(json.dumps(doc))
    return tmp / "coco"


def test_import_command_refuses_or_skips_with_skip_bad(tmp_path: Path, capsys) -> None:
    from app.cli.main import main

    d = _coco_with_a_cut_file(tmp_path)
    db = tmp_path / "h.db"
    args = ["--db", str(db), "import", "coco", str(d / "ann.json"), "--images", str(d / "img")]
    assert main(args) == 1
    errors = [ln for ln in capsys.readouterr().err.splitlines() if "Error" in ln]
    assert len(errors) == 1 and "p1.jpg" in errors[0] and "truncated JPEG" in errors[0]
    assert main(args + ["--skip-bad"]) == 0
    out = capsys.readouterr().out
    assert "imported 2 images" in out and "skipped 1 bad file:" in out and "p1.jpg" in out
    assert main(args + ["--skip-bad", "--json"]) == 0  # again: nothing new, p1 listed again
    summary = json.loads(capsys.readouterr().out)
    assert summary["images"] == 0 and summary["images_skipped"] == 1


def test_import_job_skip_bad_param(tmp_path: Path) -> None:
    from app.jobs.worker import Worker

    d = _coco_with_a_cut_file(tmp_path)
    db = tmp_path / "j.db"
    store = Store.open(db)
    params = {"format": "coco", "path": str(d / "ann.json"), "images": str(d / "img")}
    refused = store.jobs.enqueue("import", params)
    skipping = store.jobs.enqueue("import", {**params, "skip_bad": True})
    Worker(db, worker_id="t", lease_s=10, poll_s=0.05, kinds=["import"]).run_until_idle()
    job = store.jobs.get(refused)
    assert job["state"] == "failed" and "p1.jpg" in job["error"]
    job = store.jobs.get(skipping)
    assert job["state"] == "done" and job["result"]["images"] == 2
    assert job["result"]["skipped"][0]["name"] == "p1.jpg" and "skipped:" in job["log"]
    store.close()


@scan_only
def test_two_scanning_helpers_give_the_first_error_and_skip_as_one(tmp_path: Path,
                                                                   monkeypatch) -> None:
    """An import split between two helper processes: the error raised is still the first in
    record order (a bad file in the second half does not hide a bad box in the first), and
    skip_bad stores exactly what the in-process path stores."""
    from labeling import media_copier

    monkeypatch.setenv(media_copier.ENV_SCANNERS, "2")
    n = 2 * MIN_ITEMS
    assert media_copier.scanners(n) == 2
    recs = _records(tmp_path / "src", n, bad={1500: CUT["png"](), 1700: CUT["jpeg"]()})

    def refused(k: int, r: DatasetRecords, error: type = BadMediaFile) -> str:
        s = Store.open(tmp_path / f"e{k}" / "s.db")
        try:
            return _refused(s, r, error)
        finally:
            s.close()

    assert "'im1500.png'" in refused(0, recs)
    recs.images[900].boxes.append(BoxRecord("person", 30, 1, 40, 5))  # before both files
    messages = [refused(k, r, ValidationError) for k, r in ((1, recs), (2, _in_process(recs)))]
    assert messages[0] == messages[1] and "'im0900.png' box #1" in messages[0]
    recs.images[900].boxes.pop()
    out = []
    for k, r in ((3, recs), (4, _in_process(recs))):
        s = Store.open(tmp_path / f"e{k}" / "s.db")
        counts = s.import_records(r, add_classes=True, skip_bad=True)
        out.append((counts, [tuple(x) for x in s.db.execute(
            "SELECT sha256, file, name FROM images ORDER BY id").fetchall()]))
        assert len([p for p in s.media_dir.rglob("*.png")]) == n - 2
        s.close()
    assert out[0] == out[1] and out[0][0]["images"] == n - 2
    assert [e["name"] for e in out[0][0]["skipped"]] == ["im1500.png", "im1700.png"]
