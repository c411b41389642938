# A wbumi suite as a Kubernetes Indexed Job: pod i runs slice i+1 of N (JOB_COMPLETION_INDEX),
# all writing to one shared volume; then the merge Job joins them.
#
#   kubectl apply -f docs/cluster/k8s-job.yaml            # the PVC and the shards
#   kubectl wait --for=condition=complete --timeout=4h job/wbumi-shards
#   kubectl apply -f docs/cluster/k8s-merge.yaml          # the merge
#
# Set completions, parallelism and WBUMI_SHARDS to the same N; the image is the repository's
# Dockerfile pushed to your registry. A pod restarted on failure continues its journal.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: wbumi-results
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 2Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: wbumi-shards
spec:
  completionMode: Indexed
  completions: 7
  parallelism: 7
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: registry.example.com/wbumi:latest
          command: ["/opt/wbumi/docs/cluster/shard.sh"]
          env:
            - { name: WBUMI_SUITE, value: "paper" }
            - { name: WBUMI_SHARDS, value: "7" }
            - { name: WBUMI_RESULTS, value: "/results" }
            - { name: WBUMI_THREADS, value: "2" }
          resources:
            requests: { cpu: "2", memory: 2Gi }
            limits: { cpu: "2", memory: 4Gi }
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: wbumi-results }
