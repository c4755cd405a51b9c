"""The router's access-control list, generated from the fleet's graph.

Zenoh's ``access_control`` (default deny) is enforced by the router on every message that
enters it from a client (*ingress*) and every message it sends one (*egress*); subjects
are matched by the common name of the client's TLS certificate (:mod:`rallypoint.fleet.
security`). Each process may publish exactly its own keys and hear exactly its inputs
(docs/runtime.md, "Processes"):

* vehicle i publishes ``vehicle/<i>/{estimate,control,health}`` and its own
  ``alive``/``ready`` tokens; hears ``vehicle/<i>/sensor``, ``vehicle/<j>/estimate`` of each
  neighbour j, and ``leader/reference`` only if b_i > 0 under a leader;
* the physics publishes every sensor, ``physics/truth`` and ``physics/health``; hears
  every control and (leader-follower) the reference;
* the leader publishes ``leader/reference``; hears ``leader/command`` — and, in lockstep
  only, ``physics/truth``, which is its clock (it uses only the step index);
* the dashboard hears everything and publishes nothing;
* ``operator`` (``rallypoint command``) publishes ``leader/command`` only;
* a pack process (``up --pack K``: ``vehicles-1-4``) may do exactly what its vehicles may,
  together: the union of their grants, under one certificate.

Every fleet process also hears ``run/start`` and ``run/stop`` and watches ``alive/**``.
Nothing else passes: a put on another vehicle's key is dropped at the router, a
subscription to a non-neighbour's estimate or to the truth receives nothing. A Zenoh rule
matches a subscription only if its key expression *includes* the subscription's, which is
why the dashboard's ``<prefix>/**`` needs a rule of its own.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from rallypoint.wire.keys import Keys

__all__ = ["AccessPlan", "Grant", "access_control"]

_PUBLISH = ["put", "delete"]
_SUBSCRIBE = ["declare_subscriber"]
_TOKEN = ["liveliness_token"]
_WATCH = ["declare_liveliness_subscriber", "liveliness_query"]


@dataclass
class Grant:
    """What one identity may do: keys it publishes, hears, holds tokens on, watches."""

    publish: list[str] = field(default_factory=list)
    hear: list[str] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)
    watch: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class AccessPlan:
    """The facts of a fleet the ACL is cut from.

    Attributes:
        fleet: the fleet name (keys under ``rallypoint/<fleet>``).
        neighbours: vehicle id -> the ids whose estimates it uses (1-based).
        hears_leader: vehicles with b_i > 0 that use the reference (leader-follower).
        leader: whether the run has a leader process.
        lockstep: lockstep clock (the leader then hears the truth, its clock).
        launcher_is_router: False when the router is elsewhere and the launcher is one of
            its clients (it then needs an identity of its own).
        packs: pack process name -> its vehicles (``--pack``): one identity each, granted
            the union of its vehicles' grants.
    """

    fleet: str
    neighbours: Mapping[int, Iterable[int]]
    hears_leader: frozenset[int]
    leader: bool
    lockstep: bool
    launcher_is_router: bool = True
    packs: Mapping[str, Sequence[int]] = field(default_factory=dict)

    def grants(self) -> dict[str, Grant]:
        """Identity (certificate common name) -> what it may do."""
        k = Keys(self.fleet)
        fleet_process = [k.start, k.stop]
        grants: dict[str, Grant] = {}
        n = len(self.neighbours)
        physics = Grant(
            publish=[k.sensor(i) for i in range(1, n + 1)] + [k.truth, k.physics_health],
            hear=[k.all_controls, *fleet_process],
            tokens=[k.alive("physics"), k.ready("physics")],
            watch=[k.alive_all],
        )
        if self.leader:
            physics.hear.append(k.reference)
            grants["leader"] = Grant(
                publish=[k.reference],
                hear=[k.command, *fleet_process] + ([k.truth] if self.lockstep else []),
                tokens=[k.alive("leader"), k.ready("leader")],
                watch=[k.alive_all],
            )
        grants["physics"] = physics
        for i in sorted(self.neighbours):
            hear = [k.sensor(i), *(k.estimate(j) for j in sorted(self.neighbours[i]))]
            if self.leader and i in self.hears_leader:
                hear.append(k.reference)
            grants[f"vehicle-{i}"] = Grant(
                publish=[k.estimate(i), k.control(i), k.health(i)],
                hear=hear + fleet_process,
                tokens=[k.alive("vehicle", i), k.ready("vehicle", i)],
                watch=[k.alive_all],
            )
        for name, ids in self.packs.items():
            grants[name] = _union([grants[f"vehicle-{i}"] for i in ids])
        grants["dashboard"] = Grant(
            hear=[k.everything],
            tokens=[k.alive("dashboard"), k.ready("dashboard")],
            watch=[k.alive_all],
        )
        grants["operator"] = Grant(publish=[k.command], watch=[k.alive("leader")])
        if not self.launcher_is_router:
            grants["launcher"] = Grant(
                publish=[k.start, k.stop],
                hear=[k.truth, k.all_health, k.physics_health, k.reference],
                tokens=[k.alive("launcher")],
                watch=[k.alive_all, k.ready_all],
            )
        return grants


def _union(grants: Sequence[Grant]) -> Grant:
    """One identity allowed everything each of ``grants`` allows (in order, once each)."""

    def merged(lists: Iterable[list[str]]) -> list[str]:
        return list(dict.fromkeys(key for keys in lists for key in keys))

    return Grant(
        publish=merged(g.publish for g in grants),
        hear=merged(g.hear for g in grants),
        tokens=merged(g.tokens for g in grants),
        watch=merged(g.watch for g in grants),
    )


def _rule(rule_id: str, messages: list[str], flow: str, keys: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": sorted(set(keys)),
    }


def access_control(plan: AccessPlan) -> dict[str, Any]:
    """The router's ``access_control`` config section (JSON-serialisable)."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    prefix = Keys(plan.fleet).prefix
    for name, g in plan.grants().items():
        ids: list[str] = []
        for suffix, messages, flow, keys in (
            ("publish", _PUBLISH, "ingress", g.publish),
            ("subscribe", _SUBSCRIBE, "ingress", g.hear),
            ("receive", _PUBLISH, "egress", g.hear),
            # A declared publisher sends only once it has heard that a subscriber exists,
            # and a rule matches a declaration only if it includes it: the physics'
            # vehicle/*/control and the dashboard's <prefix>/** need the whole prefix.
            ("matching", _SUBSCRIBE, "egress", [f"{prefix}/**"] if g.publish else []),
            ("token", _TOKEN, "ingress", g.tokens),
            ("watch", _WATCH, "ingress", g.watch),
            ("see-tokens", _TOKEN, "egress", g.watch),
        ):
            if keys:
                rules.append(_rule(f"{name}-{suffix}", messages, flow, keys))
                ids.append(f"{name}-{suffix}")
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": f"{name}-policy", "rules": ids, "subjects": [name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
