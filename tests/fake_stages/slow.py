"""A slow stage that reports progress (so that it can be cancelled while it runs)."""
import time

NAME = "fake-slow"
REQUIRES = ()


def compute(inputs, upstream, progress):
    for k in range(200):
        progress(k / 200, f"step {k}")
        time.sleep(0.05)
    return len(inputs.frames)


def store(ctx, result):
    from db.importer import record_result
    record_result(ctx.database, ctx.finger_id, ctx.stage, session_id=ctx.session_id,
                  pipeline_run_id=ctx.run_id, figures={"frames": result})
