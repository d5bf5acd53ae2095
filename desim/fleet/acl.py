"""``python -m desim.fleet acl``: a Mosquitto broker that only the right clients can write.

From a fleet file (:mod:`desim.fleet.fleetfile`) it writes, into ``--out DIR``:

- ``DIR/passwd``: Mosquitto's password file, one account per AGV (user name
  ``{manufacturer}/{serialNumber}``), one for the master (the fleet file's ``master``) and one per
  operator account (``operators``), each with a fresh random password, hashed in Mosquitto 2's own
  format (``$7$``: PBKDF2-SHA512, 101 iterations, 12-byte salt, as ``mosquitto_passwd`` writes it;
  gastwin hashes itself rather than run ``mosquitto_passwd -b``, which would put every password
  on a command line). With ``--certs`` instead: a private CA, a server certificate for the
  listener and one client certificate per account whose common name is its user name
  (``use_identity_as_username``; ``DIR/common-names.txt`` lists them), made with the
  ``cryptography`` package;
- ``DIR/acl``: who may write and read which topic (:func:`acl_text`);
- ``DIR/mosquitto.conf``: a listener on ``--host`` (127.0.0.1) port ``--port``, no anonymous
  access, the files above by absolute path (Mosquitto reads relative paths from its working
  directory, not from the config's), ``user`` the account that wrote them (they are readable
  only by their owner; a broker started as root would otherwise drop to the ``mosquitto`` user and
  fail to read them), and ``use_username_as_clientid`` (unless ``--shared-accounts``): Mosquitto
  lets any client take over a client id in use, so without it an AGV's account could connect as
  ``gastwin-master-...`` and disconnect the master; with it each account holds one connection;
- ``DIR/clients/NAME.json`` (mode 0600, the directory 0700): each client's credentials (user
  name and password, or certificate and key), what ``--credentials`` of ``master`` and
  ``emulate`` read; NAME is the account (an AGV's ``manufacturer+serialNumber``); for the master
  and operators also ``DIR/clients/NAME.mosquitto/mosquitto_{pub,sub}``, the options files of
  Mosquitto's command-line clients (``XDG_CONFIG_HOME=DIR/clients/NAME.mosquitto mosquitto_pub
  ...``: the password stays off the command line).

Then ``mosquitto -c DIR/mosquitto.conf`` is the secured broker. The access rules
(:func:`acl_text`): an AGV writes only its own ``state``, ``connection``, ``visualization`` and
``factsheet`` and reads only its own ``order`` and ``instantActions`` (3.0 AGVs also their
``zoneSet``; an AGV of no given version gets the ``uagv/v2`` and ``uagv/v3`` topics); the master
writes orders and instant actions to the fleet's manufacturers and reads their states,
connections, visualization and factsheets, reads alarms and the intake topic, and writes the
intake's replies and gastwin's own status, heartbeat, summary and twin topics; only operator
accounts write the alarm and intake topics, and they read gastwin's own topics (replies among
them); a ``--monitor`` account reads the AGVs' topics and gastwin's and writes nothing; every
authenticated client reads the status.
"""

from __future__ import annotations

import base64
import hashlib
import ipaddress
import json
import os
import pwd
import re
import secrets
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import TYPE_CHECKING, Any

from desim.fleet.common import ALARM_TOPIC, SUMMARY_TOPIC, TWIN_TOPIC
from desim.fleet.fleetfile import FleetFile
from desim.fleet.intake import INTAKE_TOPIC
from desim.fleet.intake import REPLY_PREFIX as INTAKE_REPLY_TOPIC
from desim.fleet.status import HEARTBEAT_TOPIC, STATUS_TOPIC

if TYPE_CHECKING:
    from desim.fleet.bus import BrokerAddress

__all__ = [
    "Account",
    "INTAKE_REPLY_TOPIC",
    "INTAKE_TOPIC",
    "STATUS_TOPIC",
    "AclError",
    "accounts",
    "acl_text",
    "address_with",
    "credentials_of",
    "operator_credentials",
    "read_credentials",
    "agv_account",
    "credentials_file",
    "hash_password",
    "verify_password",
    "write_broker_files",
]


