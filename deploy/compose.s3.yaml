# The S3 store variant: shards in a MinIO bucket, uploaded by the workers themselves; the
# coordinator keeps only its index (SQLite) on its volume. Layered over compose.yaml:
#   docker compose -f deploy/compose.yaml -f deploy/compose.s3.yaml up --scale worker=4
# deploy/s3.env holds the credentials, one KEY=VALUE a line:
#   MINIO_ROOT_USER=h2r  MINIO_ROOT_PASSWORD=...  AWS_ACCESS_KEY_ID=h2r  AWS_SECRET_ACCESS_KEY=...
# For AWS S3 drop the minio services and point AWS_ENDPOINT / AWS_REGION at your bucket.
x-s3-env: &s3-env
  AWS_ENDPOINT: http://minio:9000
  AWS_ALLOW_HTTP: "true"
  AWS_REGION: us-east-1
services:
  minio:
    image: minio/minio:latest
    command: ["server", "/data", "--console-address", ":9001"]
    env_file: [./s3.env]
    volumes: ["h2r-bucket:/data"]
    ports: ["9000:9000", "9001:9001"]
    restart: unless-stopped
  minio-bucket:
    image: minio/mc:latest
    depends_on: [minio]
    env_file: [./s3.env]
    entrypoint: ["sh", "-c", "mc alias set local http://minio:9000 \"$$MINIO_ROOT_USER\" \"$$MINIO_ROOT_PASSWORD\" && mc mb --ignore-existing local/h2r"]
  coordinator:
    command: ["coordinator", "--listen", "0.0.0.0:50051", "--data", "/data", "--store", "s3://h2r/demos", "--metrics", "0.0.0.0:9100", "--token-file", "/run/secrets/h2r_token"]
    environment: *s3-env
    env_file: [./s3.env]
    depends_on: [minio-bucket]
  worker:
    environment: *s3-env
    env_file: [./s3.env]
volumes:
  h2r-bucket: {}
