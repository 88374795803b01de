"""Shard results too large for the database live in the file store: shards.result_path, result_size.

Revision ID: 0009_shard_file_store
Revises: 0008_file_store
"""

from alembic import op
import sqlalchemy as sa


revision = '0009_shard_file_store'
down_revision = '0008_file_store'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('shards', schema=None) as batch_op:
        batch_op.add_column(sa.Column('result_path', sa.String(length=500), nullable=True))
        batch_op.add_column(sa.Column('result_size', sa.BigInteger(), nullable=True))


def downgrade() -> None:
    # Below 0009 a shard's result lives in its row: results in the file store would be
    # lost (the rows would read as done without a result). Refuse, naming them.
    stored = op.get_bind().execute(sa.text(
        "SELECT campaign_id, scope, \"index\" FROM shards WHERE result_path IS NOT NULL "
        "ORDER BY campaign_id, scope, \"index\"")).all()
    if stored:
        names = ", ".join(f"{c} {s}#{i}" for c, s, i in stored[:5]) + (
            f" and {len(stored) - 5} more" if len(stored) > 5 else "")
        raise RuntimeError(
            f"cannot downgrade below 0009_shard_file_store: {len(stored)} shard result(s) live in the file "
            f"store (CEF_FILE_DIR), not in the database: {names}. Delete those campaigns "
            "(DELETE /v1/campaigns/{id}) first, or stay at 0009 or later.")
    with op.batch_alter_table('shards', schema=None) as batch_op:
        batch_op.drop_column('result_size')
        batch_op.drop_column('result_path')
