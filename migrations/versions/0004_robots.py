"""Uploaded robots (SPEC §16): the upload's bytes and summary, per owner.

Revision ID: 0004_robots
Revises: 0003
"""

from alembic import op
import sqlalchemy as sa


revision = '0004_robots'
down_revision = '0003'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'robots',
        sa.Column('pk', sa.Integer(), autoincrement=True, nullable=False),
        sa.Column('robot_id', sa.String(length=32), nullable=False),
        sa.Column('owner_id', sa.Integer(), nullable=True),
        sa.Column('filename', sa.String(length=255), nullable=False),
        sa.Column('end_link', sa.String(length=255), nullable=True),
        sa.Column('size', sa.BigInteger(), nullable=False),
        sa.Column('data', sa.LargeBinary(), nullable=False),
        sa.Column('summary', sa.JSON(), nullable=False),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(['owner_id'], ['api_keys.id']),
        sa.PrimaryKeyConstraint('pk'),
        sa.UniqueConstraint('robot_id', 'owner_id', name='uq_robots_robot_owner'),
    )
    op.create_index('ix_robots_robot_id', 'robots', ['robot_id'])
    op.create_index('ix_robots_owner_id', 'robots', ['owner_id'])


def downgrade() -> None:
    op.drop_index('ix_robots_owner_id', table_name='robots')
    op.drop_index('ix_robots_robot_id', table_name='robots')
    op.drop_table('robots')
