"""scheduling by resources: workers.resources, jobs.needs_device/needs_backend/needs_gpu_mib

Workers registered before this revision keep a null ``resources`` (read as cpu-only
"mujoco"); jobs get the needs of their config: queued and running train jobs whose config asks
``device: cuda`` or a backend are filled in, every other job needs cpu and "mujoco".

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-17
"""
from alembic import op
import sqlalchemy as sa


revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('workers') as batch:
        batch.add_column(sa.Column('resources', sa.JSON(), nullable=True))
    with op.batch_alter_table('jobs') as batch:
        batch.add_column(sa.Column('needs_device', sa.String(length=8), nullable=False,
                                   server_default='cpu'))
        batch.add_column(sa.Column('needs_backend', sa.String(length=32), nullable=False,
                                   server_default='mujoco'))
        batch.add_column(sa.Column('needs_gpu_mib', sa.Integer(), nullable=True))
    jobs = sa.table('jobs', sa.column('id', sa.Integer()), sa.column('kind', sa.String()),
                    sa.column('status', sa.String()), sa.column('config', sa.JSON()),
                    sa.column('needs_device', sa.String()),
                    sa.column('needs_backend', sa.String()))
    conn = op.get_bind()
    rows = conn.execute(sa.select(jobs.c.id, jobs.c.config).where(
        jobs.c.kind == 'train', jobs.c.status.in_(('queued', 'running')))).all()
    for job_id, config in rows:
        config = config or {}
        device = config.get('device') if config.get('device') in ('cpu', 'cuda') else 'cpu'
        backend = config.get('backend') if isinstance(config.get('backend'), str) else 'mujoco'
        if (device, backend) != ('cpu', 'mujoco'):
            conn.execute(sa.update(jobs).where(jobs.c.id == job_id).values(
                needs_device=device, needs_backend=backend[:32]))


def downgrade() -> None:
    with op.batch_alter_table('jobs') as batch:
        batch.drop_column('needs_gpu_mib')
        batch.drop_column('needs_backend')
        batch.drop_column('needs_device')
    with op.batch_alter_table('workers') as batch:
        batch.drop_column('resources')
