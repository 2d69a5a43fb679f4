"""who created demos and skills: created_by (the token), as jobs have

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-17
"""
from alembic import op
import sqlalchemy as sa


revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None

TABLES = ('demos', 'skills')


def upgrade() -> None:
    for table in TABLES:
        with op.batch_alter_table(table) as batch:
            batch.add_column(sa.Column('created_by', sa.Integer(), nullable=True))
            batch.create_foreign_key(f'fk_{table}_created_by', 'api_tokens', ['created_by'],
                                     ['id'], ondelete='SET NULL')


def downgrade() -> None:
    for table in TABLES:
        with op.batch_alter_table(table) as batch:
            batch.drop_constraint(f'fk_{table}_created_by', type_='foreignkey')
            batch.drop_column('created_by')
