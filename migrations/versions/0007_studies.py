"""Studies (SPEC §14): studies and their links to ordinary campaigns.

Revision ID: 0007_studies
Revises: 0006_steps
"""

from alembic import op
import sqlalchemy as sa


revision = '0007_studies'
down_revision = '0006_steps'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('studies',
    sa.Column('id', sa.String(length=32), nullable=False),
    sa.Column('owner_id', sa.Integer(), nullable=True),
    sa.Column('name', sa.String(length=200), nullable=False),
    sa.Column('spec', sa.JSON(), nullable=False),
    sa.Column('spec_digest', sa.String(length=64), nullable=False),
    sa.Column('n_campaigns', sa.Integer(), nullable=False),
    sa.Column('cancelled', sa.Boolean(), nullable=False),
    sa.Column('estimate', sa.JSON(), nullable=False),
    sa.Column('report_json', sa.LargeBinary(), nullable=True),
    sa.Column('report_html', sa.LargeBinary(), nullable=True),
    sa.Column('table_csv', sa.LargeBinary(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.ForeignKeyConstraint(['owner_id'], ['api_keys.id'], name=op.f('fk_studies_owner_id_api_keys')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_studies'))
    )
    with op.batch_alter_table('studies', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_studies_created_at'), ['created_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_studies_owner_id'), ['owner_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_studies_spec_digest'), ['spec_digest'], unique=False)
    op.create_table('study_campaigns',
    sa.Column('study_id', sa.String(length=32), nullable=False),
    sa.Column('position', sa.Integer(), nullable=False),
    sa.Column('campaign_id', sa.String(length=32), nullable=False),
    sa.Column('axis_values', sa.JSON(), nullable=False),
    sa.Column('reused', sa.Boolean(), nullable=False),
    sa.ForeignKeyConstraint(['campaign_id'], ['campaigns.id'], name=op.f('fk_study_campaigns_campaign_id_campaigns'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['study_id'], ['studies.id'], name=op.f('fk_study_campaigns_study_id_studies'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('study_id', 'position', name=op.f('pk_study_campaigns'))
    )
    with op.batch_alter_table('study_campaigns', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_study_campaigns_campaign_id'), ['campaign_id'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('study_campaigns', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_campaigns_campaign_id'))
    op.drop_table('study_campaigns')
    with op.batch_alter_table('studies', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_studies_spec_digest'))
        batch_op.drop_index(batch_op.f('ix_studies_owner_id'))
        batch_op.drop_index(batch_op.f('ix_studies_created_at'))
    op.drop_table('studies')
