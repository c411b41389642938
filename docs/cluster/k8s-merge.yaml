# Joins the shards of docs/cluster/k8s-job.yaml into /results/merged (apply after that Job completes).
apiVersion: batch/v1
kind: Job
metadata:
  name: wbumi-merge
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: registry.example.com/wbumi:latest
          command: ["/opt/wbumi/docs/cluster/merge.sh"]
          env:
            - { name: WBUMI_SHARDS, value: "7" }
            - { name: WBUMI_RESULTS, value: "/results" }
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: wbumi-results }
