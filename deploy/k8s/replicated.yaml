# The terrashade HTTP service on several replicas over one PostgreSQL store (deploy/k8s/postgres.yaml, or
# an external database): the store's URL comes from the Secret `terrashade-db` (key `url`, e.g.
# postgresql://terrashade@terrashade-db:5432/terrashade) and its password from the same Secret (key
# `password`, as PGPASSWORD); readiness is 503 while the database does not answer.
#   kubectl apply -f deploy/k8s/postgres.yaml -f deploy/k8s/replicated.yaml -f deploy/k8s/service.yaml
apiVersion: apps/v1
kind: Deployment
metadata:
  name: terrashade
  labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: service}
spec:
  replicas: 2
  strategy: {type: RollingUpdate, rollingUpdate: {maxUnavailable: 0, maxSurge: 1}}
  selector:
    matchLabels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: service}
  template:
    metadata:
      labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: service}
    spec:
      securityContext: {runAsUser: 10001, runAsNonRoot: true}
      initContainers:
        - name: migrate  # the schema, once (under an advisory lock: replicas may start together)
          image: terrashade:latest
          args: ["terrashade", "db", "upgrade"]
          env:
            - name: TERRASHADE_STORE
              valueFrom: {secretKeyRef: {name: terrashade-db, key: url}}
            - name: PGPASSWORD
              valueFrom: {secretKeyRef: {name: terrashade-db, key: password}}
      containers:
        - name: terrashade
          image: terrashade:latest
          args: ["terrashade", "serve", "--no-demo"]
          ports: [{name: http, containerPort: 8000}]
          env:
            - {name: TERRASHADE_HOST, value: "0.0.0.0"}
            - name: TERRASHADE_STORE
              valueFrom: {secretKeyRef: {name: terrashade-db, key: url}}
            - name: PGPASSWORD
              valueFrom: {secretKeyRef: {name: terrashade-db, key: password}}
            - {name: TERRASHADE_PG_POOL, value: "8"}
            - {name: TERRASHADE_COMPUTE_THREADS, value: "2"}
            - {name: TERRASHADE_CACHE_CONTROL, value: "public, max-age=60, must-revalidate"}
            - name: TERRASHADE_WRITE_TOKEN
              valueFrom: {secretKeyRef: {name: terrashade, key: write-token}}
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            initialDelaySeconds: 60
            periodSeconds: 30
          startupProbe:
            httpGet: {path: /readyz, port: http}
            failureThreshold: 30
            periodSeconds: 5
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: terrashade
spec:
  minAvailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: service}
