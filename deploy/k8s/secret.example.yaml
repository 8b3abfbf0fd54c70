# The bearer token clients present (Authorization: Bearer T, or ?token=T from a browser). Make your own:
#   kubectl create secret generic adamesh-serve --from-literal=token="$(openssl rand -hex 24)"
apiVersion: v1
kind: Secret
metadata:
  name: adamesh-serve
type: Opaque
stringData:
  token: replace-me
