"""Step bookkeeping: attempts of campaign-level steps, heartbeats, worker and last error of rows.

Revision ID: 0006_steps
Revises: 0004_robots
"""

from alembic import op
import sqlalchemy as sa


revision = '0006_steps'
down_revision = '0004_robots'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('campaigns', schema=None) as batch_op:
        batch_op.add_column(sa.Column('attempts', sa.Integer(), nullable=False, server_default='0'))
    with op.batch_alter_table('shards', schema=None) as batch_op:
        batch_op.add_column(sa.Column('heartbeat_at', sa.DateTime(timezone=True), nullable=True))
        batch_op.add_column(sa.Column('worker', sa.String(length=200), nullable=True))
        batch_op.add_column(sa.Column('error', sa.Text(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('shards', schema=None) as batch_op:
        batch_op.drop_column('error')
        batch_op.drop_column('worker')
        batch_op.drop_column('heartbeat_at')
    with op.batch_alter_table('campaigns', schema=None) as batch_op:
        batch_op.drop_column('attempts')
