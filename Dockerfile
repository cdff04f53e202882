# The service image: API and workers (same image, different command). See docker-compose.yml.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
WORKDIR /app
COPY pyproject.toml README.md alembic.ini ./
COPY engine engine
COPY store store
COPY api api
COPY worker worker
COPY migrations migrations
RUN pip install --no-cache-dir -e '.[service]'
RUN useradd --create-home mocap && mkdir -p /app/data && chown mocap /app/data
USER mocap
EXPOSE 8000
CMD ["python", "-m", "api", "--host", "0.0.0.0", "--port", "8000"]
