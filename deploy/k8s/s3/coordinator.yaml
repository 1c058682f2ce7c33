# The coordinator with an S3 store: one replica; its volume holds only the SQLite index (the
# shards go to the bucket named in the h2r-s3 Secret, see store.yaml), and a Service.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: h2r-coordinator
spec:
  serviceName: h2r-coordinator
  replicas: 1
  selector:
    matchLabels: { app: h2r-coordinator }
  template:
    metadata:
      labels: { app: h2r-coordinator }
    spec:
      containers:
        - name: coordinator
          image: h2r:latest
          args: ["coordinator", "--listen", "0.0.0.0:50051", "--data", "/data", "--store", "$(H2R_STORE)", "--metrics", "0.0.0.0:9100", "--token-file", "/secrets/token"]
          env:
            - name: H2R_STORE
              valueFrom: { secretKeyRef: { name: h2r-s3, key: H2R_STORE } }
          envFrom:
            - secretRef: { name: h2r-s3 }
          ports:
            - { name: grpc, containerPort: 50051 }
            - { name: metrics, containerPort: 9100 }
          readinessProbe:
            tcpSocket: { port: grpc }
          volumeMounts:
            - { name: data, mountPath: /data }
            - { name: token, mountPath: /secrets, readOnly: true }
      volumes:
        - name: token
          secret: { secretName: h2r-token }
  volumeClaimTemplates:
    - metadata: { name: data }
      spec:
        accessModes: ["ReadWriteOnce"]
        resources: { requests: { storage: 20Gi } }
---
apiVersion: v1
kind: Service
metadata:
  name: h2r-coordinator
spec:
  selector: { app: h2r-coordinator }
  ports:
    - { name: grpc, port: 50051, targetPort: grpc }
    - { name: metrics, port: 9100, targetPort: metrics }
