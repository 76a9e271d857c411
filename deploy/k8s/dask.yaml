# Dask for batch pyramids: a scheduler and GPU workers (one OpenCL context each).
#   terrashade tiles DEM.tif --zoom 8-13 -o out.pmtiles --scheduler tcp://terrashade-dask:8786
apiVersion: apps/v1
kind: Deployment
metadata:
  name: terrashade-dask-scheduler
  labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: dask-scheduler}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: dask-scheduler}
  template:
    metadata:
      labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: dask-scheduler}
    spec:
      containers:
        - name: scheduler
          image: terrashade:latest
          args: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
          ports: [{name: comm, containerPort: 8786}, {name: dashboard, containerPort: 8787}]
          readinessProbe:
            tcpSocket: {port: comm}
            periodSeconds: 10
          resources:
            requests: {cpu: 500m, memory: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: terrashade-dask
spec:
  selector: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: dask-scheduler}
  ports:
    - {name: comm, port: 8786, targetPort: comm}
    - {name: dashboard, port: 8787, targetPort: dashboard}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: terrashade-dask-worker
  labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: dask-worker}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: dask-worker}
  template:
    metadata:
      labels: {app.kubernetes.io/name: terrashade, app.kubernetes.io/component: dask-worker}
    spec:
      containers:
        - name: worker
          image: terrashade:gpu
          args: ["dask", "worker", "tcp://terrashade-dask:8786", "--nthreads", "1", "--resources", "GPU=1",
                 "--memory-limit", "8GiB"]
          resources:
            requests: {cpu: "2", memory: 8Gi}
            limits: {nvidia.com/gpu: 1, memory: 10Gi}
          volumeMounts: [{name: data, mountPath: /data}]
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: terrashade-batch-data}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: terrashade-batch-data
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests: {storage: 100Gi}
