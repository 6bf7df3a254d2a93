"""A fleet's zenoh router: one ground station and several drones, each a zenoh client of the router.

zenoh's own router mode (``mode: "router"``, opened in-process by the Python binding; no broker of ours). Clients
never talk to each other directly: the router routes, and its access control decides, per client certificate,
what each one may send and receive. With certificates (``keys init``: ``ca.pem``, ``router.pem/.key``) it
listens on ``tls/...`` only, with mutual TLS; without them only on loopback
(:func:`~drone_link.transport.security.check_endpoints`).

The ACL (:func:`fleet_acl`, ``default_permission: deny``, subjects matched by certificate common name). On a
router each rule applies to one client's link: **ingress** = what that client may send to the router,
**egress** = what the router may deliver to it; a message travels only when the sender's ingress and every
receiver's egress allow it.

    identity                 may send (ingress)                              receives (egress)
    ad-ground                put ref, mocap/* of every drone;                put state, events, fpv of every drone;
                             query cmd/*, info of every drone                replies from cmd/*, info
    ad-onboard-<k>           put state, events, fpv of k;                    put ref, mocap/* of k; the others'
                             replies on k's cmd/*, info                      state; queries on k's cmd/*, info

Declarations (subscribers, queryables, liveliness tokens and their subscribers/queries) are what zenoh routes
by. A client may declare only on the keys it has a use for (drone k: subscribers on its own ``ref``/``mocap/*`` and
the others' ``state``, queryables on its own ``cmd/*``/``info``, the token ``alive/onboard`` of k; the ground:
subscribers on states/events/fpv, the tokens ``alive/ground``), so a drone cannot pose as another one's node
(a queryable on its commands, its liveliness token). Declarations travel back to every fleet identity on
``ad/v2/<fleet>/**`` (what exists, never a message). A certificate of the CA with any other name (a drone not in
``--drones``) matches no subject: everything it sends or would receive is dropped.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import zenoh

from drone_link.transport.certs import GROUND_CN, ROUTER_CN, CertificateError, Identity, check_identity, onboard_cn
from drone_link.transport.link_guard import LinkGuard, ZenohLogTap
from drone_link.transport.security import LINK_CERTS_ENV, InsecureLinkError
from drone_link.transport.session import LinkConfigError, make_config
from drone_link.wire.keys import Keys, check_drone_id

DEFAULT_PORT = 7447
_SUBSCRIBE = ["declare_subscriber"]
_LIVELINESS_WATCH = ["declare_liveliness_subscriber", "liveliness_query"]
_DECLARATIONS = ["declare_subscriber", "declare_queryable", "liveliness_token", "declare_liveliness_subscriber",
                 "liveliness_query"]


def parse_drone_ids(text: str | list[str]) -> tuple[str, ...]:
    """``"d0,d1,d2"`` (or a list) as checked, distinct drone ids."""
    items = text.split(",") if isinstance(text, str) else list(text)
    ids = tuple(check_drone_id(i.strip()) for i in items if i.strip())
    if not ids:
        raise ValueError("the router needs the fleet's drone ids, e.g. --drones d0,d1,d2")
    if len(set(ids)) != len(ids):
        raise ValueError(f"drone ids repeat in {','.join(ids)}")
    return ids


def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> dict:
    return {"id": rule_id, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": key_exprs}


def fleet_acl(drone_ids: list[str] | tuple[str, ...]) -> dict:
    """zenoh ``access_control`` of the router for the ground and one onboard identity per drone id."""
    ids = parse_drone_ids(list(drone_ids))
    keys = {d: Keys(d) for d in ids}
    every = list(keys.values())
    fleet = [f"{k.base}/**" for k in every]
    to_onboard = lambda ks: [k.ref for k in ks] + [k.mocap_any for k in ks]
    to_ground = lambda ks: [k.state for k in ks] + [k.events for k in ks] + [k.fpv for k in ks]
    commands = lambda ks: [k.cmd_any for k in ks] + [k.info for k in ks]

    ground = [
        _rule("ground-puts-in", ["put"], "ingress", to_onboard(every)),
        _rule("ground-queries-in", ["query"], "ingress", commands(every)),
        _rule("ground-puts-out", ["put"], "egress", to_ground(every)),
        _rule("ground-replies-out", ["reply"], "egress", commands(every)),
        _rule("ground-subscribes", _SUBSCRIBE, "ingress", to_ground(every)),
        _rule("ground-token", ["liveliness_token"], "ingress", [k.alive_ground for k in every]),
        _rule("ground-watches", _LIVELINESS_WATCH, "ingress", [k.alive_onboard for k in every]),
    ]
    rules, subjects, policies = list(ground), [{"id": "ground", "cert_common_names": [GROUND_CN]}], []
    policies.append({"id": "ground-policy", "subjects": ["ground"], "rules": [r["id"] for r in ground]})
    for d, k in keys.items():
        others = [o for o in every if o is not k]
        own = [
            _rule(f"{d}-puts-in", ["put"], "ingress", to_ground([k])),
            _rule(f"{d}-replies-in", ["reply"], "ingress", commands([k])),
            _rule(f"{d}-puts-out", ["put"], "egress", to_onboard([k]) + [o.state for o in others]),
            _rule(f"{d}-queries-out", ["query"], "egress", commands([k])),
            _rule(f"{d}-subscribes", _SUBSCRIBE, "ingress", to_onboard([k]) + [o.state for o in others]),
            _rule(f"{d}-queryables", ["declare_queryable"], "ingress", commands([k])),
            _rule(f"{d}-token", ["liveliness_token"], "ingress", [k.alive_onboard]),
            _rule(f"{d}-watches", _LIVELINESS_WATCH, "ingress", [k.alive_ground] + [o.alive_onboard for o in others]),
        ]
        rules += own
        subjects.append({"id": f"drone-{d}", "cert_common_names": [onboard_cn(d)]})
        policies.append({"id": f"drone-{d}-policy", "subjects": [f"drone-{d}"], "rules": [r["id"] for r in own]})
    # what exists (subscribers, queryables, tokens) travels back to every fleet identity: without it a client
    # would not send to subscribers it has not heard of
    rules.append(_rule("declarations-out", _DECLARATIONS, "egress", fleet))
    policies.append({"id": "declarations-policy", "subjects": [s["id"] for s in subjects],
                     "rules": ["declarations-out"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


@dataclass(frozen=True)
class RouterSecurity:
    """The router's TLS identity (``router.pem/.key`` of ``keys init``) and the fleet it admits."""

    identity: Identity
    drone_ids: tuple[str, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "drone_ids", parse_drone_ids(list(self.drone_ids)))

    @classmethod
    def from_dir(cls, folder: Path | str, drone_ids: str | list[str]) -> "RouterSecurity":
        return cls(Identity.in_dir(Path(folder), "router"), parse_drone_ids(drone_ids))

    @property
    def own_cn(self) -> str:
        return ROUTER_CN

    @property
    def peer_cns(self) -> tuple[str, ...]:
        """The identities the ACL knows: the ground and the fleet's onboard nodes."""
        return (GROUND_CN,) + tuple(onboard_cn(d) for d in self.drone_ids)

    def check(self) -> None:
        folder = self.identity.cert.parent
        if not self.identity.cert.exists() and (folder / "ca.pem").exists():
            raise CertificateError(f"{self.identity.cert} is missing: this folder was made before routers had "
                                   "certificates; re-run `agentic-diffusion keys init --out DIR --force` with every "
                                   "--drone-id (a new CA: redeploy the drones' files too)")
        check_identity(self.identity, ROUTER_CN)

    def tls_config(self) -> dict:
        ident = self.identity
        return {"root_ca_certificate": str(ident.ca), "listen_private_key": str(ident.key),
                "listen_certificate": str(ident.cert), "connect_private_key": str(ident.key),
                "connect_certificate": str(ident.cert), "enable_mtls": True, "verify_name_on_connect": False}

    def acl_config(self) -> dict:
        return fleet_acl(self.drone_ids)


