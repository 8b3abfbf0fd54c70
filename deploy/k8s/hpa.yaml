# Scales on sessions per pod (the adamesh_serve_sessions gauge of /metrics), through a custom-metrics adapter
# (e.g. prometheus-adapter exposing it as the pods metric "adamesh_serve_sessions"). Target 6 of the 8 a pod
# admits, so new sessions find room while a new pod starts (~10 s: image pull aside, model load ~1-2 s).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: adamesh-serve
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: adamesh-serve
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Pods
      pods:
        metric:
          name: adamesh_serve_sessions
        target:
          type: AverageValue
          averageValue: "6"
  behavior:
    scaleDown:
      # Scaling down drains sessions (up to 5 min): go slowly.
      stabilizationWindowSeconds: 600
      policies:
        - {type: Pods, value: 1, periodSeconds: 120}
