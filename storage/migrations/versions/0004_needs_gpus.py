"""jobs.needs_gpus: how many GPUs of one worker a job needs (a distributed train job)

Existing jobs need one (the server default); a queued or running train job whose config asks
``gpus`` (only possible with device cuda) is filled in from it.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17
"""
from alembic import op
import sqlalchemy as sa


revision = '0004'
down_revision = '0003'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('jobs') as batch:
        batch.add_column(sa.Column('needs_gpus', sa.Integer(), nullable=False,
                                   server_default='1'))
    jobs = sa.table('jobs', sa.column('id', sa.Integer()), sa.column('kind', sa.String()),
                    sa.column('status', sa.String()), sa.column('config', sa.JSON()),
                    sa.column('needs_device', sa.String()), sa.column('needs_gpus', sa.Integer()))
    conn = op.get_bind()
    rows = conn.execute(sa.select(jobs.c.id, jobs.c.config).where(
        jobs.c.kind == 'train', jobs.c.status.in_(('queued', 'running')),
        jobs.c.needs_device == 'cuda')).all()
    for job_id, config in rows:
        gpus = (config or {}).get('gpus')
        if isinstance(gpus, int) and not isinstance(gpus, bool) and gpus > 1:
            conn.execute(sa.update(jobs).where(jobs.c.id == job_id).values(needs_gpus=gpus))


def downgrade() -> None:
    with op.batch_alter_table('jobs') as batch:
        batch.drop_column('needs_gpus')