def router_config(listen: list[str], security: RouterSecurity | None, *, connect: list[str] | None = None
                  ) -> zenoh.Config:
    """The router's zenoh config: ``mode: "router"``, no scouting, the link's lease and queues, and with
    ``security`` TLS only + mutual TLS + :func:`fleet_acl`. Fails closed like every link (plain beyond loopback,
    a ``tls/`` endpoint without certificates, a ``tcp/`` one with them: :class:`InsecureLinkError`)."""
    return make_config(listen=list(listen), connect=list(connect or []), security=security, mode="router")


def default_listen(security: RouterSecurity | None) -> list[str]:
    return [f"tls/0.0.0.0:{DEFAULT_PORT}"] if security is not None else [f"tcp/127.0.0.1:{DEFAULT_PORT}"]


def router_security_from_args(args) -> RouterSecurity | None:
    """``--certs DIR`` (else ``AD_LINK_CERTS``) or ``--ca/--cert/--key`` with ``--drones``; None: no certificates."""
    folder = args.certs or (Path(os.environ[LINK_CERTS_ENV]) if os.environ.get(LINK_CERTS_ENV, "").strip() else None)
    files = [args.ca, args.cert, args.key]
    if folder is None and not any(files):
        return None
    if folder is None and not all(files):
        raise InsecureLinkError("--ca, --cert and --key go together (or pass --certs DIR)")
    if not args.drones:
        raise ValueError("with certificates the router admits only the drones it is told: pass --drones d0,d1,...")
    base = Identity.in_dir(Path(folder), "router") if folder is not None else None
    ident = Identity(ca=files[0] or base.ca, cert=files[1] or base.cert, key=files[2] or base.key)
    return RouterSecurity(ident, parse_drone_ids(args.drones))


class FleetRouter:
    """The router session, open while the object lives, with a :class:`~drone_link.transport.link_guard.LinkGuard`
    that counts the sessions it admitted and refused (refused handshakes too when ``tap`` is given)."""

    def __init__(self, listen: list[str], security: RouterSecurity | None, *, tap: ZenohLogTap | None = None,
                 on_reject=None) -> None:
        self.listen = list(listen)
        self.security = security
        cfg = router_config(self.listen, security)
        try:
            self.session = zenoh.open(cfg)
        except zenoh.ZError as e:
            raise LinkConfigError(f"could not open the router on {self.listen}: {e}; check that the port is free "
                                  "and the address belongs to this machine") from e
        self.guard = LinkGuard(self.session, security, tap=tap, on_reject=on_reject)

    def as_dict(self) -> dict:
        out = {"listen": self.listen, **self.guard.as_dict()}
        if self.security is not None:
            out["drones"] = list(self.security.drone_ids)
        return out

    def close(self) -> None:
        self.guard.close()
        self.session.close()


__all__ = ["DEFAULT_PORT", "FleetRouter", "RouterSecurity", "default_listen", "fleet_acl", "parse_drone_ids",
           "router_config", "router_security_from_args"]
