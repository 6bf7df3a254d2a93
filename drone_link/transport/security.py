"""Who may talk on a drone's link: mutual TLS identities, zenoh access control, the fail-closed rule.

- Transport: ``tls/HOST:PORT`` only (zenoh's ``transport/link/protocols = ["tls"]``), both sides present a
  certificate of the link's CA (``enable_mtls``); a peer without one, or with another CA's, fails the handshake.
- Authorisation: zenoh's ACL, ``default_permission: deny``, subjects matched by certificate common name. The onboard
  node of drone ``d`` accepts puts on ``ref`` and ``mocap/*`` and queries on ``cmd/*``/``info`` from ``ad-ground``
  only; the ground accepts puts on ``state``/``events``/``fpv`` and replies from ``ad-onboard-<d>`` only. A session
  with any other name (signed by the CA, but of the wrong role) matches no subject: zenoh drops everything it
  sends, in and out.
- Fail closed (:func:`check_endpoints`): without certificates only loopback endpoints are allowed; with them only
  ``tls/`` endpoints. Certificate files are checked before zenoh sees them
  (:func:`drone_link.transport.certs.check_identity`).

The server-name check of TLS (``verify_name_on_connect``) is off: drones are reached by whatever IP the lab gives
them, and the identity that matters — the peer's role — is enforced on the common name by the ACL instead.

Through a fleet's router (``via_router``, :mod:`drone_link.transport.router`): the session is a zenoh client whose
only link is the router, so its own ACL names the router's certificate (``ad-router``) as the one peer; the
router's ACL decides which drone or ground may send what. An onboard side may also read the other drones' state.
"""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass, replace
from pathlib import Path

from drone_link.transport.certs import GROUND_CN, KEYS_INIT_HINT, ROUTER_CN, Identity, check_identity, onboard_cn
from drone_link.wire.keys import PREFIX, Keys

ROLES = ("ground", "onboard")
# the certificate folder when no option names one; the same variable as server.settings.Settings.link_certs
LINK_CERTS_ENV = "AD_LINK_CERTS"
# declarations that let each side route to the other (subscribers, queryables, liveliness): both directions
_DECLARATIONS = ["declare_subscriber", "declare_queryable", "liveliness_token", "declare_liveliness_subscriber",
                 "liveliness_query"]


class InsecureLinkError(ValueError):
    """A link that would be reachable beyond this machine without authentication, or a TLS link without keys."""


@dataclass(frozen=True)
class LinkSecurity:
    """One side's TLS identity and the drones whose keys it speaks on.

    role: 'ground' or 'onboard'; drone_ids: the drone (onboard: exactly one) or drones (ground) of the link;
    via_router: the session is a client of a fleet's router (:meth:`through_router`), whose certificate is then
    the only peer.
    """

    identity: Identity
    role: str
    drone_ids: tuple[str, ...]
    via_router: bool = False

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {self.role!r}")
        if not self.drone_ids or (self.role == "onboard" and len(self.drone_ids) != 1):
            raise ValueError("an onboard identity serves exactly one drone id; a ground one at least one")

    @classmethod
    def from_dir(cls, folder: Path | str, role: str, drone_ids: str | list[str]) -> "LinkSecurity":
        """The identity ``keys init --out folder`` made for ``role`` (the onboard one of ``drone_ids[0]``)."""
        ids = (drone_ids,) if isinstance(drone_ids, str) else tuple(drone_ids)
        ident = Identity.in_dir(Path(folder), role, ids[0] if role == "onboard" else None)
        return cls(ident, role, ids)

    def through_router(self) -> "LinkSecurity":
        """The same identity as a client of a fleet's router (``open_session(mode="client")`` applies it)."""
        return self if self.via_router else replace(self, via_router=True)

    @property
    def own_cn(self) -> str:
        return GROUND_CN if self.role == "ground" else onboard_cn(self.drone_ids[0])

    @property
    def peer_cns(self) -> tuple[str, ...]:
        """Common names allowed to talk to this side."""
        if self.via_router:
            return (ROUTER_CN,)
        return (GROUND_CN,) if self.role == "onboard" else tuple(onboard_cn(d) for d in self.drone_ids)

    def check(self) -> None:
        """Raise :class:`~drone_link.transport.certs.CertificateError` with the reason when the files cannot be used."""
        check_identity(self.identity, self.own_cn)

    def tls_config(self) -> dict:
        files = {"root_ca_certificate": str(self.identity.ca),
                 "listen_private_key": str(self.identity.key), "listen_certificate": str(self.identity.cert),
                 "connect_private_key": str(self.identity.key), "connect_certificate": str(self.identity.cert)}
        return {**files, "enable_mtls": True, "verify_name_on_connect": False}

    def acl_config(self) -> dict:
        """zenoh ``access_control``: deny by default; the peer role may only do what its side of the link does."""
        keys = [Keys(d) for d in self.drone_ids]
        commands = [k.cmd_any for k in keys] + [k.info for k in keys]
        # ground -> onboard: references and motion-capture poses; onboard -> ground: state, events, FPV frames
        to_onboard = [k.ref for k in keys] + [k.mocap_any for k in keys]
        to_ground = [k.state for k in keys] + [k.events for k in keys] + [k.fpv for k in keys]
        if self.role == "onboard":
            inbound = [_rule("peer-puts-in", ["put"], "ingress", to_onboard),
                       _rule("peer-queries-in", ["query"], "ingress", commands)]
            outbound = [_rule("own-puts-out", ["put"], "egress", to_ground),
                        _rule("own-replies-out", ["reply"], "egress", commands)]
        else:
            inbound = [_rule("peer-puts-in", ["put"], "ingress", to_ground),
                       _rule("peer-replies-in", ["reply"], "ingress", commands)]
            outbound = [_rule("own-puts-out", ["put"], "egress", to_onboard),
                        _rule("own-queries-out", ["query"], "egress", commands)]
        declarations = _rule("declarations", _DECLARATIONS, "both", [f"{k.base}/**" for k in keys])
        rules = inbound + outbound + [declarations]
        if self.via_router and self.role == "onboard":
            # the other drones' state, relayed by the router (which lets only drone k put on k's state)
            others = f"{PREFIX}/*/state"
            rules += [_rule("fleet-state-in", ["put"], "ingress", [others]),
                      _rule("fleet-state-subscribe", ["declare_subscriber"], "egress", [others])]
        return {"enabled": True, "default_permission": "deny", "rules": rules,
                "subjects": [{"id": "peer-role", "cert_common_names": list(self.peer_cns)}],
                "policies": [{"id": "peer-role-policy", "rules": [r["id"] for r in rules], "subjects": ["peer-role"]}]}


