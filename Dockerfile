# The service image: API and workers (same image, different command). See docker-compose.yml.
FROM python:3.11-slim
# numba keeps compiled kernels here; the default filter's are compiled into the image below.
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 NUMBA_CACHE_DIR=/app/.numba-cache
WORKDIR /app
COPY pyproject.toml README.md alembic.ini ./
COPY engine engine
COPY store store
COPY api api
COPY worker worker
COPY migrations migrations
RUN pip install --no-cache-dir -e '.[service]'
RUN python -c "import engine; engine.warm_up()"
RUN useradd --create-home mocap && mkdir -p /app/data && chown -R mocap /app/data /app/.numba-cache
USER mocap
EXPOSE 8000
CMD ["python", "-m", "api", "--host", "0.0.0.0", "--port", "8000"]
