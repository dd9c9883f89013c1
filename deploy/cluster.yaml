# Ray cluster launcher (`ray up deploy/cluster.yaml`) for machines you own: the `local`
# provider starts Ray over SSH on the listed hosts (docs/deploy.md; notes there for a cloud
# provider). Replace the addresses (documentation range here) and the SSH user and key.
# Token authentication on: the token of this machine (`ray get-auth-token --generate`) is
# copied to every node and RAY_AUTH_MODE=token is set where Ray starts.
#   ray get-auth-token --generate > /dev/null
#   RAY_AUTH_MODE=token ray up deploy/cluster.yaml
#   RAY_AUTH_MODE=token ray job submit --address http://127.0.0.1:8265 --working-dir . -- \
#       python -m services.train_job --config configs/paper.yaml --set ray.placement_strategy=SPREAD
#   (with `ray dashboard deploy/cluster.yaml` forwarding port 8265 of the head)
cluster_name: tagrl

provider:
  type: local
  head_ip: 198.51.100.10
  worker_ips: [198.51.100.11, 198.51.100.12, 198.51.100.13, 198.51.100.14, 198.51.100.15]

auth:
  ssh_user: ubuntu
  ssh_private_key: ~/.ssh/id_ed25519

max_workers: 5
upscaling_speed: 1.0
idle_timeout_minutes: 5

# requirements.lock (run `ray up` from the repository root) goes to every node, so Ray, its
# metrics agent and the job run the versions the tests ran. It was resolved for Python 3.11 on
# x86_64 Linux: the nodes' python3 must be 3.11.
file_mounts:
  ~/.ray/auth_token: ~/.ray/auth_token
  ~/tagrl-requirements.lock: requirements.lock

setup_commands:
  - python3 -m venv ~/tagrl-venv
  - >-
    ~/tagrl-venv/bin/pip install -q -c ~/tagrl-requirements.lock pip setuptools
    && ~/tagrl-venv/bin/pip install -q -r ~/tagrl-requirements.lock
    --extra-index-url https://download.pytorch.org/whl/cpu

head_start_ray_commands:
  - ~/tagrl-venv/bin/ray stop
  - >-
    ulimit -n 65536; RAY_AUTH_MODE=token ~/tagrl-venv/bin/ray start --head
    --port=6379 --dashboard-host=127.0.0.1 --metrics-export-port=8080
    --autoscaling-config=~/ray_bootstrap_config.yaml

worker_start_ray_commands:
  - ~/tagrl-venv/bin/ray stop
  - >-
    RAY_AUTH_MODE=token ~/tagrl-venv/bin/ray start --address=$RAY_HEAD_IP:6379
    --metrics-export-port=8080
