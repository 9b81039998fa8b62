"""One module per `nsf` verb (see nsf/cli.py)."""