#: what an AGV writes and reads under ``uagv/{v}/{manufacturer}/{serialNumber}/``
AGV_WRITES = ("state", "connection", "visualization", "factsheet")
AGV_READS = ("order", "instantActions")
AGV_READS_V3 = ("zoneSet",)  # VDA 5050 3.0: the master sends zones

_ACCOUNT = re.compile(r"^[A-Za-z0-9._-]+$")
ITERATIONS = 101  # what mosquitto_passwd 2.0 writes; the passwords are random 192-bit tokens


class AclError(ValueError):
    """Input the acl command cannot use (one line naming the option or field)."""


@dataclass(frozen=True)
class Account:
    """One client of the broker: its user name (or certificate common name), role, and for an
    AGV its identity and the interface versions (``v2``, ``v3``) it may use."""

    username: str
    role: str  # "agv" | "master" | "operator"
    manufacturer: str | None = None
    serial_number: str | None = None
    interfaces: tuple[str, ...] = ()

    @property
    def file_stem(self) -> str:
        """The name of its files in ``DIR/clients`` ('/' is '+': never in a topic level)."""
        return self.username.replace("/", "+")


def agv_account(manufacturer: str, serial: str) -> str:
    """The broker user name of an AGV: ``manufacturer/serialNumber``."""
    return f"{manufacturer}/{serial}"


def credentials_file(directory: str | Path, username: str) -> Path:
    """Where the acl command wrote the credentials of ``username`` in ``directory``."""
    return Path(directory) / "clients" / f"{username.replace('/', '+')}.json"


def _interfaces(version: str | None) -> tuple[str, ...]:
    if version is None:
        return ("uagv/v2", "uagv/v3")
    return ("uagv/v3",) if version.startswith("3.") else ("uagv/v2",)


def accounts(
    fleet: FleetFile, *, certs: bool = False, monitors: tuple[str, ...] = ()
) -> list[Account]:
    """The fleet's broker accounts: its AGVs, the master, the operators and any read-only
    ``monitors`` (dashboards, a benchmark's reference subscriber)."""
    out = []
    for i, agv in enumerate(fleet.agvs):
        for what, v in (("manufacturer", agv.manufacturer), ("serial_number", agv.serial_number)):
            if v in (".", ".."):
                raise AclError(f"{fleet.source}: agvs.{i}.{what}: '{v}' cannot name a file")
            if ":" in v and not certs:
                raise AclError(
                    f"{fleet.source}: agvs.{i}.{what}: '{v}' holds ':', which a Mosquitto "
                    "password file cannot hold in a user name (use --certs)"
                )
        out.append(
            Account(
                agv_account(agv.manufacturer, agv.serial_number),
                "agv",
                agv.manufacturer,
                agv.serial_number,
                _interfaces(agv.version),
            )
        )
    out.append(Account(fleet.master, "master"))
    out += [Account(op, "operator") for op in fleet.operators]
    taken = {a.username for a in out}
    for name in monitors:
        if not _ACCOUNT.match(name):
            raise AclError(
                f"--monitor: '{name}' cannot be an account (letters, digits and . _ - only)"
            )
        if name in taken:
            raise AclError(f"--monitor: '{name}' is already an account of {fleet.source}")
        taken.add(name)
        out.append(Account(name, "monitor"))
    for a in out[len(fleet.agvs) :]:
        if ":" in a.username and not certs:
            raise AclError(
                f"{fleet.source}: account '{a.username}' holds ':', which a Mosquitto password "
                "file cannot hold in a user name"
            )
    return out


def hash_password(password: str, *, salt: bytes | None = None, iterations: int = ITERATIONS) -> str:
    """``password`` as Mosquitto 2 stores it: ``$7$ITER$b64(salt)$b64(PBKDF2-SHA512)``."""
    salt = secrets.token_bytes(12) if salt is None else salt
    digest = hashlib.pbkdf2_hmac("sha512", password.encode("utf-8"), salt, iterations)
    return f"$7${iterations}${base64.b64encode(salt).decode()}${base64.b64encode(digest).decode()}"


