# A long-lived Ray 2.60 cluster on Kubernetes (KubeRay) to `ray job submit` tagrl runs to
# (docs/deploy.md), token authentication on, metrics on port 8080 of every pod (named
# `metrics`, scraped by deploy/kuberay/podmonitor.yaml). A job brings tagrl's dependencies at
# requirements.lock's versions in deploy/runtime-env.yaml (the image has Ray's own).
#   kubectl apply -f deploy/kuberay/raycluster.yaml
#   kubectl port-forward svc/tagrl-head-svc 8265:8265 &
#   export RAY_AUTH_TOKEN=$(kubectl get secret tagrl -o jsonpath='{.data.auth_token}' | base64 -d)
#   RAY_AUTH_MODE=token ray job submit --address http://127.0.0.1:8265 --working-dir . \
#       --runtime-env deploy/runtime-env.yaml -- \
#       python -m services.train_job --config configs/paper.yaml --set ray.placement_strategy=SPREAD
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: tagrl
  labels:
    app.kubernetes.io/name: tagrl
spec:
  rayVersion: "2.60.0"
  authOptions:
    mode: token
  headGroupSpec:
    rayStartParams:
      num-cpus: "0"
      dashboard-host: "0.0.0.0"
      metrics-export-port: "8080"
    template:
      metadata:
        labels:
          app.kubernetes.io/name: tagrl  # selected by podmonitor.yaml
      spec:
        containers:
          - name: ray-head
            image: rayproject/ray:2.60.0-py311-cpu
            resources:
              requests: {cpu: "4", memory: 8Gi}
              limits: {cpu: "4", memory: 8Gi}
            ports:
              - {containerPort: 6379, name: gcs-server}
              - {containerPort: 8265, name: dashboard}
              - {containerPort: 10001, name: client}
              - {containerPort: 8080, name: metrics}
  workerGroupSpecs:
    - groupName: rollout
      replicas: 2
      minReplicas: 1
      maxReplicas: 10
      rayStartParams:
        metrics-export-port: "8080"
      template:
        metadata:
          labels:
            app.kubernetes.io/name: tagrl  # selected by podmonitor.yaml
        spec:
          containers:
            - name: ray-worker
              image: rayproject/ray:2.60.0-py311-cpu
              resources:
                requests: {cpu: "4", memory: 8Gi}
                limits: {cpu: "4", memory: 8Gi}
              ports:
                - {containerPort: 8080, name: metrics}
