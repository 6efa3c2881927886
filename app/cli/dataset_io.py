"""`hazardnav import FORMAT ...` and `hazardnav export FORMAT OUT_DIR`.

Reading (parsing + checking every file) shows a tqdm bar; the store then writes everything in
one transaction, so a refused import changes nothing. Errors are HazardnavError subclasses, which
`main` prints as one line.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from app.cli.camera import camera_mount_options, mount_from_options, mount_meta
from app.cli.context import pass_ctx
from app.cli.progress import bar as progress_bar
from labeling.errors import HazardnavError
from labeling.formats import WRITE_FORMATS


class UsageError(HazardnavError):
    """A command-line value the formats cannot use (e.g. a bad --map entry)."""


def _class_map(entries: tuple[str, ...]) -> dict[str, str]:
    out = {}
    for e in entries:
        old, sep, new = e.partition("=")
        if not sep or not old.strip() or not new.strip():
            raise UsageError(f"--map '{e}': expected OLD=NEW (e.g. Stairs=staircase)")
        out[old.strip()] = new.strip()
    return out


def _norm(name: str) -> str:
    return "".join(ch for ch in name.lower() if ch.isalnum())


def _near_names(records, known: list[str], explicit: dict[str, str]) -> dict[str, str]:
    """Classes that differ from a store class only in case, spaces, '-' or '_' ('Glass Door' ->
    glass_door) are matched to it; anything else still needs --map or --add-classes."""
    by_norm = {_norm(k): k for k in known}
    out = {}
    for c in records.classes + [b.class_name for im in records.images for b in im.boxes]:
        if c in known or c in explicit or c in out:
            continue
        k = by_norm.get(_norm(c))
        if k is not None:
            out[c] = k
    return out


def _run_import(ctx, fmt: str, path: Path, images: Path | None, add_classes: bool,
                class_map: tuple[str, ...], as_json: bool, meta: dict | None = None,
                skip_bad: bool = False, **opts) -> None:
    from labeling.formats import read_dataset

    mapping = _class_map(class_map)
    with progress_bar(total=100, desc=f"reading {fmt}", unit="%", leave=False, percent=True,
                      disable=as_json, bar_format="{l_bar}{bar}| {elapsed}") as bar:

        def progress(f: float) -> None:
            bar.update(int(100 * f) - bar.n)

        records = read_dataset(fmt, path, images, progress=progress, class_map=mapping,
                               follow_symlinks=_follow_symlinks(), **opts)
    if meta:
        for rec in records.images:
            rec.meta = {**(rec.meta or {}), **meta}
    n_boxes = sum(len(i.boxes) for i in records.images)
    store = ctx.open_store()
    try:
        near = _near_names(records, store.classes.names(), mapping)
        if near:
            from labeling.formats import rename_classes

            rename_classes(records, near)
            if not as_json:
                click.echo("matched classes: " + ", ".join(f"{a} -> {b}" for a, b in near.items()))
        if not add_classes:
            from labeling.formats import drop_unused_classes

            drop_unused_classes(records, store.classes.names())
        with progress_bar(total=len(records.images), desc="storing", unit="img", leave=False,
                          disable=as_json) as bar:

            def store_progress(done: int, total: int) -> None:
                bar.update(done - bar.n)

            summary = store.import_records(records, add_classes=add_classes,
                                           progress=store_progress, skip_bad=skip_bad)
    finally:
        store.close()
    if as_json:
        if records.warnings:
            summary = {**summary, "warnings": records.warnings}
        click.echo(json.dumps(summary, default=str))
        return
    _print_warnings(records.warnings)
    added = summary.get("classes_added") or []
    click.echo(f"imported {summary.get('images', len(records.images))} images "
               f"({summary.get('images_existing', 0)} already stored), "
               f"{summary.get('boxes', n_boxes)} boxes from {path}"
               + (f"; added classes: {', '.join(added)}" if added else ""))
    skipped = summary.get("skipped") or []
    if skipped:
        click.echo(f"skipped {len(skipped)} bad file{'' if len(skipped) == 1 else 's'}:")
        for entry in skipped:
            click.echo(f"  {entry['error']}")


def _write_history(store, path: Path, split: str | None) -> None:
    """The box edit history (of the split's images when given) as a JSON list of rows."""
    import json

    rows = store.boxes.history()
    if split is not None:
        keep = set(store.images.ids(split=split))
        rows = [r for r in rows if r["image_id"] in keep]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rows, indent=1, default=str))
    click.echo(f"wrote {len(rows)} history rows to {path}")