def verify_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches a ``$7$`` entry (what Mosquitto checks on CONNECT)."""
    parts = stored.split("$")
    if len(parts) != 5 or parts[1] != "7":
        return False
    salt = base64.b64decode(parts[3])
    expected = hash_password(password, salt=salt, iterations=int(parts[2]))
    return secrets.compare_digest(expected, stored)


def acl_text(fleet: FleetFile, accts: list[Account] | None = None) -> str:
    """The Mosquitto ACL file of the fleet (see the module's docstring for the rules)."""
    accts = accounts(fleet) if accts is None else accts
    lines = [
        f"# gastwin broker access rules for {fleet.source} (python -m desim.fleet acl)",
        "# every authenticated client may read the master's status",
        f"pattern read {STATUS_TOPIC}",
        f"pattern read {STATUS_TOPIC}/#",
        f"pattern read {HEARTBEAT_TOPIC}",
        "",
    ]
    makers: dict[str, set[str]] = {}
    for a in accts:
        if a.role == "agv":
            assert a.manufacturer is not None
            for iface in a.interfaces:
                makers.setdefault(iface, set()).add(a.manufacturer)
    for m in fleet.discover.manufacturers:  # --discover: the master may read their AGVs
        for iface in ("uagv/v2", "uagv/v3"):
            makers.setdefault(iface, set()).add(m)
    for a in accts:
        lines.append(f"user {a.username}")
        if a.role == "agv":
            for iface in a.interfaces:
                base = f"{iface}/{a.manufacturer}/{a.serial_number}"
                lines += [f"topic write {base}/{s}" for s in AGV_WRITES]
                reads = AGV_READS + (AGV_READS_V3 if iface == "uagv/v3" else ())
                lines += [f"topic read {base}/{s}" for s in reads]
        elif a.role == "master":
            for iface in sorted(makers):
                for m in sorted(makers[iface]):
                    base = f"{iface}/{m}/+"
                    writes = AGV_READS + (AGV_READS_V3 if iface == "uagv/v3" else ())
                    lines += [f"topic write {base}/{s}" for s in writes]
                    lines += [f"topic read {base}/{s}" for s in AGV_WRITES]
            lines += [
                f"topic read {ALARM_TOPIC}",
                f"topic read {INTAKE_TOPIC}",
                f"topic write {INTAKE_REPLY_TOPIC}/#",
                f"topic write {STATUS_TOPIC}",
                f"topic write {STATUS_TOPIC}/#",
                f"topic write {HEARTBEAT_TOPIC}",
                f"topic readwrite {SUMMARY_TOPIC}",
                f"topic readwrite {TWIN_TOPIC}",
            ]
        elif a.role == "monitor":  # reads the fleet's bus and gastwin's topics, writes nothing
            lines += [f"topic read {iface}/#" for iface in sorted(makers)]
            lines.append("topic read gastwin/v1/#")
        else:
            lines += [
                f"topic write {ALARM_TOPIC}",
                f"topic write {INTAKE_TOPIC}",
                "topic read gastwin/v1/#",
            ]
        lines.append("")
    return "\n".join(lines)


def _write_private(path: Path, data: bytes) -> None:
    """Write ``path`` readable by its owner only (0600 from its creation on)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
    finally:
        os.close(fd)


def _owner() -> str:
    try:
        return pwd.getpwuid(os.getuid()).pw_name
    except KeyError:  # pragma: no cover - a uid without a name
        return str(os.getuid())


def _validate(port: int, host: str) -> None:
    if not 1 <= port <= 65535:
        raise AclError(f"--port: must be in 1-65535, got {port}")
    if not host or any(ch.isspace() for ch in host) or "/" in host:
        raise AclError(f"--host: '{host}' is not a host name or address")


def _certificates(out: Path, host: str, accts: list[Account]) -> dict[str, tuple[Path, Path]]:
    """A private CA, a server certificate for ``host`` and a client certificate per account
    (common name: its user name); the keys 0600. Returns each account's (cert, key)."""
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError as err:  # pragma: no cover - cryptography is in the fleet extra
        raise AclError(
            "--certs: needs the 'cryptography' package (pip install 'gastwin[fleet]')"
        ) from err

    now = datetime.now(UTC) - timedelta(minutes=5)
    later = now + timedelta(days=825)

    def key_pem(key) -> bytes:
        return key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )

    def name(cn: str):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name("gastwin site CA")
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(later)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    _write_private(out / "ca.key", key_pem(ca_key))
    (out / "ca.crt").write_bytes(ca.public_bytes(serialization.Encoding.PEM))

    def issue(cn: str, usage, san=None):
        key = ec.generate_private_key(ec.SECP256R1())
        b = (
            x509.CertificateBuilder()
            .subject_name(name(cn))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(later)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        )
        if san is not None:
            b = b.add_extension(x509.SubjectAlternativeName(san), critical=False)
        return key, b.sign(ca_key, hashes.SHA256())

    san: list[Any] = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    try:
        ip = ipaddress.ip_address(host)
        if str(ip) != "127.0.0.1":
            san.append(x509.IPAddress(ip))
    except ValueError:
        if host != "localhost":
            san.append(x509.DNSName(host))
    key, cert = issue("gastwin broker", ExtendedKeyUsageOID.SERVER_AUTH, san)
    _write_private(out / "server.key", key_pem(key))
    (out / "server.crt").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    paths = {}
    for a in accts:
        key, cert = issue(a.username, ExtendedKeyUsageOID.CLIENT_AUTH)
        c, k = out / "clients" / f"{a.file_stem}.crt", out / "clients" / f"{a.file_stem}.key"
        c.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_private(k, key_pem(key))
        paths[a.username] = (c, k)
    return paths


