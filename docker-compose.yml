# Production-like deployment: API, workers, Redis as broker, PostgreSQL for job records.
#   PANOPLAN_API_KEYS="alice:<32+ random chars>,admin:<...>" docker compose up --scale worker=4
# Redis is only the broker (no persistence needed): the job records live in PostgreSQL and
# the files on the shared `data` volume, so restarting Redis, the API or a worker loses no job.
name: panoplan

x-panoplan-env: &panoplan-env
  PANOPLAN_BROKER_URL: redis://redis:6379/0
  PANOPLAN_DATABASE_URL: postgresql+psycopg2://panoplan:panoplan@postgres:5432/panoplan
  PANOPLAN_DATA_DIR: /data
  PANOPLAN_API_KEYS: ${PANOPLAN_API_KEYS:?set PANOPLAN_API_KEYS to name:key pairs, e.g. alice:<random>}
  PANOPLAN_ADMIN_KEYS: ${PANOPLAN_ADMIN_KEYS:-admin}
  PANOPLAN_RETENTION_S: ${PANOPLAN_RETENTION_S:-604800}

services:
  api:
    build:
      context: .
      dockerfile: docker/Dockerfile.api
    image: panoplan-api
    environment: *panoplan-env
    ports:
      - "${PANOPLAN_PORT:-8000}:8000"
    volumes:
      - data:/data
    depends_on:
      redis:
        condition: service_healthy
      postgres:
        condition: service_healthy
    restart: unless-stopped

  worker:
    build:
      context: .
      dockerfile: docker/Dockerfile.worker
    image: panoplan-worker
    environment:
      <<: *panoplan-env
      PANOPLAN_WORKER_CONCURRENCY: ${PANOPLAN_WORKER_CONCURRENCY:-2}
    volumes:
      - data:/data
    depends_on:
      redis:
        condition: service_healthy
      postgres:
        condition: service_healthy
    # Warm shutdown lets the running stage finish; a stage cut off later resumes elsewhere.
    stop_grace_period: 2m
    restart: unless-stopped

  redis:
    image: redis:7-alpine
    command: ["redis-server", "--save", "", "--appendonly", "no"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  postgres:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: panoplan
      POSTGRES_PASSWORD: panoplan
      POSTGRES_DB: panoplan
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U panoplan -d panoplan"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

volumes:
  data:
  pgdata:
