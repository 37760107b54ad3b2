# gfm service: CPU-only image. Build: docker build -t gfm .   Run: docker run -p 8000:8000 -v gfm-data:/data gfm
# (Not built in this repository's CI: no Docker engine there.)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    GFM_DATA_DIR=/data \
    GFM_HOST=0.0.0.0 \
    GFM_PORT=8000

# libgl/glib are not needed by opencv-python-headless; curl-free healthcheck uses Python.
RUN useradd --create-home --uid 10001 gfm && mkdir -p /data && chown gfm:gfm /data

WORKDIR /app
# CPU torch first, from the CPU wheel index, so no dependency can pull a CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md constraints.txt ./
COPY models ./models
COPY adaptation ./adaptation
COPY gfm_service ./gfm_service
RUN pip install . -c constraints.txt

USER gfm
VOLUME ["/data"]
EXPOSE 8000
# Listening on 0.0.0.0 without tokens logs a warning: pass GFM_ADMIN_TOKENS / GFM_INFER_TOKENS
# (JSON lists, e.g. '["..."]') in production.
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"
CMD ["gfm", "serve"]
