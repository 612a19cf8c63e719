"""``python -m wbc.keys DIR``: make the CurveZMQ key pairs of the chunk link.

Layout written into ``DIR`` (nothing is overwritten)::

    DIR/server.key, DIR/server.key_secret      the controller's pair (stays on the robot)
    DIR/client.key, DIR/client.key_secret      a policy box's pair (copy to that box, with
                                               DIR/server.key)
    DIR/authorized_clients/client.key          the public keys the controller lets in

``python -m wbc.serve --keys DIR`` reads ``server.key_secret`` and ``authorized_clients/``;
:class:`wbc.chunk_link.ChunkLinkClient` reads ``client.key_secret`` and ``server.key``.
``--client NAME`` adds another client pair (``NAME.key``...) and authorises it.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

__all__ = ["AUTHORIZED", "KeyFileError", "make_client", "make_keys"]

AUTHORIZED = "authorized_clients"


class KeyFileError(RuntimeError):
    """Key files missing, or about to be overwritten."""


def _pair(d: Path, name: str) -> None:
    import zmq.auth

    if (d / f"{name}.key").exists() or (d / f"{name}.key_secret").exists():
        raise KeyFileError(f"{d / name}.key already exists; refusing to overwrite a key")
    zmq.auth.create_certificates(str(d), name)
    (d / f"{name}.key_secret").chmod(0o600)


def make_client(d: Path, name: str = "client") -> Path:
    """Make the pair ``d/name.key[_secret]`` and authorise its public key; its secret's path."""
    d = Path(d)
    (d / AUTHORIZED).mkdir(parents=True, exist_ok=True)
    _pair(d, name)
    shutil.copyfile(d / f"{name}.key", d / AUTHORIZED / f"{name}.key")
    return d / f"{name}.key_secret"


def make_keys(d: Path) -> None:
    """Make the server pair and one client pair in ``d`` (see the module docstring).

    Raises:
        KeyFileError: if any of the files exists already.
    """
    d = Path(d)
    d.mkdir(parents=True, exist_ok=True)
    _pair(d, "server")
    make_client(d, "client")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wbc.keys", description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path, help="folder for the keys")
    ap.add_argument("--client", default=None, help="add (and authorise) one more client pair")
    args = ap.parse_args(argv)
    try:
        if args.client:
            p = make_client(args.dir, args.client)
            print(f"wrote {p} and authorised {args.dir / AUTHORIZED / (args.client + '.key')}")
        else:
            make_keys(args.dir)
            print(
                f"wrote {args.dir}/server.key[_secret] (controller), {args.dir}/client.key[_secret]"
                f" (policy side; give it server.key too) and {args.dir}/{AUTHORIZED}/client.key"
            )
    except KeyFileError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
