# One GPU per replica (the wgpu executor on Vulkan through the NVIDIA container
# toolkit); batches are larger and may wait a few ms to fill.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
components:
  - ../../components/keda
images:
  - name: hybridpf
    newName: hybridpf
    newTag: wgpu
patches:
  - target:
      kind: Deployment
      name: hybridpf
    patch: |-
      - op: add
        path: /spec/template/spec/containers/0/env/-
        value: {name: HYBRIDPF_BACKEND, value: wgpu}
      - op: add
        path: /spec/template/spec/containers/0/env/-
        value: {name: HYBRIDPF_MAX_BATCH_PATCHES, value: "64"}
      - op: add
        path: /spec/template/spec/containers/0/env/-
        value: {name: HYBRIDPF_MAX_WAIT_MS, value: "5"}
      - op: add
        path: /spec/template/spec/containers/0/env/-
        value: {name: NVIDIA_DRIVER_CAPABILITIES, value: "compute,utility,graphics"}
      - op: replace
        path: /spec/template/spec/containers/0/resources
        value:
          requests: {cpu: "2", memory: 4Gi, nvidia.com/gpu: "1"}
          limits: {memory: 8Gi, nvidia.com/gpu: "1"}
      - op: add
        path: /spec/template/spec/tolerations
        value:
          - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
  - target:
      kind: ConfigMap
      name: hybridpf-config
    patch: |-
      - op: replace
        path: /data/HYBRIDPF_QUEUE_CAPACITY_PATCHES
        value: "8192"
