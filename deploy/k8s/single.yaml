# The terrashade HTTP service on one replica over SQLite (a ReadWriteOnce volume, `Recreate` updates):
#   kubectl apply -f deploy/k8s/service.yaml -f deploy/k8s/single.yaml
# For several replicas over PostgreSQL use replicated.yaml (and postgres.yaml) instead of this file.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: terrashade
  labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: service}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: service}
  template:
    metadata:
      labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: service}
    spec:
      securityContext: {runAsUser: 10001, runAsNonRoot: true, fsGroup: 10001}
      containers:
        - name: terrashade
          image: terrashade:latest
          args: ["terrashade", "serve"]
          ports: [{name: http, containerPort: 8000}]
          env:
            - {name: TERRASHADE_HOST, value: "0.0.0.0"}
            - {name: TERRASHADE_STORE, value: /data/terrashade.sqlite}
            - {name: TERRASHADE_COMPUTE_THREADS, value: "2"}
            - {name: TERRASHADE_CACHE_CONTROL, value: "public, max-age=60, must-revalidate"}
            - name: TERRASHADE_WRITE_TOKEN
              valueFrom: {secretKeyRef: {name: terrashade, key: write-token}}
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 10
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            initialDelaySeconds: 60
            periodSeconds: 30
          startupProbe:
            httpGet: {path: /readyz, port: http}
            failureThreshold: 30
            periodSeconds: 5
          volumeMounts: [{name: store, mountPath: /data}]
      volumes:
        - name: store
          persistentVolumeClaim: {claimName: terrashade-store}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: terrashade-store
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 20Gi}
