# The S3 store variant: the bucket's URL and credentials in a Secret that the coordinator and
# the workers read as environment variables. Apply with coordinator.yaml and worker.yaml from
# this directory (they replace ../coordinator.yaml and ../worker.yaml):
#   kubectl create secret generic h2r-s3 --from-literal=AWS_ACCESS_KEY_ID=... \
#     --from-literal=AWS_SECRET_ACCESS_KEY=... --from-literal=AWS_REGION=us-east-1 \
#     --from-literal=AWS_ENDPOINT=https://s3.example.com --from-literal=H2R_STORE=s3://bucket/demos
# (or apply the template below after filling it in). On EKS an IAM role for the service
# account replaces the keys.
apiVersion: v1
kind: Secret
metadata:
  name: h2r-s3
type: Opaque
stringData:
  H2R_STORE: s3://h2r/demos
  AWS_REGION: us-east-1
  AWS_ENDPOINT: http://minio.storage.svc:9000
  AWS_ALLOW_HTTP: "true"
  AWS_ACCESS_KEY_ID: REPLACE_ME
  AWS_SECRET_ACCESS_KEY: REPLACE_ME
