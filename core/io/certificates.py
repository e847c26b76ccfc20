"""The lab's certificates as the start checks and `hasten doctor` read them: who each names, until
when, and for which addresses (core/network.py judges them; this module only reads files)."""

from __future__ import annotations

import datetime
from pathlib import Path

from core.network import CertificateInfo


def read_certificate(path: str | Path) -> CertificateInfo:
    """The PEM certificate at `path`; ValueError naming the file if it is not one."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    path = Path(path)
    try:
        cert = x509.load_pem_x509_certificate(path.read_bytes())
    except ValueError as exc:
        raise ValueError(f"{path}: not a PEM certificate ({exc})") from None
    cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        ips = [str(ip) for ip in san.get_values_for_type(x509.IPAddress)]
        dns = list(san.get_values_for_type(x509.DNSName))
    except x509.ExtensionNotFound:
        ips, dns = [], []
    return CertificateInfo(
        path=str(path),
        common_name=str(cns[0].value) if cns else "",
        not_before=cert.not_valid_before_utc.astimezone(datetime.UTC),
        not_after=cert.not_valid_after_utc.astimezone(datetime.UTC),
        addresses=tuple(ips + dns),
    )