def write_broker_files(
    fleet: FleetFile,
    out: str | Path,
    port: int,
    *,
    host: str = "127.0.0.1",
    certs: bool = False,
    force: bool = False,
    monitors: tuple[str, ...] = (),
    shared_accounts: bool = False,
) -> dict[str, Any]:
    """Write the secured broker's files for ``fleet`` into ``out`` (see the module's
    docstring); returns what was written (no secret in it). Unless ``shared_accounts``, the
    broker names each client by its account (``use_username_as_clientid``): no account can
    take over another's client id (which would disconnect the master, or an AGV), and an
    account holds one connection at a time."""
    _validate(port, host)
    accts = accounts(fleet, certs=certs, monitors=tuple(monitors))
    root = Path(out).resolve()
    conf = root / "mosquitto.conf"
    if conf.exists() and not force:
        raise AclError(
            f"--out {out}: already holds a generated broker (mosquitto.conf); give --force to "
            "replace its files (new passwords: running clients must take the new ones)"
        )
    if root.exists() and not root.is_dir():
        raise AclError(f"--out {out}: exists and is not a directory")
    clients = root / "clients"
    clients.mkdir(parents=True, exist_ok=True)
    os.chmod(clients, 0o700)
    scheme = "mqtts" if certs else "mqtt"
    broker_url = f"{scheme}://{host}:{port}"
    lines = [
        f"# gastwin's secured broker for {fleet.source} (python -m desim.fleet acl)",
        f"# run: mosquitto -c {conf}",
        "# the password/ACL files are readable only by their owner, so the broker runs as them",
        f"user {_owner()}",
        "per_listener_settings false",
        "allow_anonymous false",
        f"acl_file {root / 'acl'}",
        f"listener {port} {host}",
    ]
    if not shared_accounts:  # a listener's option
        lines += [
            "# each client's id is its account: no account takes over another's session",
            "use_username_as_clientid true",
        ]
    cert_paths: dict[str, tuple[Path, Path]] = {}
    if certs:
        cert_paths = _certificates(root, host, accts)
        lines += [
            f"cafile {root / 'ca.crt'}",
            f"certfile {root / 'server.crt'}",
            f"keyfile {root / 'server.key'}",
            "require_certificate true",
            "use_identity_as_username true",
        ]
        (root / "common-names.txt").write_text(
            "".join(f"{a.username}\n" for a in accts), encoding="utf-8"
        )
        with_secret: dict[str, dict[str, Any]] = {
            a.username: {
                "cert": str(cert_paths[a.username][0]),
                "key": str(cert_paths[a.username][1]),
                "ca_file": str(root / "ca.crt"),
            }
            for a in accts
        }
    else:
        passwords = {a.username: secrets.token_urlsafe(24) for a in accts}
        _write_private(
            root / "passwd",
            "".join(f"{u}:{hash_password(p)}\n" for u, p in passwords.items()).encode(),
        )
        lines.insert(lines.index(f"acl_file {root / 'acl'}"), f"password_file {root / 'passwd'}")
        with_secret = {u: {"password": p} for u, p in passwords.items()}
    _write_private(root / "acl", acl_text(fleet, accts).encode("utf-8"))
    for a in accts:
        record: dict[str, Any] = {
            "username": a.username,
            "role": a.role,
            "broker": broker_url,
            **with_secret[a.username],
        }
        if a.role == "agv":
            record |= {"manufacturer": a.manufacturer, "serial_number": a.serial_number}
        _write_private(
            clients / f"{a.file_stem}.json", (json.dumps(record, indent=2) + "\n").encode()
        )
        if a.role != "agv":  # mosquitto_pub / mosquitto_sub options files
            opts = clients / f"{a.file_stem}.mosquitto"
            opts.mkdir(exist_ok=True)
            os.chmod(opts, 0o700)
            args = [f"-h {host}", f"-p {port}"]  # one option and its value a line
            if certs:
                c, k = cert_paths[a.username]
                args += [f"--cafile {root / 'ca.crt'}", f"--cert {c}", f"--key {k}"]
            else:
                args += [f"-u {a.username}", f"-P {with_secret[a.username]['password']}"]
            text = "".join(f"{x}\n" for x in args).encode()
            for tool in ("mosquitto_pub", "mosquitto_sub"):
                _write_private(opts / tool, text)
    conf.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return {
        "conf": str(conf),
        "broker": broker_url,
        "accounts": {a.username: a.role for a in accts},
        "auth": "certificates" if certs else "passwords",
    }


