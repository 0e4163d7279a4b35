# KubeRay: the same Serve config as deploy/ray/serve.yaml, run by a RayService (kubectl apply -f this file).
# The image must hold the project with the ray extra and the checkpoint: the repository's Dockerfile does (its
# `make setup` installs '.[dev,ray]'). The head runs Serve's controller and a proxy; the workers hold replicas.
# CPUs: 2 replicas x (1 + 2 rollout actors + 1 bulk actor) = 8: the head's 2 and the two workers' 3 each.
apiVersion: ray.io/v1
kind: RayService
metadata:
  name: bfm
spec:
  serveConfigV2: |
    applications:
      - name: bfm
        route_prefix: /
        import_path: service.engines.ray_serve:build_application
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
  rayClusterConfig:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        dashboard-host: 0.0.0.0
      template:
        spec:
          containers:
            - name: ray-head
              image: bfm-service:ray
              workingDir: /app
              resources:
                limits: {cpu: "2", memory: 4Gi}
                requests: {cpu: "2", memory: 4Gi}
              ports:
                - {containerPort: 6379, name: gcs-server}
                - {containerPort: 8265, name: dashboard}
                - {containerPort: 10001, name: client}
                - {containerPort: 8000, name: serve}
    workerGroupSpecs:
      - groupName: replicas
        replicas: 2
        minReplicas: 1
        maxReplicas: 8
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: bfm-service:ray
                workingDir: /app
                resources:
                  limits: {cpu: "3", memory: 4Gi}
                  requests: {cpu: "3", memory: 4Gi}
