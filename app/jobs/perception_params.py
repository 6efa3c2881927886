"""Parameter schemas of the perception job kinds (`distance`, `stixels`, `stixel_finetune`,
app/jobs/kinds/perception.py), beside that module to keep it readable.

The distance settings are read from `inference.distance.DistanceSettings` itself (a setting
added there is settable from a job at once; its own checks give the ranges, run at submit). The
stixel choices are written out as inference/stixels defines them, so a worker can check a job
without importing torch; tests/test_jobs_schema.py keeps them equal.
"""

from __future__ import annotations

from app.jobs.schema import Field, JobParamError, Schema, fields_from_dataclass
from inference.distance import DistanceSettings
from labeling.records import SPLITS

_MOUNT = Field("mount", "dict", fields=(
    Field("height", "float", min=0, min_open=True, help="camera height above the floor, m"),
    Field("pitch", "float", min=-1.6, max=1.6, help="downward pitch, radians"),
    Field("forward", "float", help="camera ahead of the base origin, m"),
), help="camera mount {height, pitch, forward} for images that record none")


def _check_distance(p: dict) -> None:
    lo, hi = p.get("min_depth_m", 0.2), p.get("max_depth_m", 10.0)
    if lo >= hi:
        raise JobParamError(f"distance: field 'min_depth_m' must be below max_depth_m "
                            f"({hi:g}), got {lo:g}")
    from app.jobs.kinds.perception import distance_settings_from

    distance_settings_from(p)  # DistanceSettings checks its own ranges (JobFailed names them)


DISTANCE = Schema("distance", (
    Field("run_id", "int", min=1, required=True, step=1, form=True,
          help="the detect run whose detections get distances"),
    _MOUNT,
    Field("min_depth_m", "float", 0.2, min=0, max=100, step=0.05,
          help="depth readings nearer than this are no return"),
    Field("max_depth_m", "float", 10.0, min=0, min_open=True, max=100, step=0.5,
          help="depth readings farther than this are no return"),
    Field("red_m", "float", 0.5, min=0, max=100, step=0.05, help="red zone edge, m"),
    Field("yellow_m", "float", 1.0, min=0, max=100, step=0.05, help="yellow zone edge, m"),
    Field("footprint_radius_m", "float", 0.3, min=0, max=10, step=0.05,
          help="robot footprint radius, m"),
    Field("layer_scorer", "bool", True, help="false: the estimator's rules alone"),
    *fields_from_dataclass(DistanceSettings, skip=("zones",),
                           help="a DistanceSettings field (inference/distance/settings.py)"),
), check=_check_distance, max_minutes=6 * 60.0)

STIXELS = Schema("stixels", (
    Field("model_id", "int", min=1, step=1, form=True,
          help="stixels model (0 on the form: the active one)"),
    Field("split", "choice", "val", choices=SPLITS, form=True, help="images of this split"),
    Field("image_ids", "list", item="int", min=1, help="these images instead of a split"),
    Field("threshold", "float", min=0, max=1, step=0.01,
          help="obstacle probability threshold (default: the model's)"),
    Field("batch_frames", "int", 8, min=1, max=4096, step=1, help="frames per forward pass"),
), max_minutes=6 * 60.0)

# choices as inference/stixels defines them (READOUTS, FRAME_ENCODERS, DEPTH_INPUTS,
# SELECTIONS); written out so the worker need not import torch to check a job, and a test
# keeps them equal
STIXEL_FINETUNE = Schema("stixel_finetune", (
    Field("iterations", "int", 3000, min=1, max=10_000_000, step=1, form=True,
          help="training iterations"),
    Field("depth_input", "choice", "none", choices=("none", "floor_ratio", "depth"), form=True,
          help="extra input channel from each image's depth"),
    Field("promote", "bool", True, form=True, help="activate it if it beats the active model"),
    Field("source", "str", "human", help="label source to train on"),
    Field("train_split", "choice", "train", choices=SPLITS),
    Field("val_split", "choice", "val", choices=SPLITS),
    Field("parent_id", "int", min=1, help="fine-tune this stixels model (else a fresh net)"),
    Field("name", "str", help="model name"),
    Field("keep_checkpoints", "bool", False,
          help="keep every intermediate checkpoint when done (default: best.pt and last.pt)"),
    Field("h_min", "int", min=0, help="floor band top row (full resolution)"),
    Field("h_max", "int", min=1, help="floor band bottom row (full resolution)"),
    Field("stripe_width", "int", min=2, help="px per stripe (even)"),
    Field("n_bins", "int", min=2, help="output row bins"),
    Field("threshold", "float", min=0, max=1, step=0.01, help="obstacle probability threshold"),
    Field("readout", "choice", choices=("bin", "pl")),
    Field("dropout", "float", min=0, max=1, step=0.05),
    Field("image_width", "int", min=1),
    Field("image_height", "int", min=1),
    Field("context_cols", "int", min=0, help="columns seen on each side of a stripe (even)"),
    Field("frame_context", "int", min=0, help="width of the frame context vector (0: off)"),
    Field("frame_encoder", "choice", choices=("stripes", "band")),
    Field("conv", "list", item=Field("conv", "list", item="int", min=1, length=(2, 2)),
          length=(2, 2), help="[[filters, kernel], [filters, kernel]]"),
    Field("fc", "list", item="int", min=1, length=(2, 2), help="widths of the two FC layers"),
    Field("batch_size", "int", 64, min=1, max=65536, step=1),
    Field("lr", "float", 1e-3, min=0, min_open=True, max=10, step=0.0001,
          help="Adam learning rate"),
    Field("weight_decay", "float", 1e-4, min=0, max=1),
    Field("eval_every", "int", 500, min=1, help="iterations between validations"),
    Field("checkpoint_every", "int", 250, min=1, help="iterations between checkpoints"),
    Field("seed", "int", 0, min=0, max=2**31 - 1),
    Field("threads", "int", 0, min=0, max=1024, help="torch threads (0: torch's default)"),
    Field("free_weight", "float", 0.0, min=0),
    Field("free_fraction", "float", 0.25, min=0, max=1),
    Field("select", "choice", "mse_near_best", choices=("within", "mse_near_best"),
          help="how best.pt is chosen on val"),
    Field("select_margin", "float", 0.01, min=0, max=1),
    Field("mirror", "bool", False),
    Field("photometric", "float", 0.0, min=0, max=1),
    Field("bottom_weight", "float", 1.0, min=0, min_open=True,
          help="sampling weight of stripes blocked at the bottom row"),
    Field("mount_jitter", "list", item="float", min=0, length=(2, 2),
          help="[height m, pitch degrees] half-ranges drawn into the floor_ratio mount"),
    Field("tune_threshold", "bool", False, help="choose the free threshold on val"),
), max_minutes=24 * 60.0, background=True)
