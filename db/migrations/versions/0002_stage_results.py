"""Stage results: per-angle pose confidence, inliers, the capture a result belongs to, the method
used and the reason a stage declined (fusion, pose, contact and contactless registration).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-17
"""
from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('result') as batch:
        batch.add_column(sa.Column('roll_confidence', sa.Float(), nullable=True))
        batch.add_column(sa.Column('pitch_confidence', sa.Float(), nullable=True))
        batch.add_column(sa.Column('yaw_confidence', sa.Float(), nullable=True))
        batch.add_column(sa.Column('inliers', sa.Integer(), nullable=True))
        batch.add_column(sa.Column('capture_id', sa.Integer(), nullable=True))
        batch.add_column(sa.Column('method', sa.String(length=32), nullable=True))
        batch.add_column(sa.Column('reason', sa.Text(), nullable=True))
        batch.create_index(batch.f('ix_result_capture_id'), ['capture_id'], unique=False)
        batch.create_foreign_key(batch.f('fk_result_capture_id_capture'), 'capture',
                                 ['capture_id'], ['id'], ondelete='RESTRICT')


def downgrade() -> None:
    with op.batch_alter_table('result') as batch:
        batch.drop_constraint(batch.f('fk_result_capture_id_capture'), type_='foreignkey')
        batch.drop_index(batch.f('ix_result_capture_id'))
        for column in ('reason', 'method', 'capture_id', 'inliers', 'yaw_confidence',
                       'pitch_confidence', 'roll_confidence'):
            batch.drop_column(column)
