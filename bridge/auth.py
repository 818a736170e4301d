"""Zenoh transport authentication for the bridge (``transport/auth/usrpwd``), and the loopback-only rule.

**Credentials file** (written by ``hmvfas auth init``, read with ``--auth PATH``): Zenoh's own usrpwd
dictionary format, one ``USER:PASSWORD`` line per identity, UTF-8, mode 0600, owned by the user who runs the
process. The first line is the identity this process presents when it dials a peer; every line is an identity
that may connect to this process when it listens (the same path is given to Zenoh as ``dictionary_file``).
User names are 1-64 of ``A-Za-z0-9_-``; passwords 16-256 printable ASCII characters without ``:`` or spaces.

A session without credentials (no ``--auth``, no usrpwd or mutual TLS in ``--zenoh-config``) is open to every
process that can reach its port: it is allowed on loopback endpoints only (else an error, unless
``--insecure``), and the process says so in one line on stderr.

``hmvfas run`` makes fresh credentials for each run with :func:`run_credentials`: a private folder (0700) with
one credentials file (0600), removed when the run ends (normally, on Ctrl-C, on SIGTERM, or after a child
crashed); both children get its path.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import os
import re
import secrets
import shutil
import stat
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bridge.errors import BridgeError

_USER_RE = re.compile(r"[A-Za-z0-9_\-]{1,64}")
_PASSWORD_RE = re.compile(r"[!-9;-~]{16,256}")  # printable ASCII without ':' and space
MAX_FILE_BYTES = 64 * 1024
CREDENTIALS_NAME = "credentials"


@dataclass(frozen=True)
class Credentials:
    """One identity (what this process presents) and the file Zenoh checks incoming peers against."""

    user: str
    password: str
    dictionary_path: Path

    def usrpwd(self) -> dict[str, str]:
        """The value of the Zenoh configuration key ``transport/auth/usrpwd``."""
        return {"user": self.user, "password": self.password, "dictionary_file": str(self.dictionary_path)}

    def __repr__(self) -> str:  # never print the password
        return f"Credentials(user={self.user!r}, dictionary_path={str(self.dictionary_path)!r})"


def new_identity(user: str = "hmvfas") -> tuple[str, str]:
    """A user name and a fresh random password (256 bits, URL-safe base64)."""
    if not _USER_RE.fullmatch(user):
        raise BridgeError(f"invalid user name {user!r}: use 1-64 letters, digits, '_' or '-'")
    return user, secrets.token_urlsafe(32)


def write_credentials(path: Path, user: str, password: str, *, overwrite: bool = False) -> Path:
    """Write a credentials file with mode 0600 (created with that mode: never readable by others)."""
    if not _USER_RE.fullmatch(user) or not _PASSWORD_RE.fullmatch(password):
        raise BridgeError("invalid user name or password for a credentials file")
    flags = os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise BridgeError(f"{path} already exists (use --force to replace it)") from None
    except OSError as exc:
        raise BridgeError(f"cannot write credentials file {path}: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, 0o600)  # also when an existing file is replaced
        os.write(fd, f"{user}:{password}\n".encode("ascii"))
    finally:
        os.close(fd)
    return path


def make_private_folders(folder: Path) -> list[Path]:
    """Create ``folder`` and any missing parent, each with mode 0700 (``~/.config/hmvfas`` on a fresh account);
    folders that exist are left as they are. Returns the folders created, outermost first."""
    missing: list[Path] = []
    here = folder
    while not here.is_dir():
        if here.exists() or here.is_symlink():
            raise BridgeError(f"{here} is not a folder")
        missing.append(here)
        if here.parent == here:
            break
        here = here.parent
    for path in reversed(missing):
        try:
            path.mkdir(mode=0o700)
            os.chmod(path, 0o700)  # mkdir's mode is masked by the umask
        except FileExistsError:
            continue  # made by another process meanwhile
        except OSError as exc:
            raise BridgeError(f"cannot create folder {path}: {exc.strerror or exc}") from None
    return list(reversed(missing))


def load_credentials(path: Path) -> Credentials:
    """Read and check a credentials file: a regular file of this user, mode 0600 or stricter, valid lines."""
    try:
        st = os.stat(path, follow_symlinks=True)
    except FileNotFoundError:
        raise BridgeError(f"credentials file not found: {path}") from None
    except OSError as exc:
        raise BridgeError(f"cannot read credentials file {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise BridgeError(f"credentials file {path} is not a regular file")
    if st.st_mode & 0o077:
        raise BridgeError(
            f"credentials file {path} has mode {stat.S_IMODE(st.st_mode):04o}: it must be readable by its owner "
            f"only (chmod 600 {path})"
        )
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise BridgeError(f"credentials file {path} belongs to another user (uid {st.st_uid})")
    if st.st_size > MAX_FILE_BYTES:
        raise BridgeError(f"credentials file {path} is too large ({st.st_size} bytes)")
    try:
        text = Path(path).read_bytes().decode("ascii")
    except UnicodeDecodeError:
        raise BridgeError(f"credentials file {path} is not ASCII text") from None
    except OSError as exc:
        raise BridgeError(f"cannot read credentials file {path}: {exc.strerror or exc}") from None
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        raise BridgeError(f"credentials file {path} is empty")
    identities: list[tuple[str, str]] = []
    for n, line in enumerate(lines, 1):
        user, sep, password = line.partition(":")
        if not sep or not _USER_RE.fullmatch(user) or not _PASSWORD_RE.fullmatch(password):
            raise BridgeError(
                f"credentials file {path}, line {n}: expected USER:PASSWORD (user 1-64 of A-Za-z0-9_-, "
                "password 16-256 printable characters without ':' or spaces)"
            )
        identities.append((user, password))
    user, password = identities[0]
    return Credentials(user, password, Path(path).resolve())


@contextmanager
def run_credentials(user: str = "hmvfas-run") -> Iterator[Credentials]:
    """Fresh credentials in a private temporary folder (0700, file 0600), removed on exit (also on errors)."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    folder = Path(tempfile.mkdtemp(prefix="hmvfas-auth-", dir=base if base and os.path.isdir(base) else None))
    try:
        os.chmod(folder, 0o700)
        name, password = new_identity(user)
        path = write_credentials(folder / CREDENTIALS_NAME, name, password)
        yield load_credentials(path)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


