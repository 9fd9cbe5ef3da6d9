"""An S3 endpoint on 127.0.0.1 (moto's server) for the tests that write runs to ``s3://``."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def s3_endpoint(bucket: str) -> Iterator[dict[str, str]]:
    """Start moto's S3 server with ``bucket``; yield the environment that reaches it (set in
    ``os.environ`` meanwhile, restored after). Needs ``moto[server]`` and ``s3fs``."""
    import s3fs
    from moto.server import ThreadedMotoServer

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    env = {
        "AWS_ACCESS_KEY_ID": "test",
        "AWS_SECRET_ACCESS_KEY": "test",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_ENDPOINT_URL": f"http://{host}:{port}",
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    s3fs.S3FileSystem.clear_instance_cache()
    # moto's state is per process: a bucket of its own, whatever another module made
    s3fs.S3FileSystem().makedirs(bucket, exist_ok=True)
    try:
        yield env
    finally:
        server.stop()
        s3fs.S3FileSystem.clear_instance_cache()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
