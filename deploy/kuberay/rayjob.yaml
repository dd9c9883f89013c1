# tagrl on Kubernetes as a KubeRay RayJob (docs/deploy.md): KubeRay creates a Ray 2.60 cluster
# (a head and a group of CPU workers) with token authentication on, submits
#   python -m services.train_job --config configs/paper.yaml --auto-resume
# to it (a retry after a failure continues from the run's last good checkpoint), and deletes
# the cluster when the job has finished.
#   kubectl apply -f deploy/kuberay/rayjob.yaml
#   kubectl logs -f job/tagrl-paper          # the submitter: progress, then the JSON summary
# The code reaches the cluster as the runtime env's working_dir: a zip of this repository at a
# URI the pods can read -- replace the one below with yours (a release or branch archive of
# your repository, or `git archive --format zip -o tagrl.zip HEAD` uploaded to S3 / GCS).
# Checkpoints, metrics.jsonl and eval.jsonl go to run.out_dir on the head, a volume here.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: tagrl-paper
  labels:
    app.kubernetes.io/name: tagrl
spec:
  entrypoint: >-
    python -m services.train_job --config configs/paper.yaml
    --set run.out_dir=/home/ray/runs/paper --auto-resume
  runtimeEnvYAML: |
    working_dir: "https://github.com/YOUR-ORG/tagrl/archive/refs/heads/main.zip"
    pip:
      packages:
        - torch==2.13.0
        - numba>=0.60
        - pyyaml>=6.0
      pip_install_options:
        - --extra-index-url
        - https://download.pytorch.org/whl/cpu
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 3600
  backoffLimit: 2  # a failed job is retried: --auto-resume continues from its checkpoint
  rayClusterSpec:
    rayVersion: "2.60.0"
    authOptions:
      mode: token  # KubeRay makes a Secret with a token and sets RAY_AUTH_MODE/TOKEN everywhere
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"  # the learner (the driver) runs here; rollout actors go to the workers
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
              volumeMounts:
                - {name: runs, mountPath: /home/ray/runs}
          volumes:
            - name: runs
              persistentVolumeClaim:
                claimName: tagrl-runs  # kubectl create a PVC of this name first (docs/deploy.md)
    workerGroupSpecs:
      - groupName: rollout
        replicas: 5  # one node per time-offset group of configs/paper.yaml (G = 5)
        minReplicas: 5
        maxReplicas: 5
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
                  requests: {cpu: "2", memory: 4Gi}
                  limits: {cpu: "2", memory: 4Gi}
                ports:
                  - {containerPort: 8080, name: metrics}
