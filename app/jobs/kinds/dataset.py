"""Dataset kinds: `import` and `export`, the queued form of `hazardnav import` / `export`.

Reading the files (the slow part: parsing, hashing, image headers) reports progress; the rows
are written by `Store.import_records` in ONE transaction, so a failed or cancelled import leaves
the store as it was and a retry starts clean.
"""

from __future__ import annotations

from pathlib import Path

from app.jobs.context import JobContext
from app.jobs.registry import job_kind
from app.jobs.schema import Field, Schema
from labeling.formats import READ_FORMATS, WRITE_FORMATS
from labeling.records import SPLITS

IMPORT = Schema("import", (
    Field("format", "choice", choices=READ_FORMATS, required=True, form=True,
          help="the dataset's format"),
    Field("path", "path", required=True, form=True,
          help="annotation file, folder or .zip archive"),
    Field("images", "path", form=True, help="folder of the image files (if not beside)"),
    Field("add_classes", "bool", False, form=True, help="add classes the store does not have"),
    Field("split", "choice", choices=SPLITS, help="put every image in this split"),
    Field("class_map", "dict", item="str", help='rename classes, e.g. {"Stairs": "staircase"}'),
    Field("skip_bad", "bool", False, form=True,
          help="skip (and list) files that do not decode in full instead of refusing the import"),
    Field("follow_symlinks", "bool", False,
          help="accept files linked from outside the dataset folder"),
), max_minutes=12 * 60.0)

EXPORT = Schema("export", (
    Field("format", "choice", choices=WRITE_FORMATS, required=True, form=True),
    Field("out_dir", "path", required=True, form=True, writes=True,
          help="folder to write into"),
    Field("split", "choice", choices=SPLITS, help="only this split (default: all)"),
    Field("segments", "choice", "auto", choices=("auto", "yes", "no"),
          help="yolo: Ultralytics segment lines (polygons) instead of boxes; auto (default): "
               "when any box has a mask"),
), max_minutes=12 * 60.0)


@job_kind("import", schema=IMPORT)
def import_job(ctx: JobContext, params: dict) -> dict:
    """Params: format (coco|yolo|voc|labelme|rgbd), path, images (optional folder),
    add_classes (bool), split (optional), class_map (optional {"Stairs": "staircase"}),
    skip_bad (bool: skip and list image or depth files that do not decode in full, instead of
    failing), follow_symlinks (bool: accept files linked from outside the dataset folder).
    Result: the store's import summary (skipped files under "skipped")."""
    from labeling.formats import read_dataset

    fmt = params["format"]
    path = Path(params["path"])
    images = Path(params["images"]) if params.get("images") else None
    opts = {k: params[k] for k in ("split", "class_map") if params.get(k)}
    ctx.progress(0.0, f"reading {fmt} from {path.name}")
    records = read_dataset(fmt, path, images=images,
                           progress=lambda f: ctx.progress(0.4 * f, f"reading {path.name}"),
                           follow_symlinks=bool(params.get("follow_symlinks")), **opts)
    if not params.get("add_classes"):
        from labeling.formats import drop_unused_classes

        drop_unused_classes(records, ctx.store.classes.names())
    n_boxes = sum(len(i.boxes) for i in records.images)
    ctx.log(f"read {len(records.images)} images, {n_boxes} boxes from {path}")
    for line in records.warnings:
        ctx.log(f"warning: {line}")
    ctx.progress(0.4, "checking and writing rows")

    def rows_progress(done: int, total: int) -> None:
        ctx.progress(0.4 + 0.55 * done / max(1, total), f"image {done}/{total}")

    summary = ctx.store.import_records(records, add_classes=bool(params.get("add_classes")),
                                       progress=rows_progress,
                                       skip_bad=bool(params.get("skip_bad")))
    for entry in summary.get("skipped") or []:
        ctx.log(f"skipped: {entry['error']}")
    ctx.log(f"import summary: {summary}")
    ctx.progress(1.0, "imported")
    return dict(summary) if isinstance(summary, dict) else {"summary": summary}


@job_kind("export", schema=EXPORT)
def export_job(ctx: JobContext, params: dict) -> dict:
    """Params: format, out_dir, split (optional), segments (yolo: auto|yes|no). Result:
    counts written and the folder."""
    from labeling.formats import write_dataset

    fmt = params["format"]
    out_dir = Path(params["out_dir"])
    ctx.progress(0.0, "reading rows")
    records = ctx.store.export_records(params.get("split"))
    ctx.progress(0.1, f"writing {fmt} to {out_dir}")
    segments = {"yes": True, "no": False}.get(params.get("segments") or "auto")
    write_dataset(fmt, records, out_dir,
                  progress=lambda f: ctx.progress(0.1 + 0.9 * f, f"writing {out_dir.name}"),
                  segments=segments if fmt == "yolo" else None)
    n_boxes = sum(len(i.boxes) for i in records.images)
    ctx.log(f"wrote {len(records.images)} images, {n_boxes} boxes to {out_dir}")
    ctx.progress(1.0, "exported")
    return {"format": fmt, "out_dir": str(out_dir), "images": len(records.images),
            "boxes": n_boxes, "classes": list(records.classes)}
