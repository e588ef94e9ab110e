apiVersion: apps/v1
kind: Deployment
metadata:
  name: hybridpf
spec:
  replicas: 2
  revisionHistoryLimit: 3
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  selector:
    matchLabels: {}
  template:
    metadata:
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # Longer than HYBRIDPF_DRAIN_TIMEOUT_S (30) + the preStop delay (5):
      # accepted requests finish before the kubelet sends SIGKILL.
      terminationGracePeriodSeconds: 45
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: hybridpf
          image: hybridpf:cpu
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          envFrom:
            - configMapRef:
                name: hybridpf-config
          env:
            - name: HYBRIDPF_HTTP
              value: 0.0.0.0:8080
            - name: HYBRIDPF_GRPC
              value: 0.0.0.0:50051
            # The jobs API's spool: its own volume, the quota below its size.
            # Jobs live on one replica (route /v1/jobs/{id} to the replica
            # that took the job, or run one replica for jobs) and survive a
            # container restart, not the pod's deletion (use a PVC for that).
            - name: HYBRIDPF_JOBS_DIR
              value: /var/lib/hybridpf/jobs
            - name: HYBRIDPF_JOBS_QUOTA_BYTES
              value: "7516192768"
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          # The service reports ready after one warm-up patch went through the
          # executor (a few seconds); startup allows a minute.
          startupProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            failureThreshold: 30
          # gRPC health of the Denoiser service: NOT_SERVING from the moment
          # SIGTERM starts the drain (the HTTP /readyz says the same).
          readinessProbe:
            grpc:
              port: 50051
              service: hybridpf.v1.Denoiser
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            # Endpoints controllers and load balancers take a few seconds to
            # drop a terminating pod; keep serving meanwhile, then SIGTERM drains.
            preStop:
              sleep:
                seconds: 5
          # Sizing (deploy/README.md, deploy/measure-memory.sh): 68 MiB idle;
          # peaks 332 MiB with one 50K-point request, 386 MiB with four at
          # once, 431 MiB with sixteen 10K, 396 MiB with one 500K. The executor's batch working set
          # dominates, not the queued clouds. CPU: one executor uses every
          # core it gets; 2 cores per replica.
          resources:
            requests:
              cpu: "2"
              memory: 512Mi
            limits:
              memory: 1536Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: jobs
              mountPath: /var/lib/hybridpf/jobs
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
        - name: jobs
          emptyDir:
            sizeLimit: 8Gi