# ---------------------------------------------------------------------- the clients' side
def read_credentials(path: str | Path) -> dict[str, Any]:
    """One client's credentials file of the acl command (errors name the file, never its
    content)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise AclError(f"--credentials: {p}: not found") from None
    except (OSError, UnicodeDecodeError) as err:
        why = getattr(err, "strerror", None) or type(err).__name__
        raise AclError(f"--credentials: {p}: cannot read ({why})") from None
    except ValueError:
        raise AclError(f"--credentials: {p}: not JSON") from None
    ok = isinstance(data, dict) and isinstance(data.get("username"), str)
    if ok and not isinstance(data.get("password"), str):
        ok = isinstance(data.get("cert"), str) and isinstance(data.get("key"), str)
    if not ok:
        raise AclError(
            f"--credentials: {p}: not a credentials file of the acl command "
            "(username, and password or cert and key)"
        )
    return data


def _roles(directory: Path, role: str) -> list[Path]:
    return sorted(
        f for f in (directory / "clients").glob("*.json") if read_credentials(f).get("role") == role
    )


def credentials_of(path: str | Path, role: str) -> dict[str, Any]:
    """The credentials of the one ``role`` account (``master``) in the acl command's
    directory ``path``, or those of the file ``path`` itself."""
    p = Path(path)
    if p.is_dir():
        found = _roles(p, role)
        if len(found) != 1:
            raise AclError(
                f"--credentials {p}: {len(found)} {role} accounts in {p / 'clients'}, not one "
                "(is it the acl command's --out directory?)"
            )
        p = found[0]
    return read_credentials(p)


def operator_credentials(directory: str | Path) -> dict[str, Any] | None:
    """The first operator account of the acl command's directory (the emulated station's
    alarm system publishes with it), or None."""
    found = _roles(Path(directory), "operator")
    return read_credentials(found[0]) if found else None


def address_with(addr: BrokerAddress, cred: dict[str, Any]) -> BrokerAddress:
    """``addr`` reached with the credentials ``cred`` (a password, or a client certificate:
    mutual TLS, the certificate's common name its user name)."""
    if isinstance(cred.get("password"), str):
        return addr.as_client(cred["username"], cred["password"])
    return addr.as_client(
        None, cert_file=cred["cert"], key_file=cred["key"], ca_file=cred.get("ca_file")
    )
