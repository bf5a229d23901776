# The Pliant room server (and the bot clients: same image, another command).
#
# Build from the repository root:
#   docker build -f docker/Dockerfile -t pliant .
# Run:
#   docker run --rm -p 8000:8000 -e PLIANT_ADMIN_KEY=change-me-please pliant
# See docker/README.md, and docker/compose.yaml for a server with bots.

# The spectator page, built with the page's own npm lockfile.
FROM node:20-slim AS web
WORKDIR /src/web
COPY web/package.json web/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY web/ ./
RUN npm run build   # writes /src/server/static

FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=osmesa \
    PYOPENGL_PLATFORM=osmesa

# OSMesa for MuJoCo's offscreen renderer, as docker/sysdeps.sh installs it on a host
# (the browser it also installs is for the spectator page's tests, not needed here).
RUN apt-get update -qq \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        libosmesa6 libgl1 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /src
# Only what the package is built from: pyproject.toml and the package folders,
# plus the page built in the first stage.
COPY pyproject.toml ./
COPY cli cli
COPY shared shared
COPY server server
COPY client client
COPY bench bench
COPY --from=web /src/server/static server/static
RUN pip install . && rm -rf /src

RUN useradd --create-home --uid 10001 pliant
USER pliant
WORKDIR /home/pliant

EXPOSE 8000

# /healthz answers 200 while every room's physics thread runs, 503 otherwise.
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status != 200)"]

# The admin key (creating and deleting rooms, issuing join tokens) comes from the
# environment: PLIANT_ADMIN_KEY, at least 8 characters. Without it the REST API is open.
CMD ["pliant", "server", "--host", "0.0.0.0", "--port", "8000"]
