# One coordinator and any number of workers:
#   docker compose -f deploy/compose.yaml up --scale worker=4
#   docker compose -f deploy/compose.yaml run --rm admin campaign create --coordinator coordinator:50051 --name c1 --seeds 0..100000
services:
  coordinator:
    build: { context: .., dockerfile: deploy/Dockerfile }
    image: h2r
    command: ["coordinator", "--listen", "0.0.0.0:50051", "--data", "/data", "--metrics", "0.0.0.0:9100", "--token-file", "/run/secrets/h2r_token"]
    volumes: ["h2r-data:/data"]
    ports: ["50051:50051", "9100:9100"]
    secrets: [h2r_token]
    restart: unless-stopped
  worker:
    image: h2r
    command: ["worker", "--coordinator", "coordinator:50051", "--token-file", "/run/secrets/h2r_token"]
    depends_on: [coordinator]
    secrets: [h2r_token]
    restart: unless-stopped
    stop_grace_period: 10m
  admin:
    image: h2r
    profiles: ["admin"]
    secrets: [h2r_token]
volumes:
  h2r-data: {}
secrets:
  h2r_token:
    file: ./token
