"""`hazardnav bag ...`: look into ROS bags and bring their camera frames into the store."""

from __future__ import annotations

import json
from pathlib import Path

import click

from app.cli.camera import camera_mount_options, mount_from_options
from app.cli.context import CliContext, pass_ctx
from app.cli.progress import bar as progress_bar
from app.cli.shared import ui_address


def _topic_options(f):
    for name in ("color", "depth", "camera-info", "odometry"):
        f = click.option(f"--{name}-topic", f"{name.replace('-', '_')}_topic", default=None,
                         help=f"Override the auto-detected {name.replace('-', ' ')} topic.")(f)
    return f


def _check_intrinsics(path: Path | None) -> None:
    """Read an --intrinsics file once before the UI starts, so a bad one is a one-line error
    here, not a Live map that will not start (its size may come from the frames later)."""
    if path is None:
        return
    from labeling.errors import ImportFormatError
    from labeling.formats.intrinsics import read_intrinsics_file

    try:
        read_intrinsics_file(path)
    except ImportFormatError as e:
        from inference.intrinsics_io import IntrinsicsError

        raise IntrinsicsError(str(e)) from None


def register(cli: click.Group) -> None:
    @cli.group("bag")
    def bag() -> None:
        """ROS 1 .bag files and ROS 2 bag folders (.db3 / .mcap), read without ROS."""

    @bag.command("info")
    @click.argument("path", type=click.Path(path_type=str))
    @click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
    def info(path: str, as_json: bool) -> None:
        """List a bag's topics, types, counts and duration, and the detected topic roles."""
        from app.ros.bagfile import bag_info, open_bag
        from app.ros.frames import detect_topics

        data = bag_info(path)
        with open_bag(path) as reader:
            tm = detect_topics(list(reader.connections), require_color=False)
        data["roles"] = tm.roles()
        data["notes"] = list(tm.notes)
        if tm.color is None:
            data["notes"].append("no colour image topic: `bag import` and `bag replay` need one; "
                                 "odometry, tf and map topics are listed for reference")
        if as_json:
            click.echo(json.dumps(data, indent=2))
            return
        click.echo(f"{data['path']}: {data['messages']} messages, {data['duration_s']:.2f} s")
        w = max([len(t["topic"]) for t in data["topics"]] + [5])
        click.echo(f"{'topic':<{w}}  {'type':<36} count")
        for t in data["topics"]:
            click.echo(f"{t['topic']:<{w}}  {t['type']:<36} {t['count']}")
        click.echo("roles: " + (", ".join(f"{k}={v}" for k, v in data["roles"].items() if v) or "none"))
        for note in data["notes"]:
            click.echo(f"note: {note}")

    @bag.command("import")
    @click.argument("path", type=click.Path(path_type=str))
    @click.option("--every", type=int, default=1, show_default=True, help="Keep every Nth colour frame.")
    @click.option("--hz", type=float, default=None, help="Keep at most F frames per second.")
    @click.option("--start", type=float, default=None, help="Seconds from the bag's start.")
    @click.option("--end", type=float, default=None, help="Seconds from the bag's start.")
    @click.option("--split", default="train", show_default=True,
                  help="Store split the imported frames go into (train, val or test).")
    @click.option("--skip-bad", is_flag=True,
                  help="Skip a broken frame (empty, 0x0, over the pixel limit, truncated) with a "
                       "warning naming it, instead of stopping with an error.")
    @click.option("--intrinsics", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
                  help="Use these intrinsics instead of the bag's CameraInfo (JSON fx/fy/cx/cy, K or "
                       "intrinsic_matrix, CameraInfo YAML, or a 3x3 matrix as text).")
    @_topic_options
    @camera_mount_options
    @pass_ctx
    def import_(ctx: CliContext, path: str, every: int, hz: float | None, start: float | None,
                end: float | None, split: str, skip_bad: bool, intrinsics: Path | None, color_topic,
                depth_topic, camera_info_topic, odometry_topic, camera_height, camera_pitch,
                camera_forward) -> None:
        """Import a bag's camera frames (RGB, depth, intrinsics, pose) for annotation.

        Every frame is checked (pixel limit, full decode); a broken one stops the import with
        one line naming the topic, message index and time, and nothing is stored, unless
        --skip-bad. PATH is a ROS 1 .bag, a ROS 2 bag folder, or a bare .mcap / .db3 file."""
        from app.ros.bag_import import import_bag
        from app.ros.frames import FrameOptions, TopicMap

        topics = TopicMap(color=color_topic, depth=depth_topic, camera_info=camera_info_topic,
                          odometry=odometry_topic)
        options = FrameOptions(every=every, hz=hz, start=start, end=end, skip_bad=skip_bad)
        options.check()  # before the store is opened (or created)
        mount = mount_from_options(camera_height, camera_pitch, camera_forward)
        store = ctx.open_store()
        bar = progress_bar(desc="bag frames", unit="frame")

        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        try:
            counts = import_bag(store, path, topics=topics, split=split, progress=progress,
                                options=options, mount=mount, intrinsics=intrinsics)
        finally:
            bar.close()
            store.close()
        for note in counts.get("topic_notes", []):
            click.echo(f"topics: {note}")
        for line in counts["warnings"][:10]:
            click.echo(f"warning: {line}", err=True)
        if len(counts["warnings"]) > 10:
            click.echo(f"warning: ... and {len(counts['warnings']) - 10} more like these", err=True)
        click.echo(f"imported {counts['frames']} frames ({counts['new']} new; "
                   f"{counts['with_depth']} with depth, {counts['with_intrinsics']} with "
                   f"intrinsics, {counts['with_pose']} with pose"
                   + (f"; {counts['skipped']} broken frames skipped" if counts["skipped"] else "") + ")")
        if counts.get("mount"):
            click.echo(f"camera mount: {counts['mount']}")

    @bag.command("export-results")
    @click.argument("run_id", type=int)
    @click.argument("out", type=click.Path(path_type=str))
    @pass_ctx
    def export_results_cmd(ctx: CliContext, run_id: int, out: str) -> None:
        """Write run RUN_ID's detections, hazards and zones as an MCAP bag folder OUT."""
        from app.ros.results_export import export_results

        store = ctx.open_store(create=False)
        try:
            counts = export_results(store, run_id, out)
        finally:
            store.close()
        click.echo(f"wrote {counts['path']}: {counts['images']} images, "
                   f"{counts['detections']} detections, {counts['markers']} markers")

    @bag.command("replay")
    @click.argument("path", type=click.Path(exists=True, path_type=Path))
    @click.option("--map", "map_yaml", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                  default=None, help="map_server YAML drawn under the replay.")
    @click.option("--intrinsics", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
                  help="Use these intrinsics instead of the bag's CameraInfo (any form `import rgbd` takes).")
    @ui_address
    @camera_mount_options
    @pass_ctx
    def replay(ctx: CliContext, path: Path, map_yaml: Path | None, intrinsics: Path | None,
               host: str, port: int, token: str | None, no_token: bool,
               allow_write: tuple[Path, ...], camera_height, camera_pitch, camera_forward) -> None:
        """Play BAG on the Live map through the perception pipeline (speed slider, pause).
        Frames are shown at recorded speed; when the pipeline falls behind, frames are
        dropped, not queued, and the achieved updates/s is shown."""
        from app.cli.serve import run_ui

        _check_intrinsics(intrinsics)
        run_ui(ctx.db_path, host, port, with_worker=False, bag=path, map_yaml=map_yaml,
               mount=mount_from_options(camera_height, camera_pitch, camera_forward),
               token=token, no_token=no_token, allow_write=allow_write,
               intrinsics=str(intrinsics) if intrinsics else None)

    @cli.command("live")
    @click.option("--rosbridge", required=True, help="rosbridge server, e.g. ws://robot:9090.")
    @click.option("--map", "map_yaml", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                  default=None, help="map_server YAML of the robot's map.")
    @click.option("--intrinsics", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
                  help="Use these intrinsics instead of the robot's CameraInfo (any form `import rgbd` takes).")
    @ui_address
    @camera_mount_options
    @pass_ctx
    def live(ctx: CliContext, rosbridge: str, map_yaml: Path | None, intrinsics: Path | None,
             host: str, port: int, token: str | None, no_token: bool,
             allow_write: tuple[Path, ...], camera_height, camera_pitch, camera_forward) -> None:
        """Drive the Live map from a robot over rosbridge; publish hazards and zone back."""
        from app.cli.serve import run_ui
        from app.ros.live import parse_url

        parse_url(rosbridge)  # a bad URL fails here, before the UI starts
        mount = mount_from_options(camera_height, camera_pitch, camera_forward)
        _check_intrinsics(intrinsics)
        run_ui(ctx.db_path, host, port, with_worker=False, rosbridge=rosbridge, map_yaml=map_yaml,
               mount=mount, token=token, no_token=no_token, allow_write=allow_write,
               intrinsics=str(intrinsics) if intrinsics else None)
