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
        # begin: the lock's runtime pins (make lock)
        - absl-py==2.5.1
        - aiohappyeyeballs==2.7.1
        - aiohttp==3.14.5
        - aiohttp-cors==0.8.1
        - aiosignal==1.4.0
        - annotated-types==0.8.0
        - attrs==26.1.0
        - certifi==2026.10.19.post1
        - cffi==2.1.1
        - charset-normalizer==3.5.3
        - click==8.5.1
        - cloudpickle==3.1.3
        - colorful==0.5.8
        - contourpy==1.3.3
        - cryptography==51.0.1
        - cycler==0.12.1
        - distlib==0.4.5
        - dm-tree==0.1.10
        - farama-notifications==0.0.6
        - filelock==4.6.1
        - fonttools==4.69.1
        - frozenlist==1.8.0
        - fsspec==2026.9.0
        - google-api-core==2.46.1
        - google-auth==2.63.6
        - googleapis-common-protos==1.76.0
        - grpcio==1.86.0
        - grpcio-health-checking==1.86.0
        - grpcio-reflection==1.85.1
        - gymnasium==1.2.2
        - idna==3.22
        - jinja2==3.1.6
        - jsonschema==4.26.0
        - jsonschema-specifications==2025.9.1
        - kiwisolver==1.5.1
        - llvmlite==0.50.0
        - lz4==4.4.5
        - markupsafe==3.0.4
        - matplotlib==3.11.2
        - mpmath==1.3.0
        - msgpack==1.2.4
        - multidict==7.2.1
        - networkx==3.6.1
        - numba==0.68.1
        - numpy==2.4.6
        - opencensus==0.11.4
        - opencensus-context==0.1.3
        - opentelemetry-api==1.45.3
        - opentelemetry-exporter-prometheus==0.66b2
        - opentelemetry-proto==1.46.1
        - opentelemetry-sdk==1.45.3
        - opentelemetry-semantic-conventions==0.66b3
        - ormsgpack==1.13.1
        - packaging==26.4
        - pandas==3.1.2
        - pillow==13.0.0
        - platformdirs==4.14.10
        - prometheus-client==0.26.0
        - propcache==0.5.4
        - proto-plus==1.29.0
        - protobuf==7.37.0
        - py-spy==0.4.4
        - pyarrow==26.0.1
        - pyasn1==0.6.5
        - pyasn1-modules==0.4.2
        - pycparser==3.12
        - pydantic==2.14.4
        - pydantic-core==2.50.5
        - pyparsing==3.3.3
        - python-dateutil==4.0.0
        - python-discovery==1.9.12
        - pyyaml==6.0.5
        - ray==2.60.0
        - referencing==0.37.0
        - requests==2.34.2
        - rpds-py==2026.9.1
        - scipy==1.17.1
        - setuptools==84.2.1
        - six==1.17.0
        - smart-open==10.0.4
        - sympy==1.14.0
        - tensorboardx==2.6.5
        - torch==2.13.0+cpu
        - typing-extensions==4.16.0
        - typing-inspection==0.4.5
        - tzdata==2026.6
        - urllib3==2.8.0
        - virtualenv==21.17.5
        - wrapt==2.5.2
        - yarl==1.25.1
        # end: the lock's runtime pins
      pip_install_options: [--extra-index-url, https://download.pytorch.org/whl/cpu]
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
      # Data-parallel learners (docs/service.md): for ray.num_learners N, N - 1 pods here and
      #   --set ray.num_learners=N --set ray.learner_num_cpus=4
      # on the entrypoint. The learner group's placement group is made before the rollout
      # actors', so its 4-CPU bundles take these pods; learner 0 is the driver on the head.
      - groupName: learner
        replicas: 0
        minReplicas: 0
        maxReplicas: 0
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
