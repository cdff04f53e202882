# PostgreSQL, the API and workers. Scale the workers with:
#   docker compose up --build --scale worker=4
# Settings are MOCAP_* environment variables (store/settings.py); set MOCAP_API_TOKEN in the
# environment or an .env file to require a bearer token for writes.
x-service: &service
  build: .
  environment:
    MOCAP_DATABASE_URL: postgresql+psycopg://mocap:${POSTGRES_PASSWORD:-mocap}@postgres:5432/mocap
    MOCAP_API_TOKEN: ${MOCAP_API_TOKEN:-}
    MOCAP_READ_TOKEN: ${MOCAP_READ_TOKEN:-}
    MOCAP_MAX_WORK_UNITS: ${MOCAP_MAX_WORK_UNITS:-5000000000}
  restart: unless-stopped

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: mocap
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-mocap}
      POSTGRES_DB: mocap
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U mocap -d mocap"]
      interval: 2s
      timeout: 5s
      retries: 30

  migrate:
    <<: *service
    command: ["python", "-m", "api", "migrate"]
    restart: "no"
    depends_on:
      postgres:
        condition: service_healthy

  api:
    <<: *service
    command: ["python", "-m", "api", "--host", "0.0.0.0", "--port", "8000"]
    ports:
      - "${MOCAP_PORT:-8000}:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully

  worker:
    <<: *service
    command: ["python", "-m", "worker", "--concurrency", "1"]
    stop_signal: SIGTERM
    stop_grace_period: 60s
    depends_on:
      migrate:
        condition: service_completed_successfully

volumes:
  pgdata:
