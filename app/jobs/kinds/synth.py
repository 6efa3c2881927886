"""Job kind `synthesize`: write a simulated, labelled RGB-D dataset into the job's store.

params: images (int, default 60), seed (int, default 0), occlusion_mix ([low, med, high]),
split_fractions ([train, val, test]). Every frame is its own transaction, so a cancelled or
crashed job leaves whole frames only; a retry with the same seed re-creates the same frames,
and images whose bytes are already stored are left alone (the store is content-addressed).
"""

from __future__ import annotations

from app.jobs.context import JobContext, JobFailed
from app.jobs.registry import job_kind
from app.jobs.schema import Field, JobParamError, Schema


def _check_weights(p: dict) -> None:
    for key in ("occlusion_mix", "split_fractions"):
        if key in p and sum(p[key]) <= 0:
            raise JobParamError(f"synthesize: field '{key}' needs a weight above 0, got {p[key]}")


SYNTHESIZE = Schema("synthesize", (
    Field("images", "int", 60, min=1, max=100_000, step=1, form=True, help="frames to render"),
    Field("seed", "int", 0, min=0, max=2**31 - 1, step=1, form=True,
          help="same seed, same frames"),
    Field("occlusion_mix", "list", item="float", min=0, length=(3, 3),
          help="weights of low / medium / high occlusion"),
    Field("split_fractions", "list", item="float", min=0, length=(3, 3),
          help="weights of train / val / test"),
), check=_check_weights, max_minutes=12 * 60.0)


@job_kind("synthesize", schema=SYNTHESIZE)
def synthesize(ctx: JobContext, params: dict) -> dict:
    from maps.sim.dataset import DatasetOptions, generate_dataset

    n = params.get("images", 60)
    seed = params.get("seed", 0)
    kw = {k: tuple(params[k]) for k in ("occlusion_mix", "split_fractions") if k in params}
    try:
        opts = DatasetOptions(**kw)
    except ValueError as e:  # e.g. weights that sum to 0
        raise JobFailed(f"synthesize: {e}") from e
    ctx.log(f"synthesizing {n} frames, seed {seed}")
    result = generate_dataset(ctx.store, n, seed, progress=ctx.progress, options=opts)
    ctx.log(f"wrote {result['boxes']} boxes in {result['seconds']} s")
    return result