def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> dict:
    flows = ["ingress", "egress"] if flow == "both" else [flow]
    return {"id": rule_id, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": key_exprs}


# ---- the fail-closed rule ------------------------------------------------------------------------------------------

def endpoint_parts(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of a zenoh endpoint such as ``tcp/192.168.1.20:7447#iface=eth0``."""
    proto, _, rest = endpoint.partition("/")
    address = rest.split("#", 1)[0].split("?", 1)[0]
    if address.startswith("["):
        return proto, address[1:].split("]", 1)[0]
    return proto, address.rsplit(":", 1)[0] if ":" in address else address


def endpoint_is_loopback(endpoint: str) -> bool:
    """True when only this machine can reach ``endpoint`` (127.0.0.0/8, ::1, localhost, a unix socket)."""
    proto, host = endpoint_parts(endpoint)
    if proto == "unixsock-stream":
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # 0.0.0.0, [::], a hostname: reachable from elsewhere


def check_endpoints(listen: list[str], connect: list[str], security: LinkSecurity | None) -> None:
    """Refuse a link that would be open to the network without mutual TLS, or TLS endpoints without keys."""
    for ep in list(listen) + list(connect):
        proto, _ = endpoint_parts(ep)
        verb = "listen on" if ep in listen else "connect to"
        if security is not None and proto != "tls":
            raise InsecureLinkError(f"refusing to {verb} {ep!r}: with certificates the link runs over TLS only; "
                                    f"write it as 'tls/{ep.partition('/')[2]}'")
        if security is None and proto == "tls":
            raise InsecureLinkError(f"{ep!r} is a TLS endpoint but no certificates were given; {KEYS_INIT_HINT}, "
                                    "then pass --certs DIR (or set AD_LINK_CERTS=DIR)")
        if security is None and not endpoint_is_loopback(ep):
            raise InsecureLinkError(
                f"refusing to {verb} {ep!r} without certificates: anyone on that network could command the drone "
                f"or read its state. {KEYS_INIT_HINT[0].upper() + KEYS_INIT_HINT[1:]}, then pass --certs DIR (or "
                "set AD_LINK_CERTS=DIR) and use a tls/HOST:PORT endpoint. Loopback (tcp/127.0.0.1:PORT) needs none.")


# ---- command-line options (onboard node, ground process, benchmark) -----------------------------------------------

def add_certificate_arguments(parser) -> None:
    """``--certs DIR`` (a ``keys init`` folder) or ``--ca/--cert/--key FILE`` for files kept elsewhere."""
    parser.add_argument("--certs", type=Path, metavar="DIR",
                        help="certificate folder made by `agentic-diffusion keys init` (default AD_LINK_CERTS); "
                             "turns on mutual TLS + access control; required beyond loopback")
    parser.add_argument("--ca", type=Path, metavar="FILE", help="CA certificate (instead of DIR/ca.pem)")
    parser.add_argument("--cert", type=Path, metavar="FILE", help="this side's certificate (instead of DIR/...)")
    parser.add_argument("--key", type=Path, metavar="FILE", help="this side's private key (instead of DIR/...)")


def default_certs_dir() -> Path | None:
    value = os.environ.get(LINK_CERTS_ENV, "").strip()
    return Path(value) if value else None


def security_from_args(args, role: str, drone_ids: str | list[str]) -> LinkSecurity | None:
    """The :class:`LinkSecurity` the options (else ``AD_LINK_CERTS``) ask for; None: no certificates anywhere."""
    ids = [drone_ids] if isinstance(drone_ids, str) else list(drone_ids)
    folder = args.certs or default_certs_dir()  # the options of add_certificate_arguments
    files = [args.ca, args.cert, args.key]
    if folder is None and not any(files):
        return None
    if folder is None and not all(files):
        raise InsecureLinkError("--ca, --cert and --key go together (or pass --certs DIR)")
    base = LinkSecurity.from_dir(folder, role, ids) if folder is not None else None
    ident = Identity(ca=files[0] or base.identity.ca, cert=files[1] or base.identity.cert,
                     key=files[2] or base.identity.key)
    return LinkSecurity(ident, role, tuple(ids))
