"""Python stubs of proto/hybridpf/v1/denoise.proto (the gRPC API), generated
by grpcio-tools; regenerate with ``python -m hybridpf._proto._generate``
from the repository root (``python/tests/test_client.py`` checks that they
match the proto). Imported only by the client's gRPC transport, so that
``hybridpf`` works without ``grpcio`` and ``protobuf``."""