# ---------------------------------------------------------------------------------------------------- policy
def _host_of(endpoint: str) -> str | None:
    """The host part of ``PROTO/HOST:PORT[#...]`` (brackets removed), None for a local-socket protocol."""
    proto, _, rest = endpoint.partition("/")
    if proto.startswith("unixsock") or proto in ("unixpipe", "vsock"):
        return None
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    if addr.startswith("["):
        return addr[1:].partition("]")[0]
    return addr.rpartition(":")[0] if ":" in addr else addr


def is_loopback_endpoint(endpoint: str) -> bool:
    """True for endpoints that only this machine can reach: 127.0.0.0/8, ::1, localhost, local sockets."""
    host = _host_of(endpoint)
    if host is None:
        return True
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def config_is_authenticated(cfg: Any) -> bool:
    """Whether a zenoh.Config authenticates peers: usrpwd with a user, or TLS with mutual authentication."""

    def get(key: str) -> Any:
        try:
            return json.loads(cfg.get_json(key))
        except Exception:  # key absent in this zenoh version
            return None

    usrpwd = get("transport/auth/usrpwd") or {}
    tls = get("transport/link/tls") or {}
    return bool(usrpwd.get("user") and usrpwd.get("dictionary_file")) or bool(tls.get("enable_mtls"))


def config_endpoints(cfg: Any) -> list[str]:
    """The listen and connect endpoints a zenoh.Config uses in its mode."""

    try:
        mode = json.loads(cfg.get_json("mode")) or "peer"
    except Exception:
        mode = "peer"
    found: list[str] = []
    for key in ("listen/endpoints", "connect/endpoints"):
        try:
            value = json.loads(cfg.get_json(key))
        except Exception:
            continue
        if isinstance(value, dict):  # per-mode defaults: only this session's mode applies
            value = value.get(mode) or []
        found += [str(e) for e in (value if isinstance(value, list) else [value])]
    return found


def check_open_session(cfg: Any, *, insecure: bool, prog: str) -> None:
    """Refuse an unauthenticated session on a non-loopback endpoint (unless ``insecure``); say it is open."""
    if config_is_authenticated(cfg):
        return
    outside = [e for e in config_endpoints(cfg) if not is_loopback_endpoint(e)]
    if outside and not insecure:
        raise BridgeError(
            f"refusing an unauthenticated Zenoh session on {', '.join(outside)}: give --auth PATH "
            "(hmvfas auth init), or a --zenoh-config with mutual TLS, or --insecure"
        )
    where = "open to the network (--insecure)" if outside else "on loopback, open"
    print(
        f"{prog}: warning: unauthenticated Zenoh session {where}: any process that reaches it can publish and "
        "read driver state (use --auth PATH)",
        file=sys.stderr,
        flush=True,
    )


# ---------------------------------------------------------------------------------------------------- CLI
def add_auth_arguments(parser: Any) -> None:
    """``--auth PATH`` and ``--insecure`` (shared by control, vision, run and the synthetic vision)."""
    g = parser.add_argument_group("authentication")
    g.add_argument(
        "--auth",
        type=Path,
        default=None,
        metavar="PATH",
        help="credentials file (USER:PASSWORD lines, mode 0600; `hmvfas auth init` writes one) for Zenoh's "
        "usrpwd authentication",
    )
    g.add_argument(
        "--insecure",
        action="store_true",
        help="allow an unauthenticated session on a non-loopback endpoint",
    )


def register(sub: Any) -> None:
    """``hmvfas auth init``."""
    a = sub.add_parser(
        "auth",
        help="credentials for the authenticated Zenoh bus",
        description="Manage the credentials file used with --auth by hmvfas control, vision and run.",
    )
    asub = a.add_subparsers(dest="auth_command", required=True, metavar="ACTION")
    i = asub.add_parser(
        "init",
        help="write a fresh credentials file (mode 0600)",
        description="Write USER:PASSWORD (a random 256-bit password) to PATH with mode 0600; missing folders on "
        "the way are created with mode 0700. Give the same file to both processes (`--auth PATH`); copy it to "
        "another machine only over a secure channel.",
    )
    i.add_argument(
        "--out",
        type=Path,
        default=Path("hmvfas-auth"),
        metavar="PATH",
        help="file to write (default ./hmvfas-auth; missing folders are created, mode 0700)",
    )
    i.add_argument("--user", default="hmvfas", help="user name (default hmvfas)")
    i.add_argument("--force", action="store_true", help="replace an existing file")
    i.set_defaults(func=_auth_init)


def _auth_init(args: argparse.Namespace) -> int:
    out: Path = args.out
    if out.is_dir():
        raise BridgeError(f"{out} is a folder: give a file name with --out")
    user, password = new_identity(args.user)
    make_private_folders(out.parent)
    write_credentials(out, user, password, overwrite=bool(args.force))
    print(f"hmvfas auth: wrote credentials for user {user!r} to {out} (mode 0600)")
    return 0
