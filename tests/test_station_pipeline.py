"""The pipeline runner: stages in worker processes, each result stored through db as it
finishes, stages not built yet listed as not available, cancellation, failures and declines
that stop nothing else, and a finger submitted again that reuses what is stored."""
from __future__ import annotations

import shutil
import threading

import pytest
from sqlalchemy import func, select

from db.engine import connect
from db.models import Artifact, PipelineRun, Result
from station.pipeline import STAGE_ORDER, PipelineRunner, StageState, stage_infos, \
    unprocessed_fingers
from station.results import session_results

from test_drivers_contract import FIXTURE


@pytest.fixture
def session(tmp_path):
    folder = tmp_path / "session"
    shutil.copytree(FIXTURE, folder)
    return folder


@pytest.fixture
def database(tmp_path):
    db = connect(f"sqlite:///{tmp_path / 'db.sqlite3'}", data_dir=tmp_path / "data")
    yield db
    db.close()


def test_stage_list_marks_missing_stages_not_available():
    infos = {s.key: s for s in stage_infos()}
    assert [k for k, _t, _i in STAGE_ORDER] == list(infos)
    assert infos["unwrap"].available and infos["extract"].available
    for key, issue in (("fusion", 12), ("pose", 13), ("contact_registration", 14),
                       ("contactless_registration", 15)):
        if not infos[key].available:
            assert infos[key].note == f"not available (issue {issue})"


def test_the_fixture_finger_is_processed_and_every_result_stored(session, database):
    events = []
    assert unprocessed_fingers(database, session) == (2,)    # not in the database yet
    with PipelineRunner(database, workers=1) as runner:
        runner.subscribe(events.append)
        job = runner.submit(session, 2)
        assert runner.wait(job, 300)
        state = runner.job_state(job)
        assert unprocessed_fingers(database, session) == ()
        again = runner.submit(session, 2)          # nothing changed: nothing is run again
        assert runner.wait(again, 120)
        second = runner.job_state(again)
    assert {state.state("unwrap"), state.state("pose"), state.state("extract")} == {StageState.DONE}
    unavailable = [s.key for s in stage_infos() if not s.available]
    assert all(state.state(k) == StageState.UNAVAILABLE for k in unavailable)
    assert {second.state("unwrap"), second.state("pose"), second.state("extract")} == {StageState.STORED}
    # events: each stage went running -> storing -> done, with progress in between
    unwrap = [e.state for e in events if e.stage == "unwrap" and e.session_id]
    assert unwrap[:1] == [StageState.RUNNING] and unwrap.count(StageState.DONE) == 1
    assert any(e.state == StageState.RUNNING and e.message.startswith("minutiae of")
               for e in events if e.stage == "extract")
    contactless = "contactless_registration" not in unavailable
    with database.read_session() as s:
        runs = s.execute(select(PipelineRun.stage, PipelineRun.status)).all()
        # every stage that exists ran once; the other stages' own tests check what they store
        names = {"fusion": "fusion", "pose": "pose", "contact_registration": "contact-registration",
                 "contactless_registration": "contactless-registration"}
        ran = sorted(names[k] for k in names if k not in unavailable)
        assert sorted(runs) == sorted([("extract", "ok"), ("unwrap-generic", "ok")]
                                      + [(name, "ok") for name in ran])
        # the contactless stage (when built): one result per photo, each linked to its photo;
        # every registered photo gives a bridged image (and its maps), which gets a template
        photo_rows = s.execute(select(Result.capture_id, Result.reason).where(
            Result.stage == "contactless-registration")).all()
        assert len(photo_rows) == (3 if contactless else 0)
        assert all(cid is not None for cid, _ in photo_rows)
        bridged = sum(reason is None for _, reason in photo_rows)
        assert bridged == (3 if contactless else 0)    # default phantom photos register
        # what unwrap and extract stored: both unwrapped scans with their maps, and a template
        # of every image a stage gave (the 8 frames, 2 unwrapped scans, and later stages' images)
        kinds = dict(s.execute(select(PipelineRun.stage, func.count()).select_from(Artifact).join(
            PipelineRun, Artifact.pipeline_run_id == PipelineRun.id).where(
            PipelineRun.stage == "unwrap-generic").group_by(PipelineRun.stage)).all())
        assert kinds == {"unwrap-generic": 4}
        templates = s.scalar(select(func.count()).where(Artifact.kind == "template"))
        # every image a stage stored got a template (unwrapped scans, pose-aware images of the
        # registered contact frames, bridged photos: what each stage offers through images()),
        # so the export writes stored templates only
        offered = set(s.scalars(select(Artifact.id).where(Artifact.kind == "image")))
        pose_aware = s.scalar(select(func.count()).where(
            Result.stage == "contact-registration", Result.reason.is_(None)))
        sources = set(s.scalars(select(Artifact.source_artifact_id).where(
            Artifact.kind == "template", Artifact.source_artifact_id.is_not(None))))
        assert len(offered) == 2 + pose_aware + bridged and offered == sources
        images = len(sources)
        assert templates == 8 + images
        linked = s.scalar(select(func.count()).where(Artifact.kind == "template",
                                                      Artifact.source_capture_id.is_not(None)))
        from_images = s.scalar(select(func.count()).where(
            Artifact.kind == "template", Artifact.source_artifact_id.is_not(None)))
        assert (linked, from_images) == (8, images)
    results = session_results(database, "phantom-7-index")
    assert [r.position for r in results] == [2]
    unwrap_rows = results[0].stage("unwrap-generic").rows
    assert sorted(r["figures"]["step"] for r in unwrap_rows) == ["scan-left", "scan-right"]
    assert results[0].stage("extract").value("templates") == 8 + images


