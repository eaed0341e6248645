"""Signed messages: an Ed25519 signature over (key, payload) in the Zenoh attachment.

Zenoh tells a subscriber nothing authenticated about who published a sample: its source info
(``Sample.source_info``, the publisher's ZenohId and entity id) is what the publisher chose to
send, and the certificate name of a TLS link never reaches the application. So a signature is
the attribution: a message is the fusion server's (or a station's) when it verifies under that
signer's public key, whatever link it came by.

Wire form: the payload is unchanged (every reader that ignores attachments reads it as before);
the attachment is ``MAGIC`` (4 bytes), the signer's key id (8 bytes: the start of the SHA-256
of its raw public key) and the 64-byte Ed25519 signature of ``CONTEXT + key + 0x00 + payload``.
The key expression is signed too, so a grid of region ``west`` republished on ``east``'s key
does not verify. A replayed copy of a signed message does verify: sequence numbers and stamps
(the receiver's duplicate and age checks) are what catch a replay.

Ed25519 comes from ``cryptography`` (pyca): a well-kept, audited implementation on OpenSSL;
none of it is written here. Keys are PEM files (PKCS#8 private, SubjectPublicKeyInfo public),
as ``openssl genpkey -algorithm ed25519`` writes them; ``deploy/secure/make-certs.sh`` writes one
pair per identity (``signing-key.pem``, ``signing-pub.pem``) next to its TLS certificate.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from .errors import ConfigurationError

MAGIC = b"CPS1"
CONTEXT = b"cp-hybrid/signed/v1\x00"
KEY_ID_BYTES = 8
SIG_BYTES = 64
ATTACHMENT_BYTES = len(MAGIC) + KEY_ID_BYTES + SIG_BYTES
SIGNING_KEY_FILE = "signing-key.pem"
"""In a ``--secure DIR``: the identity's Ed25519 signing key (its TLS key is P-256)."""
PUBLIC_KEY_FILE = "signing-pub.pem"


class Status(StrEnum):
    VERIFIED = "verified"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"


class SigningKeyError(ConfigurationError):
    """A key file that is missing, unreadable or not Ed25519."""


def signed_bytes(key: str, payload: bytes) -> bytes:
    return CONTEXT + key.encode() + b"\x00" + payload


def key_id(public: Ed25519PublicKey) -> bytes:
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).digest()[:KEY_ID_BYTES]


def _read(path: Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as err:
        raise SigningKeyError(f"cannot read key file {path}: {err.strerror or err}") from None


def load_private(path: Path) -> Ed25519PrivateKey:
    try:
        key = serialization.load_pem_private_key(_read(path), password=None)
    except (ValueError, TypeError) as err:
        raise SigningKeyError(f"{path}: not a PEM private key without password ({err})") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise SigningKeyError(
            f"{path}: a {type(key).__name__}, not an Ed25519 key (openssl genpkey -algorithm ed25519)"
        )
    return key


def load_public(path: Path) -> Ed25519PublicKey:
    """A public key file, or a private key file (its public half)."""
    data = _read(path)
    if b"PRIVATE KEY" in data:
        return load_private(path).public_key()
    try:
        key = serialization.load_pem_public_key(data)
    except (ValueError, TypeError) as err:
        raise SigningKeyError(f"{path}: not a PEM public key ({err})") from None
    if not isinstance(key, Ed25519PublicKey):
        raise SigningKeyError(f"{path}: a {type(key).__name__}, not an Ed25519 public key")
    return key


def generate(private_path: Path, public_path: Path | None = None) -> Ed25519PublicKey:
    """Write a new key pair (PEM; the private file readable by its owner only)."""
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    Path(private_path).write_bytes(pem)
    Path(private_path).chmod(0o600)
    if public_path is not None:
        pub = key.public_key().public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo)
        Path(public_path).write_bytes(pub)
    return key.public_key()


