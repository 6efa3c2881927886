"""`hazardnav synth dataset|world|preview|run`: the simulated building and its RGB-D camera.

Thin: each command parses options, calls one function in maps.sim, prints a summary.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from app.cli.context import CliContext, pass_ctx


def _weights(text: str | None, what: str) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        parts = tuple(float(p) for p in text.split(","))
    except ValueError as e:
        raise click.BadParameter(f"{what} must be three comma-separated numbers, got {text!r}") \
            from e
    if len(parts) != 3 or min(parts) < 0 or sum(parts) <= 0:
        raise click.BadParameter(f"{what} must be three non-negative weights, got {text!r}")
    return parts  # type: ignore[return-value]


def register(cli: click.Group) -> None:
    @cli.group("synth")
    def synth() -> None:
        """Simulated indoor world: labelled RGB-D datasets, maps, previews, robot runs."""

    @synth.command("dataset")
    @click.option("--images", "n_images", type=click.IntRange(min=1), default=500,
                  show_default=True, help="How many frames to write.")
    @click.option("--seed", type=int, default=0, show_default=True, help="Dataset seed.")
    @click.option("--occlusion-mix", default=None, metavar="LOW,MEDIUM,HIGH",
                  help="Weights of the wanted occlusion levels (default equal).")
    @click.option("--split-fractions", default=None, metavar="TRAIN,VAL,TEST",
                  help="Split weights (default 0.8,0.1,0.1).")
    @pass_ctx
    def dataset(ctx: CliContext, n_images: int, seed: int, occlusion_mix: str | None,
                split_fractions: str | None) -> None:
        """Write N labelled frames (RGB, depth, boxes with occlusion, stixels) into the store."""
        from tqdm import tqdm

        from maps.sim.dataset import DatasetOptions, generate_dataset

        kw = {}
        if (m := _weights(occlusion_mix, "--occlusion-mix")) is not None:
            kw["occlusion_mix"] = m
        if (s := _weights(split_fractions, "--split-fractions")) is not None:
            kw["split_fractions"] = s
        store = ctx.open_store()
        try:
            with tqdm(total=n_images, unit="frame", desc="synth") as bar:
                def progress(fraction: float, message: str = "") -> None:
                    bar.update(round(fraction * n_images) - bar.n)

                result = generate_dataset(store, n_images, seed, progress=progress,
                                          options=DatasetOptions(**kw))
        finally:
            store.close()
        result.pop("per_class_level", None)
        click.echo(json.dumps(result))

    @synth.command("world")
    @click.option("--seed", type=int, default=0, show_default=True, help="World seed.")
    @click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
                  default=None, help="Folder for map.yaml, map.pgm, hazards.json.")
    @click.option("--export", "export_path", type=click.Path(dir_okay=False, path_type=Path),
                  default=None, metavar="FILE.glb",
                  help="Also write the world's 3D meshes (walls, stairs, furniture, glass) as "
                       "binary glTF.")
    def world(seed: int, out_dir: Path | None, export_path: Path | None) -> None:
        """Write the ground-truth map (ROS map_server PGM + YAML), the hazard list and/or the
        world's meshes (.glb)."""
        if out_dir is None and export_path is None:
            raise click.UsageError("give --out FOLDER, --export FILE.glb or both")
        from maps.sim.meshes import check_export_path, export_world
        from maps.sim.world import build_world

        if export_path is not None:
            try:
                check_export_path(export_path)  # before building the world
            except ValueError as e:
                raise click.BadParameter(str(e), param_hint="--export") from e
        w = build_world(seed)
        written = list(w.write(out_dir).values()) if out_dir is not None else []
        if export_path is not None:
            written.append(export_world(w, export_path))
        click.echo(" ".join(str(p) for p in written))

    @synth.command("preview")
    @click.option("--seed", type=int, default=0, show_default=True, help="World seed.")
    @click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
                  required=True, help="PNG to write.")
    @click.option("--frames", type=click.IntRange(min=1, max=64), default=16, show_default=True,
                  help="Tiles on the sheet (1-64).")
    @click.option("--depth", is_flag=True, help="Show each frame's depth beside it.")
    def preview(seed: int, out_path: Path, frames: int, depth: bool) -> None:
        """Contact sheet of sample frames with boxes and stixels, every class."""
        from maps.sim.preview import write_contact_sheet

        click.echo(str(write_contact_sheet(seed, out_path, frames, with_depth=depth)))

    @synth.command("run")
    @click.option("--seed", type=int, default=0, show_default=True,
                  help="World and route seed.")
    @click.option("--frames", type=click.IntRange(min=1), default=50, show_default=True,
                  help="Frames to render.")
    @click.option("--fps", type=float, default=10.0, show_default=True,
                  help="Camera frames per second of simulated time.")
    @click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
                  default=None, help="Write frames as PNG (rgb, depth) plus frames.jsonl.")
    def run(seed: int, frames: int, fps: float, out_dir: Path | None) -> None:
        """Drive the robot along a scripted route and report (or write) its frames."""
        from maps.sim.run import RobotRun, scripted_route
        from maps.sim.world import build_world

        w = build_world(seed)
        rr = RobotRun(w, scripted_route(w, seed), fps=fps, max_frames=frames)
        n = rr.write(out_dir) if out_dir else sum(1 for _ in rr)
        click.echo(json.dumps({"frames": n, "fps": fps, "out": str(out_dir) if out_dir else None}))
