"""Bundle files too large for the database live in the file store: files.path, data nullable.

Revision ID: 0008_file_store
Revises: 0007_studies
"""

from alembic import op
import sqlalchemy as sa


revision = '0008_file_store'
down_revision = '0007_studies'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('files', schema=None) as batch_op:
        batch_op.add_column(sa.Column('path', sa.String(length=500), nullable=True))
        batch_op.alter_column('data', existing_type=sa.LargeBinary(), nullable=True)


def downgrade() -> None:
    # Below 0008 a file lives in its row: rows whose bytes are in the file store would be
    # lost (and files.data cannot become NOT NULL over them). Refuse, naming them.
    stored = op.get_bind().execute(sa.text(
        "SELECT campaign_id, name FROM files WHERE data IS NULL ORDER BY campaign_id, name")).all()
    if stored:
        names = ", ".join(f"{c}/{n}" for c, n in stored[:5]) + (f" and {len(stored) - 5} more" if len(stored) > 5 else "")
        raise RuntimeError(
            f"cannot downgrade below 0008_file_store: {len(stored)} bundle file(s) live in the file store "
            f"(CEF_FILE_DIR), not in the database: {names}. Delete those campaigns "
            "(DELETE /v1/campaigns/{id}) first, or stay at 0008 or later.")
    with op.batch_alter_table('files', schema=None) as batch_op:
        batch_op.alter_column('data', existing_type=sa.LargeBinary(), nullable=False)
        batch_op.drop_column('path')
