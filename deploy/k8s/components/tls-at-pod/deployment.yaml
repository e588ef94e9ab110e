apiVersion: apps/v1
kind: Deployment
metadata:
  name: hybridpf
spec:
  template:
    metadata:
      annotations:
        prometheus.io/scheme: https
    spec:
      containers:
        - name: hybridpf
          env:
            # `hybridpf health` (the image's HEALTHCHECK) reads the same
            # certificate and probes over TLS, trusting exactly it.
            - name: HYBRIDPF_TLS_CERT
              value: /etc/hybridpf/tls/tls.crt
            - name: HYBRIDPF_TLS_KEY
              value: /etc/hybridpf/tls/tls.key
            - name: HYBRIDPF_API_KEY_FILE
              value: /etc/hybridpf/keys/keys
          volumeMounts:
            - name: tls
              mountPath: /etc/hybridpf/tls
              readOnly: true
            - name: api-keys
              mountPath: /etc/hybridpf/keys
              readOnly: true
          # The kubelet's probes speak HTTPS without checking the
          # certificate; /healthz and /readyz need no key. Its gRPC probe
          # speaks plain text only, so readiness moves to /readyz (which
          # turns 503 when the drain starts, as gRPC health does).
          startupProbe:
            httpGet:
              path: /readyz
              port: http
              scheme: HTTPS
          readinessProbe:
            $patch: replace
            httpGet:
              path: /readyz
              port: http
              scheme: HTTPS
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
              scheme: HTTPS
      volumes:
        - name: tls
          secret:
            secretName: hybridpf-tls
            defaultMode: 0440
        - name: api-keys
          secret:
            secretName: hybridpf-api-keys
            defaultMode: 0440
