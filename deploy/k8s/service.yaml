# The Service and the Ingress of the terrashade replicas, whichever Deployment runs them (single.yaml:
# one replica over SQLite; replicated.yaml: several over PostgreSQL).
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
