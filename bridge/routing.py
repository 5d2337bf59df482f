"""MAVLink routing table (pure): which links a frame goes to.

Rules (MAVLink "Routing" spec, as mavlink-router and MAVROS's gcs bridge apply them):

* every (sysid, compid) seen as a source on a link is learnt for that link;
* a broadcast (target_system 0, or a message without target) goes to every
  link except the one it came in on, and to the bridge itself;
* an addressed message goes only to links on which its target was seen: for
  another system S, any link S was seen on; for our own system (the bridge
  shares the vehicle's sysid), the link its component C was seen on (C = 0:
  every link our system's other components were seen on, and the bridge);
  a target never seen is not forwarded anywhere (counted);
* messages for the bridge's own (sysid, compid) are consumed, not forwarded;
* never back out of the link a frame came in on.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field


@dataclass
class RouteDecision:
    links: list[str]
    to_self: bool


@dataclass
class Router:
    own_sysid: int
    own_compid: int
    # (sysid, compid) -> set of links it was seen on (usually one)
    table: dict[tuple[int, int], set[str]] = field(default_factory=dict)
    unroutable: int = 0
    loops: int = 0

    def learn(self, link: str, sysid: int, compid: int) -> bool:
        """Record a source; False (not learnt) for our own ids seen from outside (a loop) or sysid 0."""
        if sysid == 0:
            return False
        if sysid == self.own_sysid and compid == self.own_compid:
            self.loops += 1
            return False
        links = self.table.setdefault((sysid, compid), set())
        if link in links:
            return False
        links.add(link)
        return True

    def forget_link(self, link: str) -> None:
        for key in list(self.table):
            self.table[key].discard(link)
            if not self.table[key]:
                del self.table[key]

    def links_of(self, sysid: int, compid: int = 0) -> set[str]:
        if compid:
            return set(self.table.get((sysid, compid), ()))
        out: set[str] = set()
        for (s, _c), links in self.table.items():
            if s == sysid:
                out |= links
        return out

    def route(self, src_link: str | None, target_system: int, target_component: int,
              links: Iterable[str]) -> RouteDecision:
        """Destinations of a frame from ``src_link`` (None: the bridge itself) with this target."""
        if target_system == 0:
            return RouteDecision([l for l in links if l != src_link], src_link is not None)
        to_self = (src_link is not None and target_system == self.own_sysid
                   and target_component in (0, self.own_compid))
        if target_system == self.own_sysid and target_component == self.own_compid:
            return RouteDecision([], to_self)
        if target_system == self.own_sysid:
            known = self.links_of(target_system, target_component)
        else:
            known = self.links_of(target_system)
        dest = [l for l in links if l in known and l != src_link]
        if not dest and not to_self:
            self.unroutable += 1
        return RouteDecision(dest, to_self)
