"""fsspec storage options on the command line: ``--storage-option KEY=VALUE``, repeatable.

They are the keyword arguments of the URL's fsspec filesystem (for ``s3://`` those of
``s3fs.S3FileSystem``: ``endpoint_url``, ``key``, ``secret``, ``anon``, ``client_kwargs``...),
the same dict as ``buffer.storage_options`` in a job config. VALUE is read with YAML rules
(``anon=true`` is a bool, ``client_kwargs={region_name: eu-west-1}`` a dict). Without them
s3fs finds credentials and the endpoint the usual way (``AWS_ACCESS_KEY_ID``,
``AWS_SECRET_ACCESS_KEY``, ``AWS_ENDPOINT_URL``, ``~/.aws/``).
"""
from __future__ import annotations

import argparse

import yaml

from common.config import load_yaml


def parse_option(text: str) -> tuple[str, object]:
    """An argparse type: 'KEY=VALUE' -> (key, value parsed as YAML)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=VALUE, e.g. endpoint_url=http://127.0.0.1:9000")
    try:
        return key.strip(), load_yaml(value)
    except yaml.YAMLError:
        raise argparse.ArgumentTypeError(f"{text!r}: the value is not valid YAML; quote it") from None


def add_argument(parser) -> None:
    """Add ``--storage-option KEY=VALUE`` (collected into ``args.storage_options``, a list)."""
    parser.add_argument("--storage-option", dest="storage_options", type=parse_option, action="append", default=[],
                        metavar="KEY=VALUE",
                        help="fsspec storage option of an URL's filesystem, repeatable (s3://: endpoint_url, key, "
                             "secret, anon...; values read as YAML); AWS_* variables are used without it")


def options(args) -> dict:
    """The storage options dict of parsed args (the last value of a repeated key wins)."""
    return dict(getattr(args, "storage_options", None) or [])
