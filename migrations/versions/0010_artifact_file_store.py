"""Artifacts too large for the database live in the file store: artifacts.path, data nullable.

Revision ID: 0010_artifact_file_store
Revises: 0009_shard_file_store
"""

from alembic import op
import sqlalchemy as sa


revision = '0010_artifact_file_store'
down_revision = '0009_shard_file_store'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('artifacts', schema=None) as batch_op:
        batch_op.add_column(sa.Column('path', sa.String(length=500), nullable=True))
        batch_op.alter_column('data', existing_type=sa.LargeBinary(), nullable=True)


def downgrade() -> None:
    # Below 0010 an artifact lives in its row: artifacts in the file store would be lost
    # (and artifacts.data cannot become NOT NULL over them). Refuse, naming them.
    stored = op.get_bind().execute(sa.text(
        "SELECT key FROM artifacts WHERE data IS NULL ORDER BY key")).all()
    if stored:
        names = ", ".join(k for (k,) in stored[:5]) + (f" and {len(stored) - 5} more" if len(stored) > 5 else "")
        raise RuntimeError(
            f"cannot downgrade below 0010_artifact_file_store: {len(stored)} artifact(s) live in the file "
            f"store (CEF_FILE_DIR), not in the database: {names}. Delete the campaigns using them "
            "(DELETE /v1/campaigns/{id}) first, or stay at 0010 or later.")
    with op.batch_alter_table('artifacts', schema=None) as batch_op:
        batch_op.alter_column('data', existing_type=sa.LargeBinary(), nullable=False)
        batch_op.drop_column('path')
