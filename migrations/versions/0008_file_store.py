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
    with op.batch_alter_table('files', schema=None) as batch_op:
        batch_op.alter_column('data', existing_type=sa.LargeBinary(), nullable=False)
        batch_op.drop_column('path')
