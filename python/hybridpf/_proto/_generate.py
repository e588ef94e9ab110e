"""Regenerates the gRPC stubs in this folder from the repository's proto.

    python -m hybridpf._proto._generate [PROTO_ROOT [OUT_DIR]]

PROTO_ROOT defaults to ``proto`` (run from the repository root), OUT_DIR to
this folder. Needs ``pip install grpcio-tools``. The stubs are written flat
(``denoise_pb2.py``, ``denoise_pb2.pyi``, ``denoise_pb2_grpc.py``) with the
generated absolute import made package-relative.
"""

from __future__ import annotations

import os
import re
import sys
import tempfile

PROTO = "hybridpf/v1/denoise.proto"
FILES = ("denoise_pb2.py", "denoise_pb2.pyi", "denoise_pb2_grpc.py")


def generate(proto_root: str, out_dir: str) -> list:
    """Runs grpc_tools.protoc on ``proto_root/hybridpf/v1/denoise.proto`` and
    writes the three stub files into ``out_dir``; returns their paths."""
    from grpc_tools import protoc

    with tempfile.TemporaryDirectory() as tmp:
        args = [
            "grpc_tools.protoc",
            f"-I{proto_root}",
            f"--python_out={tmp}",
            f"--pyi_out={tmp}",
            f"--grpc_python_out={tmp}",
            os.path.join(proto_root, PROTO),
        ]
        if protoc.main(args) != 0:
            raise RuntimeError(f"protoc failed on {os.path.join(proto_root, PROTO)}")
        written = []
        for name in FILES:
            with open(os.path.join(tmp, "hybridpf", "v1", name), encoding="utf-8") as f:
                text = f.read()
            text = re.sub(
                r"^from hybridpf\.v1 import denoise_pb2 as ",
                "from . import denoise_pb2 as ",
                text,
                flags=re.M,
            )
            path = os.path.join(out_dir, name)
            with open(path, "w", encoding="utf-8", newline="\n") as f:
                f.write(text)
            written.append(path)
        return written


if __name__ == "__main__":
    root = sys.argv[1] if len(sys.argv) > 1 else "proto"
    out = sys.argv[2] if len(sys.argv) > 2 else os.path.dirname(os.path.abspath(__file__))
    for p in generate(root, out):
        print(p)
