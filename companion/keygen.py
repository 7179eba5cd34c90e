"""Write a MAVLink 2 signing key file (32 bytes as hex, mode 0600) for --signing-key.

``adrc-sitl keygen PATH`` writes a random key; ``--passphrase TEXT`` derives it as MAVProxy's
``signing setup TEXT`` does (SHA-256 of the passphrase), so a MAVProxy ground station can share it
(``signing key TEXT``).  An existing file is kept unless ``--force`` is given.  See
:mod:`mavlink_defs.signing`.
"""
from __future__ import annotations

import argparse

import pathlib
import secrets

from mavlink_defs.signing import KEY_BYTES, SigningKeyError, key_from_passphrase, read_key

__all__ = ["add_arguments", "run", "signing_key", "write_key"]


def write_key(path, key: bytes | None = None, force: bool = False) -> bytes:
    """Write ``key`` (default: 32 random bytes) to ``path`` with mode 0600; refuse an existing file unless
    ``force`` (then it is replaced atomically).  Returns the key."""
    from companion.runfolder import atomic_write_text
    key = secrets.token_bytes(KEY_BYTES) if key is None else bytes(key)
    p = pathlib.Path(path)
    if p.exists() and not force:
        raise SigningKeyError(f"{p}: exists; give --force to replace it")
    try:
        atomic_write_text(p, key.hex() + "\n", mode=0o600)
    except OSError as exc:
        raise SigningKeyError(f"{p}: cannot write: {exc.strerror or exc}") from None
    return key


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", metavar="PATH", help="key file to write")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.add_argument("--passphrase", metavar="TEXT", help="derive the key from a passphrase (as MAVProxy does)")


def run(args) -> int:
    from companion.cli import UsageError
    key = key_from_passphrase(args.passphrase) if args.passphrase is not None else None
    if args.passphrase is not None and not args.passphrase:
        raise UsageError("--passphrase: empty passphrase")
    try:
        write_key(args.path, key, force=args.force)
    except SigningKeyError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {args.path} (MAVLink 2 signing key, mode 0600)")
    return 0


def signing_key(path, flag: str = "--signing-key") -> bytes | None:
    """The key of ``--signing-key PATH`` (None without one); a bad key file is a one-line UsageError."""
    if path is None:
        return None
    from companion.cli import UsageError
    try:
        return read_key(path)
    except SigningKeyError as exc:
        raise UsageError(f"{flag} {exc}") from None


def main(argv=None) -> int:
    from companion.cli import standalone_main
    import companion.keygen as module
    return standalone_main("keygen", module, argv)
