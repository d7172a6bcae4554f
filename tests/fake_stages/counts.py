"""A quick stage that stores what it was given (captures by step)."""
NAME = "fake-counts"
REQUIRES = ()


def compute(inputs, upstream, progress):
    progress(0.5, "counting")
    return {"scans": sorted(inputs.scans), "photos": sorted(inputs.photos),
            "frames": [r.frame_index for r in inputs.frames], "skipped": dict(inputs.skipped)}


def store(ctx, result):
    from db.importer import record_result
    record_result(ctx.database, ctx.finger_id, ctx.stage, session_id=ctx.session_id,
                  pipeline_run_id=ctx.run_id,
                  capture_id=ctx.capture_id(ctx_first(ctx)), figures=result)


def ctx_first(ctx):
    return sorted(ctx.captures)[0]
