# Production shape: API gateway + Celery workers + Redis broker + PostgreSQL job store.
# Settings come from MONTESCAN_* variables (services/settings.py).
x-montescan-env: &montescan-env
  MONTESCAN_EMBEDDED: "false"
  MONTESCAN_DATABASE_URL: postgresql+psycopg://montescan:montescan@postgres:5432/montescan
  MONTESCAN_BROKER_URL: redis://redis:6379/0
  MONTESCAN_STORAGE_DIR: /data

services:
  api:
    build: .
    command: ["montescan", "serve", "--api-only", "--host", "0.0.0.0", "--port", "8000"]
    environment: *montescan-env
    ports: ["8000:8000"]
    volumes: ["montescan-data:/data"]
    depends_on:
      postgres: { condition: service_healthy }
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"]
      interval: 10s
      timeout: 3s
      retries: 5

  worker:
    build: .
    command: ["montescan", "worker", "--queues", "floorplan,layout", "--concurrency", "2"]
    environment: *montescan-env
    volumes: ["montescan-data:/data"]
    depends_on:
      postgres: { condition: service_healthy }
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "celery", "-A", "workers.app", "inspect", "ping", "--timeout", "5"]
      interval: 30s
      timeout: 10s
      retries: 3

  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes"]
    volumes: ["redis-data:/data"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10

  postgres:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: montescan
      POSTGRES_PASSWORD: montescan
      POSTGRES_DB: montescan
    volumes: ["postgres-data:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U montescan -d montescan"]
      interval: 5s
      timeout: 3s
      retries: 10

volumes:
  montescan-data:
  redis-data:
  postgres-data:
