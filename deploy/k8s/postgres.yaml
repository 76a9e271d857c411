# PostgreSQL for the replicated store, as a StatefulSet with its own volume (or use an external database
# and put its URL in the Secret `terrashade-db`). The Secret is made by hand, never committed:
#   kubectl create secret generic terrashade-db --from-literal=password=... \
#       --from-literal=url=postgresql://terrashade@terrashade-db:5432/terrashade
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: terrashade-db
  labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: database}
spec:
  serviceName: terrashade-db
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: database}
  template:
    metadata:
      labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: database}
    spec:
      containers:
        - name: postgres
          image: postgres:16-alpine
          ports: [{name: postgres, containerPort: 5432}]
          env:
            - {name: POSTGRES_USER, value: terrashade}
            - {name: POSTGRES_DB, value: terrashade}
            - {name: PGDATA, value: /var/lib/postgresql/data/pgdata}
            - name: POSTGRES_PASSWORD
              valueFrom: {secretKeyRef: {name: terrashade-db, key: password}}
          readinessProbe:
            exec: {command: ["pg_isready", "-U", "terrashade", "-d", "terrashade"]}
            periodSeconds: 5
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "2", memory: 4Gi}
          volumeMounts: [{name: data, mountPath: /var/lib/postgresql/data}]
  volumeClaimTemplates:
    - metadata: {name: data}
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 50Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: terrashade-db
  labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: database}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: database}
  ports: [{name: postgres, port: 5432, targetPort: postgres}]
