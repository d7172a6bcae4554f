"""Initial schema: subject, session, session_file, finger, blob, pending_blob, capture, pipeline_run,
artifact, result (see docs/database.md for what each table holds).

Revision ID: 0001
Revises: 
Create Date: 2026-12-13
"""
from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0001'
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('blob',
    sa.Column('sha256', sa.String(length=64), nullable=False),
    sa.Column('size', sa.BigInteger(), nullable=False),
    sa.Column('media_type', sa.String(length=64), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('sha256', name=op.f('pk_blob'))
    )
    op.create_table('subject',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('pseudonym', sa.String(length=64), nullable=False),
    sa.Column('consent', sa.Boolean(), nullable=True),
    sa.Column('consent_scope', sa.String(length=255), nullable=True),
    sa.Column('consent_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_subject')),
    sa.UniqueConstraint('pseudonym', name=op.f('uq_subject_pseudonym'))
    )
    op.create_table('finger',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('subject_id', sa.Integer(), nullable=False),
    sa.Column('position', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=16), nullable=True),
    sa.ForeignKeyConstraint(['subject_id'], ['subject.id'], name=op.f('fk_finger_subject_id_subject'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_finger')),
    sa.UniqueConstraint('subject_id', 'position', name='uq_finger_subject_position')
    )
    op.create_table('session',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('uid', sa.String(length=64), nullable=False),
    sa.Column('subject_id', sa.Integer(), nullable=False),
    sa.Column('station', sa.String(length=128), nullable=False),
    sa.Column('operator', sa.String(length=128), nullable=True),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('source_sha256', sa.String(length=64), nullable=True),
    sa.Column('meta', sa.JSON(), nullable=False),
    sa.Column('imported_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['subject_id'], ['subject.id'], name=op.f('fk_session_subject_id_subject'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_session')),
    sa.UniqueConstraint('uid', name=op.f('uq_session_uid'))
    )
    with op.batch_alter_table('session', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_session_subject_id'), ['subject_id'], unique=False)

    op.create_table('capture',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('session_id', sa.Integer(), nullable=False),
    sa.Column('finger_id', sa.Integer(), nullable=False),
    sa.Column('modality', sa.String(length=32), nullable=False),
    sa.Column('step', sa.String(length=64), nullable=False),
    sa.Column('source_id', sa.String(length=64), nullable=False),
    sa.Column('frame_index', sa.Integer(), nullable=True),
    sa.Column('sample_index', sa.Integer(), nullable=True),
    sa.Column('superseded', sa.Boolean(), nullable=False),
    sa.Column('blob_sha256', sa.String(length=64), nullable=False),
    sa.Column('source_path', sa.String(length=512), nullable=False),
    sa.Column('size', sa.BigInteger(), nullable=False),
    sa.Column('media_type', sa.String(length=64), nullable=False),
    sa.Column('device_kind', sa.String(length=64), nullable=False),
    sa.Column('device_model', sa.String(length=128), nullable=False),
    sa.Column('device_serial', sa.String(length=128), nullable=False),
    sa.Column('device_firmware', sa.String(length=128), nullable=False),
    sa.Column('device_url', sa.String(length=512), nullable=False),
    sa.Column('quality', sa.JSON(), nullable=False),
    sa.Column('meta', sa.JSON(), nullable=False),
    sa.Column('captured_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('stored_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('retake_of_id', sa.Integer(), nullable=True),
    sa.ForeignKeyConstraint(['blob_sha256'], ['blob.sha256'], name=op.f('fk_capture_blob_sha256_blob'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['finger_id'], ['finger.id'], name=op.f('fk_capture_finger_id_finger'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['retake_of_id'], ['capture.id'], name=op.f('fk_capture_retake_of_id_capture'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['session_id'], ['session.id'], name=op.f('fk_capture_session_id_session'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_capture')),
    sa.UniqueConstraint('session_id', 'source_path', name='uq_capture_session_source_path')
    )
    with op.batch_alter_table('capture', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_capture_blob_sha256'), ['blob_sha256'], unique=False)
        batch_op.create_index('ix_capture_finger_modality', ['finger_id', 'modality'], unique=False)

    op.create_table('pending_blob',
    sa.Column('session_id', sa.Integer(), nullable=False),
    sa.Column('sha256', sa.String(length=64), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['session_id'], ['session.id'], name=op.f('fk_pending_blob_session_id_session'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('session_id', 'sha256', name=op.f('pk_pending_blob'))
    )
    op.create_table('pipeline_run',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('session_id', sa.Integer(), nullable=True),
    sa.Column('finger_id', sa.Integer(), nullable=True),
    sa.Column('stage', sa.String(length=64), nullable=False),
    sa.Column('code_version', sa.String(length=64), nullable=False),
    sa.Column('parameters', sa.JSON(), nullable=False),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('duration_s', sa.Float(), nullable=True),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('error_message', sa.Text(), nullable=True),
    sa.ForeignKeyConstraint(['finger_id'], ['finger.id'], name=op.f('fk_pipeline_run_finger_id_finger'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['session_id'], ['session.id'], name=op.f('fk_pipeline_run_session_id_session'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_pipeline_run'))
    )
    with op.batch_alter_table('pipeline_run', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_pipeline_run_session_id'), ['session_id'], unique=False)

    op.create_table('session_file',
    sa.Column('session_id', sa.Integer(), nullable=False),
    sa.Column('path', sa.String(length=512), nullable=False),
    sa.Column('role', sa.String(length=16), nullable=False),
    sa.Column('blob_sha256', sa.String(length=64), nullable=False),
    sa.ForeignKeyConstraint(['blob_sha256'], ['blob.sha256'], name=op.f('fk_session_file_blob_sha256_blob'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['session_id'], ['session.id'], name=op.f('fk_session_file_session_id_session'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('session_id', 'path', name=op.f('pk_session_file'))
    )
    with op.batch_alter_table('session_file', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_session_file_blob_sha256'), ['blob_sha256'], unique=False)

    op.create_table('artifact',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('finger_id', sa.Integer(), nullable=False),
    sa.Column('pipeline_run_id', sa.Integer(), nullable=True),
    sa.Column('source_capture_id', sa.Integer(), nullable=True),
    sa.Column('source_artifact_id', sa.Integer(), nullable=True),
    sa.Column('kind', sa.String(length=16), nullable=False),
    sa.Column('subtype', sa.String(length=32), nullable=False),
    sa.Column('name', sa.String(length=128), nullable=False),
    sa.Column('blob_sha256', sa.String(length=64), nullable=False),
    sa.Column('media_type', sa.String(length=64), nullable=False),
    sa.Column('ppi', sa.Float(), nullable=True),
    sa.Column('meta', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['blob_sha256'], ['blob.sha256'], name=op.f('fk_artifact_blob_sha256_blob'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['finger_id'], ['finger.id'], name=op.f('fk_artifact_finger_id_finger'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['pipeline_run_id'], ['pipeline_run.id'], name=op.f('fk_artifact_pipeline_run_id_pipeline_run'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['source_artifact_id'], ['artifact.id'], name=op.f('fk_artifact_source_artifact_id_artifact'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['source_capture_id'], ['capture.id'], name=op.f('fk_artifact_source_capture_id_capture'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_artifact'))
    )
    with op.batch_alter_table('artifact', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_artifact_blob_sha256'), ['blob_sha256'], unique=False)
        batch_op.create_index(batch_op.f('ix_artifact_finger_id'), ['finger_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_artifact_source_artifact_id'), ['source_artifact_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_artifact_source_capture_id'), ['source_capture_id'], unique=False)

    op.create_table('result',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('finger_id', sa.Integer(), nullable=False),
    sa.Column('session_id', sa.Integer(), nullable=True),
    sa.Column('pipeline_run_id', sa.Integer(), nullable=True),
    sa.Column('stage', sa.String(length=64), nullable=False),
    sa.Column('fusion_error_mm', sa.Float(), nullable=True),
    sa.Column('fusion_rms_mm', sa.Float(), nullable=True),
    sa.Column('roll_deg', sa.Float(), nullable=True),
    sa.Column('pitch_deg', sa.Float(), nullable=True),
    sa.Column('yaw_deg', sa.Float(), nullable=True),
    sa.Column('pose_confidence', sa.Float(), nullable=True),
    sa.Column('reprojection_error_px', sa.Float(), nullable=True),
    sa.Column('reprojection_error_periods', sa.Float(), nullable=True),
    sa.Column('score_generic', sa.Float(), nullable=True),
    sa.Column('score_pose_aware', sa.Float(), nullable=True),
    sa.Column('figures', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['finger_id'], ['finger.id'], name=op.f('fk_result_finger_id_finger'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['pipeline_run_id'], ['pipeline_run.id'], name=op.f('fk_result_pipeline_run_id_pipeline_run'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['session_id'], ['session.id'], name=op.f('fk_result_session_id_session'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_result'))
    )
    with op.batch_alter_table('result', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_result_finger_id'), ['finger_id'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('result', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_result_finger_id'))

    op.drop_table('result')
    with op.batch_alter_table('artifact', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_artifact_source_capture_id'))
        batch_op.drop_index(batch_op.f('ix_artifact_source_artifact_id'))
        batch_op.drop_index(batch_op.f('ix_artifact_finger_id'))
        batch_op.drop_index(batch_op.f('ix_artifact_blob_sha256'))

    op.drop_table('artifact')
    with op.batch_alter_table('session_file', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_session_file_blob_sha256'))

    op.drop_table('session_file')
    with op.batch_alter_table('pipeline_run', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_pipeline_run_session_id'))

    op.drop_table('pipeline_run')
    op.drop_table('pending_blob')
    with op.batch_alter_table('capture', schema=None) as batch_op:
        batch_op.drop_index('ix_capture_finger_modality')
        batch_op.drop_index(batch_op.f('ix_capture_blob_sha256'))

    op.drop_table('capture')
    with op.batch_alter_table('session', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_session_subject_id'))

    op.drop_table('session')
    op.drop_table('finger')
    op.drop_table('subject')
    op.drop_table('blob')
