# The terrashade HTTP service: one replica per store (SQLite on a ReadWriteOnce volume).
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
kind: Service
metadata:
  name: terrashade
  labels: {app.kubernetes.io/name: terrashade}
spec:
  selector: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: service}
  ports: [{name: http, port: 80, targetPort: http}]
---
# The edge on ingress-nginx with the service's own bounds (deploy/nginx/nginx.conf is the same for
# plain nginx): bodies 64 MiB, 64 connections an address, bodies buffered at the edge. Heads within
# 10 s, 16 KiB, keep-alive 5 s are the controller's ConfigMap keys (deploy/README.md).
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: terrashade
  labels: {app.kubernetes.io/name: terrashade}
  annotations:
    nginx.ingress.kubernetes.io/proxy-body-size: "64m"
    nginx.ingress.kubernetes.io/limit-connections: "64"
    nginx.ingress.kubernetes.io/proxy-request-buffering: "on"
    nginx.ingress.kubernetes.io/proxy-read-timeout: "60"
    nginx.ingress.kubernetes.io/proxy-connect-timeout: "5"
spec:
  ingressClassName: nginx
  rules:
    - http:
        paths:
          - path: /
            pathType: Prefix
            backend: {service: {name: terrashade, port: {name: http}}}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: terrashade-store
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 20Gi}