class Signer:
    """Signs what one process publishes."""

    def __init__(self, key: Ed25519PrivateKey) -> None:
        self._key = key
        self.key_id = key_id(key.public_key())

    @classmethod
    def from_file(cls, path: Path) -> Signer:
        return cls(load_private(path))

    def attachment(self, key: str, payload: bytes) -> bytes:
        return MAGIC + self.key_id + self._key.sign(signed_bytes(key, payload))


def add_trust_key_argument(parser: argparse.ArgumentParser, help: str, *, required: bool = False) -> None:
    """``--trust-key PEM`` (repeatable; a public key file or a folder of them), the same flag on
    every command that checks signatures (cp-listen, cp-record, cp-log verify); ``help`` says
    what the command does with it."""
    parser.add_argument(
        "--trust-key",
        type=Path,
        action="append",
        metavar="PEM",
        help=help,
        required=required,
        default=None if required else [],
    )


def add_signing_key_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--signing-key PEM``, the same flag on every command that signs what it publishes
    (cp-fusion: its outputs, cp-agent: its CPMs); ``what`` names those messages."""
    parser.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="PEM",
        help=f"Ed25519 private key (openssl genpkey -algorithm ed25519) to sign {what} with; "
        "default: the --secure DIR's signing-key.pem if there is one, else unsigned",
    )


def signer_for(
    signing_key: Path | None, secure_dir: Path | None, log: logging.Logger | None = None, what: str = "messages"
) -> Signer | None:
    """``--signing-key FILE``, else the ``--secure DIR`` identity's ``signing-key.pem`` if it
    has one, else None (unsigned); logged on ``log`` naming ``what`` is signed."""
    signer = None
    if signing_key is not None:
        signer = Signer.from_file(signing_key)
    elif secure_dir is not None and (Path(secure_dir) / SIGNING_KEY_FILE).is_file():
        signer = Signer.from_file(Path(secure_dir) / SIGNING_KEY_FILE)
    if log is not None and signer is not None:
        log.info("signing %s with key %s", what, signer.key_id.hex())
    return signer


@dataclass(frozen=True, slots=True)
class Verdict:
    status: Status
    key_id: str = ""  # hex, of the key the attachment names
    reason: str = ""  # for bad_signature: malformed, unknown_key or mismatch

    @property
    def label(self) -> str:
        return f"{self.status}:{self.reason}" if self.reason else str(self.status)


UNSIGNED = Verdict(Status.UNSIGNED)


class Verifier:
    """Checks attachments against trusted public keys. A signature by any other key is
    ``bad_signature`` (``unknown_key``): an attacker can sign with a key of its own."""

    def __init__(self, public_keys: Iterable[Ed25519PublicKey] = ()) -> None:
        self.keys = {key_id(k): k for k in public_keys}

    @classmethod
    def from_files(cls, paths: Iterable[Path]) -> Verifier:
        """Key files, or directories whose ``*.pem`` files are each a key."""
        found: list[Path] = []
        for p in map(Path, paths):
            found += sorted(p.glob("*.pem")) if p.is_dir() else [p]
        return cls(load_public(f) for f in found)

    def check(self, key: str, payload: bytes, attachment: bytes | None) -> Verdict:
        if not attachment:
            return UNSIGNED
        if len(attachment) != ATTACHMENT_BYTES or not attachment.startswith(MAGIC):
            return Verdict(Status.BAD_SIGNATURE, "", "malformed")
        kid = attachment[len(MAGIC) : len(MAGIC) + KEY_ID_BYTES]
        pub = self.keys.get(kid)
        if pub is None:
            return Verdict(Status.BAD_SIGNATURE, kid.hex(), "unknown_key")
        try:
            pub.verify(attachment[len(MAGIC) + KEY_ID_BYTES :], signed_bytes(key, payload))
        except InvalidSignature:
            return Verdict(Status.BAD_SIGNATURE, kid.hex(), "mismatch")
        return Verdict(Status.VERIFIED, kid.hex())
