# One address for every replica. WebSocket sessions are long-lived TCP connections: any L4 balancer (this
# Service) or a WebSocket-capable ingress works; no stickiness is needed (a session lives on one connection).
apiVersion: v1
kind: Service
metadata:
  name: adamesh-serve
  labels: {app: adamesh-serve}
spec:
  selector: {app: adamesh-serve}
  ports:
    - {name: http, port: 80, targetPort: http}
