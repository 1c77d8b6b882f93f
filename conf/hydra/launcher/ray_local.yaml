# Ray on this machine only: a local Ray bound to loopback, no dashboard (hydra-ray-launcher).
# For a cluster, use hydra/launcher=ray with hydra.launcher.ray.init.address=<head>:6379.
defaults:
  - ray

ray:
  init:
    address: null
    _node_ip_address: 127.0.0.1
    include_dashboard: false
  remote:
    num_cpus: 1
