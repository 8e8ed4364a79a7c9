"""Credentials for a secured store router: a CA, the router's TLS certificate, one
password per service, and the env file compose reads them from.

`python -m deploy secrets --out deploy/secrets` writes:
  ca.pem, ca.key          the store's CA (keep ca.key off the robots)
  router.pem, router.key  the router's certificate, valid for --host names
  users.txt               user:password lines, the router's usrpwd dictionary: one user
                          per store service and, per robot, sim_robot@ID, recorder@ID,
                          teleop@ID (deploy/acl.py)
  operators.txt           name:token lines, the operator console's logins (--operator)
  compose.env             ZENOH_PW_<USER>=..., PNR_API_TOKEN and PNR_API_READ_TOKEN for
                          docker-compose --env-file
Uses the openssl command line. Secret files are mode 0600 whatever was there before
(written under umask 077 to a temporary file, then renamed over the old one); only the
certificates are world-readable. Under compose each container gets only the files it
needs (deploy/docker-compose.yml, `secrets:`); ca.key goes nowhere.
"""

from __future__ import annotations

import os
import secrets
import subprocess
from pathlib import Path

from deploy.acl import DEFAULT_ROBOTS, password_env, users
from schemas import keys

DEFAULT_HOSTS = ("localhost", "zenoh", "127.0.0.1")


def _openssl(*args: str) -> None:
    proc = subprocess.run(["openssl", *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"openssl {args[0]} failed: {proc.stderr.strip()}")


def make_secrets(
    out: Path,
    hosts: tuple[str, ...] = DEFAULT_HOSTS,
    days: int = 825,
    robots: tuple[str, ...] = DEFAULT_ROBOTS,
    operators: tuple[str, ...] = ("operator",),
) -> dict:
    """Write the files listed in the module docstring; returns {user: password}."""
    names = users(robots)  # refuses bad or clashing robot ids before anything is written
    for op in operators:
        keys.check_id(op)
    old = os.umask(0o077)  # openssl's keys are private from their first byte
    try:
        passwords = _make(out, hosts, days, names)
        write_operators(out / "operators.txt", operators)
        return passwords
    finally:
        os.umask(old)


def _make(out: Path, hosts: tuple[str, ...], days: int, names: list[str]) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("ca.key", "router.key"):  # openssl keeps an existing file's mode
        (out / stale).unlink(missing_ok=True)
    ca_key, ca, key, csr, pem = (
        out / n for n in ("ca.key", "ca.pem", "router.key", "router.csr", "router.pem")
    )
    _openssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        str(ca_key),
        "-out",
        str(ca),
        "-days",
        str(days),
        "-subj",
        "/CN=pnr-store-ca",
    )
    _openssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        str(key),
        "-out",
        str(csr),
        "-subj",
        f"/CN={hosts[0]}",
    )
    san = ",".join(("IP:" if h.replace(".", "").isdigit() else "DNS:") + h for h in hosts)
    ext = out / "router.ext"
    ext.write_text(f"subjectAltName={san}\n")
    _openssl(
        "x509",
        "-req",
        "-in",
        str(csr),
        "-CA",
        str(ca),
        "-CAkey",
        str(ca_key),
        "-CAcreateserial",
        "-out",
        str(pem),
        "-days",
        str(days),
        "-extfile",
        str(ext),
    )
    csr.unlink()
    ext.unlink()
    passwords = {u: secrets.token_urlsafe(18) for u in names}
    _private(out / "users.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    env = "".join(f"{password_env(u)}={p}\n" for u, p in passwords.items())
    _private(
        out / "compose.env",
        env + f"PNR_API_TOKEN={secrets.token_urlsafe(24)}\n"
        f"PNR_API_READ_TOKEN={secrets.token_urlsafe(24)}\n",
    )
    for f in (ca_key, key):
        f.chmod(0o600)
    for f in (ca, pem):
        f.chmod(0o644)  # certificates are public
    return passwords


def write_operators(path: Path, names: tuple[str, ...]) -> dict[str, str]:
    """A fresh console login token per operator, as name:token lines (0600)."""
    tokens = {n: secrets.token_urlsafe(18) for n in names}
    _private(path, "".join(f"{n}:{t}\n" for n, t in tokens.items()))
    return tokens


def _private(path: Path, text: str) -> None:
    """Replace `path` with a 0600 file holding `text` (never briefly readable)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