def _print_warnings(lines: list[str], most: int = 10) -> None:
    """What the reader left out or changed, one line each (the first `most`, then a count)."""
    for line in lines[:most]:
        click.echo(f"warning: {line}", err=True)
    if len(lines) > most:
        click.echo(f"warning: ... and {len(lines) - most} more like these", err=True)


def _follow_symlinks() -> bool:
    ctx = click.get_current_context(silent=True)
    return bool(ctx is not None and ctx.meta.get("hazardnav.follow_symlinks"))


_follow_symlinks_option = click.option(
    "--follow-symlinks", is_flag=True, expose_value=False,
    callback=lambda ctx, _p, v: ctx.meta.__setitem__("hazardnav.follow_symlinks", v),
    help="Accept image and depth files reached through symbolic links that lead out of the "
         "dataset folder (refused by default).")

_common = [
    _follow_symlinks_option,
    click.option("--add-classes", is_flag=True, help="Add classes the store does not have."),
    click.option("--map", "class_map", multiple=True, metavar="OLD=NEW",
                 help="Rename a class while importing (repeatable), e.g. --map Stairs=staircase."),
    click.option("--split", type=click.Choice(["train", "val", "test"]), default=None,
                 help="Put every image in this split (default: from the layout, else train)."),
    click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON."),
    click.option("--skip-bad", is_flag=True, help="Skip (and list) image or depth files that "
                 "do not decode in full, instead of refusing the import."),
]


def _with_common(f):
    for opt in reversed(_common):
        f = opt(f)
    return f


