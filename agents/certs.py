"""``ateams certs``: a test CA, a server certificate and a user/password file, with openssl."""

from __future__ import annotations

import secrets
import subprocess
from pathlib import Path


def make_certs(
    out: Path, hosts: list[str], ips: list[str], user: str, password: str | None
) -> dict[str, Path]:
    """ca.pem/ca.key, server.pem/server.key (for the router) and users.txt (user:password)."""
    out.mkdir(parents=True, exist_ok=True)
    ca_key, ca, key, csr, crt = (
        out / n for n in ("ca.key", "ca.pem", "server.key", "server.csr", "server.pem")
    )
    ext = out / "server.ext"
    san = ",".join([*(f"DNS:{h}" for h in hosts), *(f"IP:{i}" for i in ips)])
    ext.write_text(
        f"subjectAltName={san}\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\n"
        "extendedKeyUsage=serverAuth\n"
    )

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True)

    openssl(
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
        "3650",
        "-subj",
        "/CN=ateams test CA",
    )
    openssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        str(key),
        "-out",
        str(csr),
        "-subj",
        f"/CN={hosts[0] if hosts else 'localhost'}",
    )
    openssl(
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
        str(crt),
        "-days",
        "825",
        "-extfile",
        str(ext),
    )
    password = password or secrets.token_urlsafe(18)
    users = out / "users.txt"
    users.write_text(f"{user}:{password}\n")
    for p in (ca_key, key, users):
        p.chmod(0o600)
    csr.unlink()
    ext.unlink()
    return {"ca": ca, "certificate": crt, "private_key": key, "users": users}, password