def test_cancel_failure_and_decline_stop_nothing_else(session, database):
    order = (("fake_stages.slow", "slow", None), ("fake_stages.needs_slow", "needs", None),
             ("fake_stages.fails", "fails", None), ("fake_stages.declines", "declines", None),
             ("fake_stages.counts", "counts", None), ("fake_stages.missing", "missing", 99))
    running = threading.Event()
    with PipelineRunner(database, workers=1, stages=order) as runner:
        runner.subscribe(lambda e: e.stage == "fake_stages.slow"
                         and e.state == StageState.RUNNING and e.progress > 0 and running.set())
        job = runner.submit(session, 2)
        assert running.wait(120)
        runner.cancel(job, "fake_stages.slow")
        assert runner.wait(job, 120)
        state = runner.job_state(job)
    assert state.state("fake_stages.slow") == StageState.CANCELLED
    assert state.state("fake_stages.needs_slow") == StageState.SKIPPED
    assert state.state("fake_stages.fails") == StageState.FAILED
    assert state.state("fake_stages.declines") == StageState.DECLINED
    assert state.state("fake_stages.counts") == StageState.DONE
    assert state.state("fake_stages.missing") == StageState.UNAVAILABLE
    with database.read_session() as s:
        runs = dict(s.execute(select(PipelineRun.stage, PipelineRun.status)).all())
        assert runs == {"fake-fails": "failed", "fake-declines": "ok", "fake-counts": "ok"}
        reason = s.scalar(select(Result.reason).where(Result.stage == "fake-declines"))
        assert reason == "not registered: only 2 scans"
        counts = s.scalar(select(Result.figures).where(Result.stage == "fake-counts"))
    # the cancelled stage (and the one it skipped) leave the finger unprocessed; a failed, a
    # declined and an unavailable stage do not
    assert unprocessed_fingers(database, session, stages=order) == (2,)
    assert unprocessed_fingers(database, session, stages=order[2:]) == ()
    assert counts == {"scans": ["scan-left", "scan-right"],
                      "photos": ["photo-frontal", "photo-left", "photo-right"],
                      "frames": [0, 1, 3, 4, 5, 6, 8, 9], "skipped": {}}
