# One API server on PostgreSQL with one GPU worker (add workers with `--scale worker=N`).
#   docker compose up -d postgres api
#   docker compose exec api studio token create --role worker   # -> put it in STUDIO_WORKER_TOKEN
#   STUDIO_WORKER_TOKEN=stu_... docker compose up -d worker
# The admin token is in the api container at /data/admin-token.
# The worker gets the host's NVIDIA GPU (NVIDIA driver + the NVIDIA Container Toolkit on the
# host); it registers its GPU and the mjwarp backend, so train jobs with "device": "cuda" and
# "backend": "mjwarp" (MuJoCo Warp, one CUDA graph for all envs) or "gpus": N run there, and
# queued cuda jobs say why they wait while no such worker is up.
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: studio
      POSTGRES_PASSWORD: studio
      POSTGRES_DB: studio
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U studio -d studio"]
      interval: 5s
      retries: 20

  api:
    build: .
    image: tasknpoint-studio
    command: ["studio", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
    environment:
      STUDIO_DATABASE_URL: postgresql+psycopg://studio:studio@postgres:5432/studio
      STUDIO_DATA_DIR: /data
      STUDIO_MAX_UPLOAD_MB: "2048"
    volumes:
      - studio-data:/data
    ports:
      - "127.0.0.1:8000:8000"  # the API and the studio (/studio/); viser stays inside
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8000/api/v1/health"]
      interval: 10s
      retries: 10

  worker:
    image: tasknpoint-studio
    command: ["studio", "worker", "--server", "http://api:8000", "--concurrency", "1"]
    environment:
      STUDIO_TOKEN: ${STUDIO_WORKER_TOKEN:?create one with `studio token create --role worker`}
    depends_on:
      api:
        condition: service_healthy
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

volumes:
  pgdata:
  studio-data:
