# One image for every service of compose.yaml: the API, the queue worker, the Ray head and the Ray
# workers (a Ray cluster and its drivers must run the same Ray and Python versions), and the one-shot
# database migration. See docs/deploy.md.
#
#   docker build -t motionlearn:local .
#   docker run --rm -p 127.0.0.1:8000:8000 -v motionlearn-data:/data motionlearn:local   # motionlearn serve
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# torch first, from the CPU-only index: a plain `pip install torch` on Linux pulls the CUDA build
# (several GB). Same pin as the Makefile. (On the project's own machines the Makefile's
# `pip install torch==2.13.0` takes the CPU wheel from disk; in an image the index is the usual way.)
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
RUN pip install --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"

# The package with the service extra (its dependencies from PyPI; torch is already satisfied). Only what the build needs
# is copied, so that editing tests or docs does not invalidate this layer.
WORKDIR /src
COPY pyproject.toml README.md ./
COPY motionlearn ./motionlearn
COPY services ./services
COPY migrations ./migrations
RUN pip install '.[service]' \
    && cd / && rm -rf /src \
    && motionlearn --help > /dev/null

# A non-root user with a home (numba's compile cache, matplotlib's config, Ray's ~/.ray) and the
# data folder it owns: Docker copies this ownership into a new named volume mounted at /data.
RUN useradd --create-home --uid 1000 --shell /usr/sbin/nologin motionlearn \
    && mkdir -p /data \
    && chown motionlearn:motionlearn /data
USER motionlearn
WORKDIR /home/motionlearn

ENV MOTIONLEARN_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/home/motionlearn/.cache/numba \
    RAY_USAGE_STATS_ENABLED=0

EXPOSE 8000
# Binding 0.0.0.0 inside the container is what lets a published port reach it; who can reach the
# published port is decided by `-p` / compose `ports` (127.0.0.1 there by default).
CMD ["motionlearn", "serve", "--host", "0.0.0.0"]
