# adamesh serve: independent sessions, so replicas sit behind any WebSocket-capable load balancer.
# Each pod runs up to 8 sessions on 2 cores (README: load test); readiness turns false while the pod is at
# capacity or draining, so the Service sends new sessions elsewhere. SIGTERM drains: running sessions finish
# (up to --drain-seconds, below terminationGracePeriodSeconds), new ones are refused with close 1013.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: adamesh-serve
  labels: {app: adamesh-serve}
spec:
  replicas: 2
  selector:
    matchLabels: {app: adamesh-serve}
  template:
    metadata:
      labels: {app: adamesh-serve}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8750"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 330
      containers:
        - name: adamesh
          image: adamesh-serve:latest
          args: ["--capacity", "8", "--lookahead-ms", "40", "--drain-seconds", "300"]
          ports:
            - {name: http, containerPort: 8750}
          env:
            - name: ADAMESH_SERVE_TOKEN
              valueFrom:
                secretKeyRef: {name: adamesh-serve, key: token}
          resources:
            requests: {cpu: "2", memory: 1536Mi}
            limits: {cpu: "2", memory: 2Gi}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            failureThreshold: 1
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            initialDelaySeconds: 10
            periodSeconds: 10
          startupProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 2
            failureThreshold: 60
