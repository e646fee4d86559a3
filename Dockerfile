# catplan service image. Built by CI elsewhere (these machines have no Docker engine);
# tests/test_dockerfile.py checks what can be checked here.
FROM python:3.11.7-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    CATPLAN_DATA_DIR=/data

WORKDIR /app

# Dependencies first, in their own layer: it is rebuilt only when pyproject.toml changes.
COPY pyproject.toml README.md ./
RUN mkdir -p planner service \
    && touch planner/__init__.py service/__init__.py \
    && pip install --no-compile '.[postgres]' \
    && pip uninstall -y catplan

# The application itself (no dev tools: no tests, no bench, no dev extras).
COPY planner ./planner
COPY service ./service
COPY catplan_client ./catplan_client
COPY examples ./examples
RUN pip install --no-compile --no-deps '.[postgres]'

RUN useradd --create-home --uid 10001 catplan && mkdir -p /data && chown catplan /data
USER catplan
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status != 200)"

CMD ["catplan", "serve", "--host", "0.0.0.0"]
