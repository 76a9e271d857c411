# terrashade service image. CPU nodes run OpenCL on PoCL (from PyPI, inside the image); GPU nodes
# build with --build-arg OPENCL=nvidia and run with the NVIDIA container toolkit, which mounts the
# driver's libnvidia-opencl into the container; the ICD file below points the OpenCL loader at it.
#   docker build -f deploy/Dockerfile -t terrashade .
#   docker build -f deploy/Dockerfile --build-arg OPENCL=nvidia -t terrashade:gpu .
ARG PYTHON=3.11

FROM python:${PYTHON}-slim-bookworm AS build
RUN apt-get update && apt-get install -y --no-install-recommends build-essential && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY pyproject.toml README.md LICENSE ./
COPY compute ./compute
COPY tiles ./tiles
COPY service ./service
RUN python -m venv /opt/terrashade && /opt/terrashade/bin/pip install --no-cache-dir --upgrade pip \
    && /opt/terrashade/bin/pip install --no-cache-dir ".[pocl]"

FROM python:${PYTHON}-slim-bookworm
ARG OPENCL=pocl
RUN apt-get update && apt-get install -y --no-install-recommends ocl-icd-libopencl1 curl \
    && rm -rf /var/lib/apt/lists/* \
    && mkdir -p /etc/OpenCL/vendors \
    && if [ "$OPENCL" = "nvidia" ]; then echo "libnvidia-opencl.so.1" > /etc/OpenCL/vendors/nvidia.icd; fi
COPY --from=build /opt/terrashade /opt/terrashade
ENV PATH=/opt/terrashade/bin:$PATH \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility \
    TERRASHADE_HOST=0.0.0.0 \
    TERRASHADE_PORT=8000 \
    TERRASHADE_STORE=/data/terrashade.sqlite
RUN useradd --uid 10001 --create-home terrashade && mkdir -p /data && chown terrashade /data
USER terrashade
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s CMD curl -fsS http://127.0.0.1:8000/healthz || exit 1
CMD ["terrashade", "serve"]
