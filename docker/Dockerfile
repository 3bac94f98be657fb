# syntax=docker/dockerfile:1
# teletherm in a container: the server on the simulator by default, or on serial boards passed through
# with `devices:` (see docker/compose.yaml and docs/deployment.md). Build from the repository root:
#   docker build -f docker/Dockerfile -t teletherm .

# --- stage 1: the browser assets (uPlot, esbuild) built with npm into web/dist ---------------------
FROM node:20-bookworm-slim AS web
WORKDIR /src/web
COPY web/package.json web/package-lock.json ./
RUN npm ci --no-audit --no-fund --loglevel=error
COPY web/ ./
RUN npm run build && test -d dist

# --- stage 2: the Python package and its dependencies in a virtualenv -----------------------------
FROM python:3.11-slim-bookworm AS python
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /app
# Dependencies first (a layer that survives source edits), then the source itself. The versions are
# the ranges declared once in pyproject.toml (there is no lock file to pin against), hence DL3013.
COPY pyproject.toml README.md ./
COPY server/__init__.py server/__init__.py
COPY drivers/__init__.py drivers/__init__.py
# hadolint ignore=DL3013
RUN pip install ".[postgres]" && pip uninstall -y teletherm
COPY server/ server/
COPY drivers/ drivers/
COPY migrations/ migrations/
COPY alembic.ini ./
# Editable: the package keeps finding web/dist, migrations/ and alembic.ini beside it in /app.
RUN pip install --no-deps -e .

# --- stage 3: the runtime image: slim, no compilers, no npm, non-root -----------------------------
FROM python:3.11-slim-bookworm
LABEL org.opencontainers.image.title="teletherm" \
      org.opencontainers.image.description="Operator console and experiment server for thermal teleoperation"
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    TELETHERM_DATA_DIR=/data
# `dialout` (gid 20 on Debian) owns /dev/ttyACM*/ttyUSB*: membership lets the server open the boards.
RUN groupadd --system teletherm \
    && useradd --system --uid 10001 --gid teletherm --groups dialout --home-dir /app --shell /usr/sbin/nologin teletherm \
    && mkdir -p /data \
    && chown teletherm:teletherm /data
COPY --from=python /opt/venv /opt/venv
COPY --from=python /app /app
COPY --from=web /src/web/dist /app/web/dist
WORKDIR /app
USER 10001
VOLUME ["/data"]
EXPOSE 8000
# The health endpoint needs no token; stdlib only, so no curl in the image.
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4).status == 200 else 1)"]
# 0.0.0.0 inside the container is what makes the published port reachable; compose publishes it on the
# host's loopback only. teletherm warns at start that it binds wider than loopback without TLS.
ENTRYPOINT ["teletherm"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000"]
