"""Helpers of the view tests: an in-process daemon on an endless static IMU, a minimal
protobuf wire-format reader (the Foxglove schemas' field numbers are read from the
descriptor the server advertises, not assumed), and throw-away TLS certificates."""

from __future__ import annotations

import datetime
import ipaddress
import struct
import threading
import time
from pathlib import Path
from typing import Any

from drivers.samples import Counters
from sinsd.config import ZenohConfig, load_config
from sinsd.daemon.inputs import Inputs
from sinsd.daemon.sdnotify import Notifier
from sinsd.daemon.wiring import Daemon
from sinsd.publish.zenoh_pub import Publisher
from tests.runtime.fakes import samples

# ---------------------------------------------------------------- an in-process daemon


class EndlessSource:
    """Static IMU samples at the config's rate, ``chunk_s`` of sensor time per poll, polls
    paced ``pace_s`` apart (5× real time by default), until the daemon stops."""

    kind = "replay"

    def __init__(self, rate_hz: float, *, chunk_s: float = 0.1, pace_s: float = 0.02) -> None:
        self.rate_hz, self.chunk_s, self.pace_s = rate_hz, chunk_s, pace_s
        self.counters = Counters()
        self._t = 0.0
        self._seed = 0

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def poll(self, timeout_s: float = 0.0) -> list:
        time.sleep(self.pace_s)
        t0, self._t = self._t, self._t + self.chunk_s
        self._seed += 1
        return samples(t0, self._t, self.rate_hz, seed=self._seed)

    @property
    def eof(self) -> bool:
        return False


class LoopbackDaemon(Daemon):
    """The daemon's own loop over :class:`EndlessSource`, publishing over Zenoh with
    ``zcfg`` under ``prefix``; every pose it hands to the publisher is kept in ``poses``."""

    def __init__(self, zcfg: ZenohConfig, prefix: str) -> None:
        cfg = load_config(None)
        cfg = cfg.model_copy(update={
            "gnss": cfg.gnss.model_copy(update={"source": "config"}),
            "runtime": cfg.runtime.model_copy(update={"status_line": False})})
        super().__init__(cfg, notifier=Notifier(None))
        self._zcfg, self._prefix = zcfg, prefix
        self.poses: list = []
        self._thread: threading.Thread | None = None

    def _open_inputs(self, cfg):
        return Inputs([("imu", EndlessSource(cfg.imu.sim.sample_rate_hz))])

    def _open_publisher(self, cfg):
        pub = Publisher.open(self._zcfg, prefix=self._prefix)
        publish = pub.publish

        def keep(payload) -> None:
            if type(payload).__name__ == "Pose":
                self.poses.append(payload)
            publish(payload)

        pub.publish = keep  # type: ignore[method-assign]
        return pub

    def start(self) -> LoopbackDaemon:
        self._thread = threading.Thread(target=self.run, name="test-daemon", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.request_stop()
        if self._thread is not None:
            self._thread.join(10.0)


# ---------------------------------------------------------------- protobuf wire format


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    out = shift = 0
    while True:
        b = buf[i]
        i += 1
        out |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return out, i


def pb_fields(buf: bytes) -> dict[int, list[Any]]:
    """Field number -> values: int (varint), bytes (length-delimited, 64- and 32-bit)."""
    out: dict[int, list[Any]] = {}
    i = 0
    while i < len(buf):
        tag, i = _varint(buf, i)
        num, wt = tag >> 3, tag & 7
        if wt == 0:
            v, i = _varint(buf, i)
        elif wt == 1:
            v, i = buf[i:i + 8], i + 8
        elif wt == 2:
            n, i = _varint(buf, i)
            v, i = buf[i:i + n], i + n
        elif wt == 5:
            v, i = buf[i:i + 4], i + 4
        else:
            raise ValueError(f"wire type {wt}")
        out.setdefault(num, []).append(v)
    return out


def descriptor_fields(fds: bytes) -> dict[str, dict[str, int]]:
    """``package.Message`` -> field name -> number, from a serialised FileDescriptorSet
    (file = 1; FileDescriptorProto: package = 2, message_type = 4; DescriptorProto:
    name = 1, field = 2; FieldDescriptorProto: name = 1, number = 3)."""
    out: dict[str, dict[str, int]] = {}
    for file in pb_fields(fds).get(1, []):
        f = pb_fields(file)
        pkg = f.get(2, [b""])[0].decode()
        for msg in f.get(4, []):
            m = pb_fields(msg)
            fields = {pb_fields(fd)[1][0].decode(): pb_fields(fd)[3][0] for fd in m.get(2, [])}
            out[f"{pkg}.{m[1][0].decode()}"] = fields
    return out


def pb_double(b: bytes) -> float:
    return struct.unpack("<d", b)[0]


class Decoder:
    """Decodes Foxglove protobuf messages by field name, given the advertised schemas."""

    def __init__(self) -> None:
        self.fields: dict[str, dict[str, int]] = {}

    def add_schema(self, fds: bytes) -> None:
        self.fields.update(descriptor_fields(fds))

    def message(self, name: str, data: bytes) -> dict[str, list[Any]]:
        raw = pb_fields(data)
        return {fname: raw.get(num, []) for fname, num in self.fields[name].items()}

    def doubles(self, name: str, data: bytes, *keys: str) -> list[float]:
        m = self.message(name, data)
        return [pb_double(m[k][0]) if m[k] else 0.0 for k in keys]

    def vector(self, name: str, data: bytes, keys: str = "xyz") -> list[float]:
        return self.doubles(name, data, *keys)


# ---------------------------------------------------------------- certificates


def make_certificates(folder: Path) -> dict[str, Path]:
    """A CA, a server certificate it signs (CN localhost; SAN localhost and 127.0.0.1) with
    its key, and a second, unrelated CA: PEM files in ``folder`` (valid for one day)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)

    def builder(cn: str, issuer: x509.Name, public_key) -> x509.CertificateBuilder:
        return (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
                .issuer_name(issuer).public_key(public_key)
                .serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=1)))

    def ca(cn: str):
        key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])
        cert = (builder(cn, name, key.public_key())
                .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                             crl_sign=True, content_commitment=False,
                                             key_encipherment=False, data_encipherment=False,
                                             key_agreement=False, encipher_only=False,
                                             decipher_only=False), critical=True)
                .sign(key, hashes.SHA256()))
        return key, cert

    ca_key, ca_cert = ca("sinsd test CA")
    _, other_cert = ca("unrelated CA")
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (builder("localhost", ca_cert.subject, key.public_key())
            .add_extension(x509.SubjectAlternativeName([
                x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    pem = serialization.Encoding.PEM
    files = {"ca": ca_cert.public_bytes(pem), "other_ca": other_cert.public_bytes(pem),
             "cert": cert.public_bytes(pem),
             "key": key.private_bytes(pem, serialization.PrivateFormat.PKCS8,
                                      serialization.NoEncryption())}
    out = {}
    for name, data in files.items():
        p = folder / f"{name}.pem"
        p.write_bytes(data)
        out[name] = p
    return out
