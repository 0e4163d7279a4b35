# The BFM service on an existing Ray cluster: `serve run deploy/ray/serve.yaml` (here, in the foreground) or
# `serve deploy deploy/ray/serve.yaml` (to the cluster at RAY_ADDRESS / the dashboard, in the background).
# Every node that may run a replica needs the project installed (pip install -e '.[ray]') and the checkpoint
# at `checkpoint` (relative paths are relative to the replica's working directory).
proxy_location: EveryNode
http_options:
  host: 0.0.0.0
  port: 8000
applications:
  - name: bfm
    route_prefix: /
    import_path: service.engines.ray_serve:build_application
    # Settings fields (see service/settings.py); the API key belongs in the environment: BFM_API_KEY in
    # runtime_env.env_vars below, or the nodes' environment. Each replica's rollout workers and bulk
    # inference are Ray actors of rollout_actor_cpus / bulk_actor_cpus each, placed anywhere (bulk_actors 0
    # keeps inference in the replica): 2 replicas x (1 + 2 x 1 + 1 x 1) = 8 CPUs in all.
    args:
      checkpoint: checkpoints/default
      rollout_workers: 2
      rollout_actor_cpus: 1.0
      bulk_actors: 1
      bulk_actor_cpus: 1.0
      act_batch_window_ms: 1.0
    runtime_env:
      env_vars:
        RAY_USAGE_STATS_ENABLED: "0"
    deployments:
      - name: BFMService
        num_replicas: 2
        max_ongoing_requests: 256
        ray_actor_options:
          num_cpus: 1
