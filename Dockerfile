# The inference service on the default checkpoint, CPU only.
#   docker build -t bfm-service .
#   docker run --rm -p 127.0.0.1:8000:8000 bfm-service
FROM python:3.11-slim

RUN apt-get update \
    && apt-get install -y --no-install-recommends make libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

RUN useradd --create-home --uid 1000 bfm
WORKDIR /app
COPY --chown=bfm:bfm . .
USER bfm

# The README's setup (`make setup`); torch comes first from the CPU wheel index so that the CUDA build is
# never pulled, then make finds it already satisfied.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
RUN python -m venv .venv \
    && .venv/bin/pip install --no-cache-dir torch==2.13.0 --index-url "${TORCH_INDEX}" \
    && make setup

ENV BFM_HOST=0.0.0.0 BFM_PORT=8000 PATH=/app/.venv/bin:$PATH
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD python -c "import urllib.request, sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status != 200)"
CMD ["python", "-m", "service"]
