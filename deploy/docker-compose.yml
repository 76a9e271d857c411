# terrashade: two service replicas over one PostgreSQL store, nginx in front (the service's bounds and a
# cache that honours its ETags), a Dask scheduler and workers for batch pyramids.
#   TERRASHADE_WRITE_TOKEN=... POSTGRES_PASSWORD=... docker compose -f deploy/docker-compose.yml up --build
#       (tiles and API on http://localhost:8080)
#   docker compose -f deploy/docker-compose.yml run --rm batch \
#       terrashade tiles /data/dem.tif --zoom 8-13 -o /data/out.pmtiles --scheduler tcp://scheduler:8786
name: terrashade
x-store: &store
  TERRASHADE_STORE: postgresql://terrashade@db:5432/terrashade
  PGPASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
services:
  db:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: terrashade
      POSTGRES_DB: terrashade
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes: ["db:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "terrashade", "-d", "terrashade"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped
  migrate:
    # the schema, once, before the replicas start (they would apply it too, under an advisory lock)
    image: terrashade:latest
    environment: *store
    command: ["terrashade", "db", "upgrade"]
    depends_on: {db: {condition: service_healthy}}
    restart: "no"
  service:
    build: {context: .., dockerfile: deploy/Dockerfile}
    image: terrashade:latest
    expose: ["8000"]
    environment:
      <<: *store
      TERRASHADE_WRITE_TOKEN: ${TERRASHADE_WRITE_TOKEN:?set TERRASHADE_WRITE_TOKEN}
      TERRASHADE_CORS_ORIGINS: '["*"]'
      TERRASHADE_COMPUTE_THREADS: "2"
      # the proxy keeps a tile 1 s, then asks again with its ETag (a 304 costs no render): a moved blocker
      # shows within a second through the cache
      TERRASHADE_CACHE_CONTROL: "public, max-age=1, must-revalidate"
    depends_on: {migrate: {condition: service_completed_successfully}}
    deploy: {replicas: 2}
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
      <<: *store
      DASK_SCHEDULER_ADDRESS: tcp://scheduler:8786
    volumes: ["store:/data"]
    depends_on: [scheduler, worker]
    command: ["terrashade", "--help"]
volumes:
  store: {}
  db: {}
