# Workers with an S3 store: each uploads its shards to the bucket with the h2r-s3 Secret's
# credentials (see store.yaml); scaled by hand or by the autoscaler below.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: h2r-worker
spec:
  replicas: 4
  selector:
    matchLabels: { app: h2r-worker }
  template:
    metadata:
      labels: { app: h2r-worker }
    spec:
      # SIGTERM: the worker finishes the unit in hand (or its lease expires and is redone).
      terminationGracePeriodSeconds: 600
      containers:
        - name: worker
          image: h2r:latest
          args: ["worker", "--coordinator", "h2r-coordinator:50051", "--token-file", "/secrets/token"]
          envFrom:
            - secretRef: { name: h2r-s3 }
          resources:
            requests: { cpu: "2", memory: 1Gi }
            limits: { memory: 2Gi }
          volumeMounts:
            - { name: token, mountPath: /secrets, readOnly: true }
      volumes:
        - name: token
          secret: { secretName: h2r-token }
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: h2r-worker
spec:
  scaleTargetRef: { apiVersion: apps/v1, kind: Deployment, name: h2r-worker }
  minReplicas: 1
  maxReplicas: 200
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: { type: Utilization, averageUtilization: 80 }
