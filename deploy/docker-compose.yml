# terrashade: nginx in front of the service, a Dask scheduler and workers for batch pyramids, one volume
# for the store.
#   docker compose -f deploy/docker-compose.yml up --build       (tiles and API on http://localhost:8080)
#   docker compose -f deploy/docker-compose.yml run --rm batch \
#       terrashade tiles /data/dem.tif --zoom 8-13 -o /data/out.pmtiles --scheduler tcp://scheduler:8786
name: terrashade
services:
  service:
    build: {context: .., dockerfile: deploy/Dockerfile}
    image: terrashade:latest
    expose: ["8000"]
    environment:
      TERRASHADE_STORE: /data/terrashade.sqlite
      TERRASHADE_WRITE_TOKEN: ${TERRASHADE_WRITE_TOKEN:?set TERRASHADE_WRITE_TOKEN}
      TERRASHADE_CORS_ORIGINS: '["*"]'
      TERRASHADE_COMPUTE_THREADS: "2"
    volumes: ["store:/data"]
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8000/readyz"]
      interval: 30s
      timeout: 5s
      start_period: 60s
    restart: unless-stopped
  proxy:
    # the edge: the service's own bounds on heads, bodies, keep-alive and connections (deploy/nginx)
    image: nginx:1.27-alpine
    ports: ["8080:8080"]
    volumes: ["./nginx/nginx.conf:/etc/nginx/nginx.conf:ro"]
    depends_on: [service]
    restart: unless-stopped
  scheduler:
    image: terrashade:latest
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    ports: ["8786:8786", "8787:8787"]
    restart: unless-stopped
  worker:
    image: terrashade:latest
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1", "--resources", "GPU=1"]
    depends_on: [scheduler]
    volumes: ["store:/data"]
    deploy: {replicas: 2}
    restart: unless-stopped
  batch:
    image: terrashade:latest
    profiles: ["batch"]
    environment:
      DASK_SCHEDULER_ADDRESS: tcp://scheduler:8786
    volumes: ["store:/data"]
    depends_on: [scheduler, worker]
    command: ["terrashade", "--help"]
volumes:
  store: {}
