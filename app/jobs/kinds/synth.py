"""Job kind `synthesize`: write a simulated, labelled RGB-D dataset into the job's store.

params: images (int, default 60), seed (int, default 0), occlusion_mix ([low, med, high]),
split_fractions ([train, val, test]). Every frame is its own transaction, so a cancelled or
crashed job leaves whole frames only; a retry with the same seed re-creates the same frames,
and images whose bytes are already stored are left alone (the store is content-addressed).
"""

from __future__ import annotations

from app.jobs.context import JobContext, JobFailed
from app.jobs.registry import job_kind


@job_kind("synthesize")
def synthesize(ctx: JobContext, params: dict) -> dict:
    from maps.sim.dataset import DatasetOptions, generate_dataset

    try:
        n = int(params.get("images", 60))
        seed = int(params.get("seed", 0))
        kw = {}
        for key in ("occlusion_mix", "split_fractions"):
            if params.get(key) is not None:
                kw[key] = tuple(float(x) for x in params[key])
        opts = DatasetOptions(**kw)
    except (TypeError, ValueError) as e:
        raise JobFailed(f"bad synthesize params {params!r}: {e}") from e
    if n < 1:
        raise JobFailed(f"param 'images' must be >= 1, got {n}")
    ctx.log(f"synthesizing {n} frames, seed {seed}")
    result = generate_dataset(ctx.store, n, seed, progress=ctx.progress, options=opts)
    ctx.log(f"wrote {result['boxes']} boxes in {result['seconds']} s")
    return result
