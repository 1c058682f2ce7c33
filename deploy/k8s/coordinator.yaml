# The coordinator: one replica with its data volume (SQLite index + shards), and a Service.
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
          args: ["coordinator", "--listen", "0.0.0.0:50051", "--data", "/data", "--metrics", "0.0.0.0:9100", "--token-file", "/secrets/token"]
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
        resources: { requests: { storage: 500Gi } }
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
