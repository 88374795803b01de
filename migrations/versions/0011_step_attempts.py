"""Attempts of every step message, campaign-level steps (start) included: step_attempts.

Revision ID: 0011_step_attempts
Revises: 0010_artifact_file_store
"""

from alembic import op
import sqlalchemy as sa


revision = '0011_step_attempts'
down_revision = '0010_artifact_file_store'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'step_attempts',
        sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
        sa.Column('kind', sa.String(length=32), nullable=False),
        sa.Column('ident', sa.String(length=64), nullable=False),
        sa.Column('failures', sa.Integer(), nullable=False),
        sa.Column('worker', sa.String(length=200), nullable=True),
        sa.Column('started_at', sa.DateTime(timezone=True), nullable=True),
        sa.Column('error', sa.Text(), nullable=True),
        sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint('id'),
        sa.UniqueConstraint('kind', 'ident', name='uq_step_attempts_kind_ident'),
    )


def downgrade() -> None:
    op.drop_table('step_attempts')
