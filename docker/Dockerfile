# The Pliant room server (and the bot clients: same image, another command).
#
# Build from the repository root (.dockerignore keeps .git, .venv, node_modules out):
#   docker build -f docker/Dockerfile -t pliant:local .
# Run:
#   docker run --rm -p 8000:8000 -e PLIANT_ADMIN_KEY=change-me-please pliant:local
# See docker/README.md, and docker/compose.yaml for a server with bots.

# The spectator page, built with the page's own npm lockfile.
FROM node:20-slim AS web
WORKDIR /src/web
COPY web/package.json web/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY web/ ./
RUN npm run build   # writes /src/server/static

# The package and its dependencies in a virtual environment, built apart from the
# final image so that pip's own caches and the sources stay behind.
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python3 -m venv /opt/pliant
WORKDIR /src
# The dependencies first, in a layer of their own: a change to the sources rebuilds
# only the package (seconds), not the 400 MB of wheels under it.
COPY pyproject.toml constraints.txt ./
RUN python3 -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > deps.txt \
    && /opt/pliant/bin/pip install -c constraints.txt -r deps.txt
COPY README.md ./
COPY cli cli
COPY shared shared
COPY server server
COPY client client
COPY bench bench
COPY --from=web /src/server/static server/static
RUN /opt/pliant/bin/pip install -c constraints.txt . \
    && find /opt/pliant -name __pycache__ -prune -exec rm -rf {} +

FROM python:3.11-slim
# No OSMesa or libGL: the server never renders (MuJoCo's offscreen renderer is used
# only by the benchmarks' frames and the viewer, which run on a desktop, not here).
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/opt/pliant/bin:$PATH \
    PLIANT_PORT=8000
COPY --from=build /opt/pliant /opt/pliant
RUN useradd --create-home --uid 10001 pliant
USER pliant
WORKDIR /home/pliant

EXPOSE 8000

# /healthz answers 200 while every room's physics thread runs, 503 otherwise; asked on
# the port the server listens on (PLIANT_PORT).
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD ["python3", "-c", "import os, sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('PLIANT_PORT', '8000'), timeout=2).status != 200)"]

# The admin key (creating and deleting rooms, issuing join tokens) comes from the
# environment: PLIANT_ADMIN_KEY, at least 8 characters. Without it the REST API is open.
# exec: the server is PID 1 and gets SIGTERM itself (uvicorn drains on it).
CMD ["sh", "-c", "exec pliant server --host 0.0.0.0 --port \"$PLIANT_PORT\""]
