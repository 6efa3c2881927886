"""`hazardnav serve` and `hazardnav demo`: the operator UI in a browser.

The UI binds 127.0.0.1 unless --host says otherwise, and lets in only browsers that present
the server's access token (the printed link carries it; app/ui/gateway.py checks it).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import click

from app.cli.camera import camera_mount_options, mount_from_options
from app.cli.context import CliContext, pass_ctx
from app.cli.shared import ui_address
from inference.environment import child_env


class WorkerProcess:
    """`hazardnav worker` as a child process, stopped (SIGTERM, then SIGKILL) on exit."""

    def __init__(self, db_path: Path, extra: list[str] | None = None) -> None:
        cmd = [sys.executable, "-m", "app.cli.main", "--db", str(db_path), "worker", *(extra or [])]
        self.proc = subprocess.Popen(cmd, env=child_env())

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5.0)


def run_ui(db_path: Path, host: str, port: int, with_worker: bool, live: bool = True,
           bag: Path | None = None, map_yaml: Path | None = None,
           rosbridge: str | None = None, mount: Any = None, intrinsics: str | None = None,
           token: str | None = None, no_token: bool = False,
           allow_write: tuple[Path, ...] = ()) -> None:
    """Serve until Ctrl+C; restart the worker if it dies. The Live map's source is the
    simulated robot, a bag replay (`bag`) or a live robot over rosbridge (`rosbridge`);
    `mount` (inference.camera.CameraMount) is the real camera's, the default mount if None;
    `intrinsics` (a file, any form inference.intrinsics_io.load_intrinsics reads) replaces the
    source's CameraInfo."""
    from app.ui.server import HazardnavUI, UiOptions

    ui = HazardnavUI(db_path, UiOptions(host=host, port=port, live=live,
                                        bag=str(bag) if bag else None,
                                        map_yaml=str(map_yaml) if map_yaml else None,
                                        rosbridge=rosbridge, mount=mount, intrinsics=intrinsics,
                                        token=token, no_token=no_token,
                                        allow_write=tuple(str(p) for p in allow_write)))
    worker = WorkerProcess(db_path) if with_worker else None
    if no_token:
        click.echo("warning: --no-token: any program or web page on this machine can drive "
                   "the UI", err=True)
    elif host not in ("127.0.0.1", "localhost", "::1"):
        click.echo(f"warning: listening on {host}: the token is all that keeps others out, and "
                   "it travels unencrypted (use an SSH tunnel on networks you do not trust)",
                   err=True)
    click.echo(f"hazardnav UI: {ui.url}  (Ctrl+C to stop)")

    def _terminate(_sig, _frame) -> None:  # SIGTERM stops as cleanly as Ctrl+C
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    try:
        while True:
            time.sleep(1.0)
            if worker is not None and not worker.alive():
                click.echo("worker exited; restarting it", err=True)
                worker = WorkerProcess(db_path)
    except KeyboardInterrupt:
        pass
    finally:
        if worker is not None:
            worker.stop()
        ui.stop()


def register(cli: click.Group) -> None:
    @cli.command("serve")
    @ui_address
    @click.option("--with-worker", is_flag=True, help="Also run a job worker subprocess.")
    @click.option("--no-live", is_flag=True, help="Do not run a live source on the Live map.")
    @click.option("--bag", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                  default=None, help="Replay this ROS bag on the Live map (instead of the sim).")
    @click.option("--map", "map_yaml", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                  default=None, help="map_server YAML drawn under a bag replay.")
    @camera_mount_options
    @pass_ctx
    def serve(ctx: CliContext, host: str, port: int, token: str | None, no_token: bool,
              allow_write: tuple[Path, ...], with_worker: bool, no_live: bool, bag: Path | None, map_yaml: Path | None,
              camera_height, camera_pitch, camera_forward) -> None:
        """Open the operator UI (Annotate, Review, Jobs, Live map) in a browser."""
        run_ui(ctx.db_path, host, port, with_worker, live=not no_live, bag=bag, map_yaml=map_yaml,
               mount=mount_from_options(camera_height, camera_pitch, camera_forward),
               token=token, no_token=no_token, allow_write=allow_write)

    @cli.command("demo")
    @ui_address
    @click.option("--rebuild", is_flag=True, help="Build the demo store again from scratch.")
    @click.option("--images", default=60, show_default=True, type=click.IntRange(min=4),
                  help="Synthetic frames in a new demo store.")
    @click.option("--build-only", is_flag=True, help="Build the demo store, then exit.")
    @pass_ctx
    def demo(ctx: CliContext, host: str, port: int, token: str | None, no_token: bool,
             allow_write: tuple[Path, ...], rebuild: bool, images: int, build_only: bool) -> None:
        """Build the demo store if missing (synthetic RGB-D dataset, world map, a queued
        fine-tune job), then serve it with a worker and print the URL."""
        from app.ui.demo import build_demo, demo_ready

        if rebuild or not demo_ready(ctx.db_path):
            build_demo(ctx.db_path, n_images=images, rebuild=rebuild, echo=click.echo)
        else:
            click.echo(f"using the demo store at {ctx.db_path} (--rebuild to start over)")
        if build_only:
            return
        run_ui(ctx.db_path, host, port, with_worker=True, live=True, token=token,
               no_token=no_token, allow_write=allow_write)