def register(cli: click.Group) -> None:
    @cli.group("import")
    def import_group() -> None:
        """Import a labelled dataset (COCO, YOLO, VOC, labelme) or RGB-D frames into the store."""

    @import_group.command("coco")
    @click.argument("annotations", type=click.Path(exists=True, path_type=Path))
    @click.option("--images", type=click.Path(exists=True, file_okay=False, path_type=Path),
                  default=None, help="Folder holding the images (default: beside the JSON, "
                  "or images/<split>/).")
    @_with_common
    @pass_ctx
    def import_coco(ctx, annotations: Path, images: Path | None, add_classes: bool,
                    class_map: tuple[str, ...], split: str | None, as_json: bool,
                    skip_bad: bool) -> None:
        """COCO JSON file, a dataset folder, or a .zip of one.

        Example: hazardnav import coco instances_train.json --images images/ --add-classes"""
        _run_import(ctx, "coco", annotations, images, add_classes, class_map, as_json,
                    skip_bad=skip_bad, split=split)

    def _folder_cmd(fmt: str, doc: str):
        @import_group.command(fmt, help=doc)
        @click.argument("path", type=click.Path(exists=True, path_type=Path))
        @click.option("--images", type=click.Path(exists=True, file_okay=False, path_type=Path),
                      default=None, hidden=fmt == "yolo",
                      help="Extra folder to look for images in.")
        @_with_common
        @pass_ctx
        def cmd(ctx, path: Path, images: Path | None, add_classes: bool,
                class_map: tuple[str, ...], split: str | None, as_json: bool,
                skip_bad: bool) -> None:
            _run_import(ctx, fmt, path, images, add_classes, class_map, as_json,
                        skip_bad=skip_bad, split=split)

        return cmd

    _folder_cmd("yolo", "YOLO dataset folder or .zip (Ultralytics data.yaml, Darknet obj.data/"
                "obj.names, Roboflow).\n\nExample: hazardnav import yolo my_yolo_export/")
    _folder_cmd("voc", "Pascal VOC folder (Annotations/ + JPEGImages/, or Roboflow's XML beside "
                "images).\n\nExample: hazardnav import voc stairs_voc/ --map Stairs=staircase")
    _folder_cmd("cvat", "CVAT for-images XML (1.1): the XML file or a folder of them (.zip too)."
                "\n\nExample: hazardnav import cvat annotations.xml --add-classes")
    _folder_cmd("labelme", "Folder of labelme JSON files (rectangles/polygons become boxes)."
                "\n\nExample: hazardnav import labelme shots/ --add-classes")

    @import_group.command("rgbd")
    @click.argument("path", type=click.Path(exists=True, file_okay=False, path_type=Path))
    @click.option("--intrinsics", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                  default=None, help="Intrinsics file: JSON fx/fy/cx/cy, K or intrinsic_matrix, "
                  "ROS CameraInfo YAML, or a 3x3 matrix as text (default: one found in the folder).")
    @click.option("--depth-scale", type=float, default=None,
                  help="Depth units per metre (default 1000 = mm; TUM folders default to 5000).")
    @click.option("--depth-format", type=click.Choice(["auto", "mm", "tum", "sun", "nyu"]),
                  default="auto", show_default=True, help="How depth values are encoded.")
    @click.option("--max-dt", type=float, default=0.02, show_default=True,
                  help="TUM: largest colour/depth timestamp gap to pair (s).")
    @click.option("--split", type=click.Choice(["train", "val", "test"]), default=None,
                  help="Put every frame in this split (default: train).")
    @click.option("--color-files", default=None, metavar="PATTERN",
                  help="Any other layout: colour files relative to PATH with one {id}, e.g. 'cam/{id}.jpg'.")
    @click.option("--depth-files", default=None, metavar="PATTERN",
                  help="With --color-files: the depth file of each {id}, e.g. 'range/{id}.png'.")
    @click.option("--pose-files", default=None, metavar="PATTERN",
                  help="With --color-files: a 4x4 camera-to-world pose per {id}, e.g. 'poses/{id}.txt'.")
    @click.option("--world-up", type=click.Choice(["-y", "y", "z", "-z", "x", "-x"]), default="-y",
                  show_default=True, help="Which axis of the poses' world is up (7-Scenes: -y; "
                  "motion capture: z).")
    @camera_mount_options
    @_follow_symlinks_option
    @click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
    @_common[-1]
    @pass_ctx
    def import_rgbd(ctx, path: Path, intrinsics: Path | None, depth_scale: float | None,
                    depth_format: str, max_dt: float, split: str | None, color_files: str | None,
                    depth_files: str | None, pose_files: str | None, world_up: str,
                    camera_height: float | None, camera_pitch: float | None,
                    camera_forward: float | None, as_json: bool, skip_bad: bool) -> None:
        """Colour + depth frames: color/ + depth/ folders, TUM rgb.txt/depth.txt, rgbd.match,
        7-Scenes / 3DMatch frame-N.color|depth|pose files; any other layout with --color-files
        and --depth-files. Poses become the images' robot poses.

        The camera mount (--camera-*) is stored with every frame (`camera_mount`), as bag
        import does: the distance job's floor-plane distances and map positions use it.

        Example: hazardnav import rgbd tum_freiburg1_xyz/ --intrinsics fr1.json --camera-height 1.2"""
        mount = mount_meta(mount_from_options(camera_height, camera_pitch, camera_forward))
        _run_import(ctx, "rgbd", path, None, False, (), as_json,
                    meta=None if mount is None else {"camera_mount": mount}, skip_bad=skip_bad,
                    intrinsics=intrinsics,
                    depth_scale=depth_scale, depth_format=depth_format, split=split,
                    max_dt=max_dt, world_up=world_up,
                    parts={"color": color_files, "depth": depth_files, "pose": pose_files})

    @cli.command("export")
    @click.argument("fmt", metavar="FORMAT", type=click.Choice(list(WRITE_FORMATS)))
    @click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
    @click.option("--split", type=click.Choice(["train", "val", "test"]), default=None,
                  help="Export only this split.")
    @click.option("--with-model-boxes", is_flag=True, help="Also export model boxes (with scores).")
    @click.option("--segments/--no-segments", default=None,
                  help="yolo: write Ultralytics segment lines (polygons) for every box, or "
                       "plain boxes (default: segments when any box has a mask).")
    @click.option("--with-history", is_flag=True,
                  help="Also write OUT_DIR/history.json: every box edit (who, when, action, "
                       "the box before and after), with its image's name.")
    @pass_ctx
    def export_cmd(ctx, fmt: str, out_dir: Path, split: str | None, with_model_boxes: bool,
                   segments: bool | None, with_history: bool) -> None:
        """Write the store's images and boxes (and their masks, where FORMAT holds them) as
        FORMAT into OUT_DIR.

        Example: hazardnav export yolo out/yolo --split train --segments"""
        from labeling.formats import write_dataset

        store = ctx.open_store(create=False) if ctx.db_path.exists() else ctx.open_store()
        try:
            records = store.export_records(split, human_only=not with_model_boxes)
            with progress_bar(total=100, desc=f"writing {fmt}", unit="%", leave=False,
                              percent=True, bar_format="{l_bar}{bar}| {elapsed}") as bar:

                def progress(f: float) -> None:
                    bar.update(int(100 * f) - bar.n)

                write_dataset(fmt, records, out_dir, progress=progress,
                              segments=segments if fmt == "yolo" else None)
            if with_history:
                _write_history(store, out_dir / "history.json", split)
        finally:
            store.close()
        n_boxes = sum(len(i.boxes) for i in records.images)
        click.echo(f"exported {len(records.images)} images, {n_boxes} boxes, "
                   f"{len(records.classes)} classes as {fmt} to {out_dir}")
